#!/usr/bin/env python3
"""The dependency graph says what the crates claim, by `cargo tree` (a CI step, not a test: no
test shells out to cargo).

- The pure filter stays pure: an autopilot that embeds `leash-filter` links no IPC stack, no
  command-line parser, no log subscriber, no service-manager glue and no latency histogram,
  with the default features and with every feature. The contract alone links no transport.
- The daemon stands beside the client: `filter-daemon`'s normal dependencies hold no
  `client-sdk`.
- The `[patch.crates-io]` lines `vendor/UPSTREAM.md` gives integrators do what it says: a
  workspace outside this one that depends on `client-sdk` and adds them resolves the vendored,
  allocation-free iceoryx2. The lines are read from the document itself.

Each check can fail; each failure says which and prints the tree. Exit 1 on any failure.
"""

import os
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
CARGO = os.environ.get("CARGO", "cargo")

# Crates that belong to the daemon around the filter, never to the filter.
FORBIDDEN = [
    "iceoryx2",
    "iceoryx2-cal",
    "iceoryx2-bb-posix",
    "clap",
    "tracing-subscriber",
    "sd-notify",
    "hdrhistogram",
    # Clarabel's default `serde` feature brings these; nothing of ours uses them.
    "serde_json",
    "serde-big-array",
]

failures = []


def tree(package, *extra, cwd=ROOT, names_only=True):
    args = [CARGO, "tree", "--offline", "-e", "normal", "--prefix", "none", "--format", "{p}"]
    if package:
        args += ["-p", package]
    out = subprocess.run(args + list(extra), cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"cargo tree {package or ''} {' '.join(extra)} failed:\n{out.stderr}")
    lines = [line.strip() for line in out.stdout.splitlines() if line.strip()]
    return [line.split()[0] for line in lines] if names_only else lines


def check(ok, what, crates):
    print(("ok    " if ok else "FAIL  ") + what)
    if not ok:
        failures.append(what)
        print("      the tree was:\n        " + "\n        ".join(crates))


def pure(crates, what):
    found = [f for f in FORBIDDEN if f in crates]
    check(not found, f"{what} links none of the service crates (found {found})", crates)


# The pure filter.
crates = tree("leash-filter")
needed = ["leash-filter", "leash-contract", "nalgebra", "clarabel", "serde", "thiserror"]
check(all(n in crates for n in needed), f"leash-filter's tree is real: it holds {needed}", crates)
pure(crates, "leash-filter")
check("toml" not in crates, "leash-filter without features links no toml (the opt-in `toml` feature)", crates)
crates = tree("leash-filter", "--all-features")
check("toml" in crates, "leash-filter --all-features links toml", crates)
pure(crates, "leash-filter --all-features")

# The contract, alone and with its transport feature (which shows the check can fail).
pure(tree("leash-contract"), "leash-contract")
crates = tree("leash-contract", "--features", "iceoryx2")
check("iceoryx2" in crates, "leash-contract --features iceoryx2 does link iceoryx2", crates)

# The daemon beside the client.
crates = tree("filter-daemon")
check("client-sdk" not in crates and "leash-transport" in crates,
      "filter-daemon's normal dependencies hold leash-transport and no client-sdk", crates)
crates = tree("client-sdk")
check("leash-transport" in crates, "client-sdk's normal dependencies hold leash-transport", crates)

# The integrators' patch lines, from vendor/UPSTREAM.md.
doc = (ROOT / "vendor/UPSTREAM.md").read_text()
section = doc.split("## For integrators", 1)[1]
block = section.split("```toml\n", 1)[1].split("```", 1)[0]
if "[patch.crates-io]" not in block:
    sys.exit(f"vendor/UPSTREAM.md's integrators' block has no [patch.crates-io]:\n{block}")
with tempfile.TemporaryDirectory() as d:
    d = pathlib.Path(d)
    (d / "src").mkdir()
    (d / "src/main.rs").write_text("fn main() {}\n")
    # The document places the Leash checkout at ../leash; here it is wherever CI runs.
    patch = block.replace("../leash/", f"{ROOT}/")
    (d / "Cargo.toml").write_text(
        '[package]\nname = "autopilot"\nversion = "0.0.0"\nedition = "2024"\n\n'
        f'[dependencies]\nclient-sdk = {{ path = "{ROOT}/client-sdk" }}\n\n[workspace]\n\n{patch}')
    lines = tree(None, cwd=d, names_only=False)
    for krate in ["iceoryx2", "iceoryx2-cal"]:
        vendored = f"{krate} v0.10.0 ({ROOT}/vendor/{krate})"
        check(any(line.removesuffix(" (*)") == vendored for line in lines),
              f"an integrator's workspace with UPSTREAM.md's lines resolves `{vendored}`", lines)

if failures:
    sys.exit(f"{len(failures)} dependency check(s) failed: {failures}")
print("dependency graph: all checks passed")
