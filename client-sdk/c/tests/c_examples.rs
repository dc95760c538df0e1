//! The C and C++ examples, built with the system `cc` and `c++` against the static library and
//! the committed header, run against a real daemon: a round trip, a fallback on a NaN state,
//! and `DaemonUnavailable` within the deadline after `kill -9` of the daemon.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// client-sdk/, where the header and the examples are.
const CRATE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The profile directory this test binary runs from (target/<profile>/deps/..).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_owned()
}

/// `libleash.a`, which the build of this very test emits beside the rlib (the library's crate
/// types are lib, staticlib and cdylib, built in one compilation): the same code and features
/// the test links, and no second build.
fn static_lib() -> PathBuf {
    let lib = profile_dir().join("deps/libleash.a");
    assert!(
        lib.exists(),
        "{} missing: the leash-c library builds it with the tests",
        lib.display()
    );
    lib
}

fn daemon_binary() -> PathBuf {
    let bin = profile_dir().join("filter-daemon");
    assert!(
        bin.exists(),
        "{} missing: cargo test --workspace builds it (or cargo build -p filter-daemon)",
        bin.display()
    );
    bin
}

/// Compiles `source` with `compiler` into `out`, linking the static library.
fn build(compiler: &str, std: &str, source: &str, out: &Path) {
    let status = Command::new(compiler)
        .arg(std)
        .arg("-O1")
        .arg("-Wall")
        .arg("-Werror")
        .arg("-I")
        .arg(Path::new(CRATE).join("include"))
        .arg(Path::new(CRATE).join(source))
        .arg(static_lib())
        .args(client_sdk::NATIVE_STATIC_LIBS)
        .arg("-o")
        .arg(out)
        .status()
        .unwrap_or_else(|e| panic!("{compiler}: {e}"));
    assert!(status.success(), "{compiler} {source} failed");
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("leash-capi-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

struct Daemon(std::process::Child);

impl Daemon {
    fn start(vehicle: &str) -> Self {
        let config = scratch(&format!("{vehicle}.toml"));
        std::fs::write(
            &config,
            format!(
                "[daemon]\nvehicles = [\"{vehicle}\"]\n[filter.solver]\ntime-limit-us = 1000000\n"
            ),
        )
        .unwrap();
        let child = Command::new(daemon_binary())
            .args(["run", "--config"])
            .arg(&config)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Serving once the daemon publishes filtered commands; the probe client is dropped
        // before the example starts, since each topic admits one writer.
        let probe = client_sdk::Client::builder()
            .vehicle(vehicle)
            .create()
            .unwrap();
        assert!(
            probe.wait_connected(Duration::from_secs(20)),
            "daemon did not come up"
        );
        drop(probe);
        Self(child)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn run_example(binary: &Path, label: &str) {
    let vehicle = format!("capi{}{label}", std::process::id());
    let daemon = Daemon::start(&vehicle);

    // A round trip, 200 ticks: every one answered, passthrough (hover).
    let out = Command::new(binary)
        .args([&vehicle, "200"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{label}: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("answered passthrough=200 modified=0 fallback=0"),
        "{label}: {text}"
    );

    // A NaN state at tick 50: that tick is a flagged fallback with reason non-finite-state (1).
    let out = Command::new(binary)
        .args([&vehicle, "100", "--nan-at", "50"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{label}: {text}");
    assert!(
        text.contains("fallback at tick 50 reason 1"),
        "{label}: {text}"
    );
    assert!(text.contains("fallback=1"), "{label}: {text}");

    // kill -9 of the daemon mid-flight: the example reports unavailability within its 20 ms
    // deadline (plus scheduling slack) and exits 3.
    let child = Command::new(binary)
        .args([&vehicle, "100000"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let mut daemon = daemon;
    daemon.0.kill().unwrap();
    daemon.0.wait().unwrap();
    let out = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(3), "{label}: {text}");
    let took_us: f64 = text
        .split("after ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{label}: no unavailability line in {text}"));
    assert!(
        (20_000.0..30_000.0).contains(&took_us),
        "{label}: DaemonUnavailable after {took_us} us (deadline 20000 us)"
    );
}

#[test]
fn the_c_example_flies_against_the_daemon() {
    let bin = scratch("minimal_autopilot_c");
    build("cc", "-std=c11", "examples/c/minimal_autopilot.c", &bin);
    run_example(&bin, "c");
}

#[test]
fn the_cpp_example_flies_against_the_daemon() {
    let bin = scratch("minimal_autopilot_cpp");
    build(
        "c++",
        "-std=c++17",
        "examples/cpp/minimal_autopilot.cpp",
        &bin,
    );
    run_example(&bin, "cpp");
}
