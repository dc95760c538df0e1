"""Fixtures: the real filter-daemon binary and the Rust layout, from the workspace's target/.

LEASH_DAEMON overrides the daemon binary, LEASH_LAYOUT_JSON the layout file (else it is made
with `cargo run -q -p client-sdk --example layout`).
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
REPO = HERE.parents[2]

from leash import Client  # noqa: E402


def _target_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))


@pytest.fixture(scope="session")
def daemon_binary() -> pathlib.Path:
    path = pathlib.Path(os.environ.get("LEASH_DAEMON", _target_dir() / "debug" / "filter-daemon"))
    if not path.exists():
        pytest.fail(f"{path} missing: build it (cargo build -p filter-daemon) or set LEASH_DAEMON")
    return path


@pytest.fixture(scope="session")
def rust_layout() -> dict:
    given = os.environ.get("LEASH_LAYOUT_JSON")
    if given:
        return json.loads(pathlib.Path(given).read_text())
    out = subprocess.run(
        ["cargo", "run", "-q", "-p", "client-sdk", "--example", "layout"],
        cwd=REPO,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


class Daemon:
    """A filter-daemon child serving one vehicle, with its log in tmp_path."""

    def __init__(self, binary, vehicle, tmp_path):
        self.binary, self.vehicle, self.dir = binary, vehicle, tmp_path
        self.config = tmp_path / f"{vehicle}.toml"
        self.config.write_text(
            f'[daemon]\nvehicles = ["{vehicle}"]\n[filter.solver]\ntime-limit-us = 1000000\n'
        )
        self.proc = None
        self.start()

    def start(self):
        log = open(self.dir / f"{self.vehicle}-{time.monotonic_ns()}.log", "w")
        self.proc = subprocess.Popen(
            [str(self.binary), "run", "--config", str(self.config)],
            stdout=subprocess.DEVNULL,
            stderr=log,
        )

    def kill_hard(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def vehicle(request) -> str:
    return f"py{os.getpid()}-{request.node.name[:40]}".replace("_", "-")


@pytest.fixture
def daemon(daemon_binary, vehicle, tmp_path):
    d = Daemon(daemon_binary, vehicle, tmp_path)
    yield d
    d.stop()


@pytest.fixture
def client(daemon, vehicle):
    with Client(vehicle, deadline_s=0.2) as c:
        assert c.wait_connected(20.0), "the daemon did not come up"
        yield c
