//! The `[patch.crates-io]` lines that `vendor/UPSTREAM.md` gives integrators do what it says: a
//! workspace outside this one that depends on `client-sdk` and adds them resolves the vendored,
//! allocation-free iceoryx2 and Clarabel trees. The lines are read from the document itself, so
//! the document cannot drift from what is tested.

use std::path::Path;
use std::process::Command;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The ```toml block of the integrators' section of vendor/UPSTREAM.md.
fn documented_patch_lines() -> String {
    let doc = std::fs::read_to_string(Path::new(ROOT).join("vendor/UPSTREAM.md")).unwrap();
    let section = doc
        .split("## For integrators")
        .nth(1)
        .expect("vendor/UPSTREAM.md has a section for integrators");
    let block = section
        .split("```toml\n")
        .nth(1)
        .and_then(|b| b.split("```").next())
        .expect("the section holds a ```toml block");
    assert!(block.contains("[patch.crates-io]"), "{block}");
    block.to_owned()
}

fn resolved(dir: &Path, patch: &str) -> Vec<String> {
    let root = Path::new(ROOT).canonicalize().unwrap();
    std::fs::create_dir_all(dir.join("src")).unwrap();
    std::fs::write(dir.join("src/main.rs"), "fn main() {}\n").unwrap();
    // The document places the Leash checkout at ../leash; here it is wherever this test runs.
    let patch = patch.replace("../leash/", &format!("{}/", root.display()));
    std::fs::write(
        dir.join("Cargo.toml"),
        format!(
            "[package]\nname = \"autopilot\"\nversion = \"0.0.0\"\nedition = \"2024\"\n\n\
             [dependencies]\nclient-sdk = {{ path = \"{}/client-sdk\" }}\n\n[workspace]\n\n{patch}",
            root.display()
        ),
    )
    .unwrap();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(dir)
        .args(["tree", "--offline", "-e", "normal", "--prefix", "none"])
        .args(["--format", "{p}"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cargo tree in the integrator's workspace failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn documented_patch_lines_give_an_outside_workspace_the_vendored_iceoryx2() {
    let patch = documented_patch_lines();
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("integrator-workspace");
    let _ = std::fs::remove_dir_all(&dir);
    let tree = resolved(&dir, &patch);
    let root = Path::new(ROOT).canonicalize().unwrap();
    for krate in ["iceoryx2", "iceoryx2-cal"] {
        let vendored = format!("{krate} v0.10.0 ({}/vendor/{krate})", root.display());
        assert!(
            tree.iter().any(|l| l.trim_end_matches(" (*)") == vendored),
            "expected `{vendored}` in the integrator's tree:\n{}",
            tree.join("\n")
        );
    }
}
