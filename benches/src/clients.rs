//! Round trips of the C and Python clients beside the Rust one, on the same loop: hover states,
//! one daemon in event mode, free-running and at 1 kHz. Each foreign client prints its
//! latencies (ns, one per line); the Rust row runs the identical loop in this process.

use crate::report::Row;
use crate::roundtrip::{cpu_seconds, histogram, launch_daemon};
use anyhow::{Context, bail};
use client_sdk::prelude::*;
use filter_daemon::process::DaemonProcess;
use hdrhistogram::Histogram;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The workspace root, found from this binary's location (target/<profile>/leash-bench).
fn checkout() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    exe.ancestors()
        .find(|d| d.join("client-sdk/include/leash.h").is_file())
        .map(Path::to_owned)
        .context("leash-bench must run from a checkout's target/ (the C and Python clients are built from it)")
}

/// Builds the C benchmark against the release static library.
fn build_c(root: &Path) -> anyhow::Result<PathBuf> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    // A target directory of its own: `-p leash-c` alone resolves other features than the
    // workspace, and would otherwise rebuild the shared release dependencies back and forth.
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map_or(root.join("target"), PathBuf::from)
        .join("capi");
    let status = Command::new(cargo)
        .current_dir(root)
        .args([
            "build",
            "-q",
            "--release",
            "-p",
            "leash-c",
            "--lib",
            "--target-dir",
        ])
        .arg(&target)
        .status()?;
    if !status.success() {
        bail!("cargo build --release -p leash-c --lib failed");
    }
    let bin = target.join("bench_roundtrip_c");
    let status = Command::new("cc")
        .args(["-std=c11", "-O2", "-I"])
        .arg(root.join("client-sdk/include"))
        .arg(root.join("client-sdk/examples/c/bench_roundtrip.c"))
        .arg(target.join("release/libleash.a"))
        .args(client_sdk::NATIVE_STATIC_LIBS)
        .arg("-o")
        .arg(&bin)
        .status()
        .context("cc")?;
    if !status.success() {
        bail!("cc bench_roundtrip.c failed");
    }
    Ok(bin)
}

fn parse(stdout: &[u8]) -> anyhow::Result<Histogram<u64>> {
    let mut h = histogram();
    for line in String::from_utf8_lossy(stdout).lines() {
        let ns: u64 = line
            .trim()
            .parse()
            .with_context(|| format!("bad latency {line:?}"))?;
        h.saturating_record(ns.max(1));
    }
    if h.is_empty() {
        bail!("no latencies");
    }
    Ok(h)
}

/// A daemon of its own for the row `name`, with `--rt` when the report runs real-time (as its
/// daemon rows do); returns the vehicle it serves.
fn own_daemon(daemon: &Path, name: &str, rt: bool) -> anyhow::Result<(String, DaemonProcess)> {
    let vehicle = format!(
        "bench{}{}",
        std::process::id(),
        name.replace(['+', '-'], "")
    );
    let extra: &[&str] = if rt { &["--rt"] } else { &[] };
    let child = launch_daemon(daemon, std::slice::from_ref(&vehicle), extra)?;
    Ok((vehicle, child))
}

fn foreign(
    name: &str,
    mut cmd: Command,
    daemon: &Path,
    ticks: usize,
    rate_hz: f64,
    rt: bool,
) -> anyhow::Result<(Row, Histogram<u64>)> {
    let (vehicle, child) = own_daemon(daemon, name, rt)?;
    let pid = child.pid();
    cmd.arg(&vehicle).arg(ticks.to_string());
    if rate_hz > 0.0 {
        cmd.arg(rate_hz.to_string());
    }
    let cpu0 = cpu_seconds(pid);
    let wall0 = Instant::now();
    let out = cmd
        .output()
        .with_context(|| format!("running the {name} client"))?;
    if !out.status.success() {
        bail!(
            "{name} client failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let cpu = cpu0
        .zip(cpu_seconds(pid))
        .map(|(a, b)| 100.0 * (b - a) / wall0.elapsed().as_secs_f64());
    let h = parse(&out.stdout)?;
    Ok((
        Row::from_histogram(name, "event", false, 1, rate_hz, &h, cpu, None),
        h,
    ))
}

fn rust(
    daemon: &Path,
    ticks: usize,
    rate_hz: f64,
    rt: bool,
    name: &str,
) -> anyhow::Result<(Row, Histogram<u64>)> {
    let (vehicle, child) = own_daemon(daemon, name, rt)?;
    let mut client = Client::builder()
        .vehicle(&vehicle)
        .deadline(Duration::from_millis(50))
        .create()?;
    if !client.wait_connected(Duration::from_secs(15)) {
        bail!("filter-daemon did not come up");
    }
    let state = VehicleState {
        position_m: [0.0, 0.0, 5.0],
        tether_length_m: 5.5,
        ..VehicleState::default()
    };
    let nominal = NominalCommand::default();
    let period = (rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / rate_hz));
    let mut h = histogram();
    let cpu0 = cpu_seconds(child.pid());
    let wall0 = Instant::now();
    let mut next = Instant::now();
    for k in 0..ticks + 2000 {
        if let Some(p) = period {
            next += p;
            while Instant::now() < next {
                if next.saturating_duration_since(Instant::now()) > Duration::from_micros(200) {
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
        }
        let t = Instant::now();
        client.filter(&state, &nominal, Duration::from_millis(50))?;
        let ns = t.elapsed().as_nanos() as u64;
        if k >= 2000 {
            h.saturating_record(ns.max(1));
        }
    }
    let cpu = cpu0
        .zip(cpu_seconds(child.pid()))
        .map(|(a, b)| 100.0 * (b - a) / wall0.elapsed().as_secs_f64());
    Ok((
        Row::from_histogram(name, "event", false, 1, rate_hz, &h, cpu, None),
        h,
    ))
}

/// The rows: `client-{rust,c,python}` free-running and `-1kHz`, the daemon with `--rt` when
/// `rt` (as the daemon rows), no background load. Python is measured when a
/// Python with the iceoryx2 wheel is found (`LEASH_PYTHON`, else `target/py-venv/bin/python`
/// as `.ci/run` creates it); otherwise its rows are left out with a message.
pub fn measure(
    daemon: &Path,
    ticks: usize,
    rt: bool,
) -> anyhow::Result<Vec<(Row, Histogram<u64>)>> {
    let root = checkout()?;
    let c = build_c(&root)?;
    let python = std::env::var_os("LEASH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target/py-venv/bin/python"));
    let python_ok = Command::new(&python)
        .args(["-c", "import iceoryx2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !python_ok {
        eprintln!(
            "leash-bench: no Python with the iceoryx2 wheel at {} (set LEASH_PYTHON): Python client rows left out",
            python.display()
        );
    }
    let mut rows = Vec::new();
    for (suffix, rate) in [("", 0.0), ("-1kHz", 1000.0)] {
        let n = if rate > 0.0 { ticks.min(5000) } else { ticks };
        rows.push(rust(daemon, n, rate, rt, &format!("client-rust{suffix}"))?);
        rows.push(foreign(
            &format!("client-c{suffix}"),
            Command::new(&c),
            daemon,
            n,
            rate,
            rt,
        )?);
        if python_ok {
            let mut cmd = Command::new(&python);
            cmd.arg(root.join("client-sdk/python/examples/bench_roundtrip.py"));
            rows.push(foreign(
                &format!("client-python{suffix}"),
                cmd,
                daemon,
                n,
                rate,
                rt,
            )?);
        }
    }
    Ok(rows)
}
