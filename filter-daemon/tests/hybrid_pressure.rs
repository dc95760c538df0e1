//! Under CPU pressure a hybrid daemon stops spinning, waits on the event instead, and says so
//! in `stats`. On this VM it gets there because the commands it answers late lose their
//! cadence (`hybrid-learning`) before enough spins are preempted to degrade it; the degrade
//! rule itself is unit-tested in `daemon/wait.rs`. A binary of its own: its busy threads would
//! slow the other process tests down.

mod common;

use client_sdk::prelude::*;
use common::{DEADLINE, client, hover_state};
use filter_daemon::daemon::realtime;
use filter_daemon::process::{DaemonLaunch, DaemonProcess};
use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

const DAEMON: &str = env!("CARGO_BIN_EXE_filter-daemon");

fn start_daemon(vehicle: &str) -> DaemonProcess {
    let dir = std::env::temp_dir().join(format!("leash-pressure-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("daemon.toml");
    let mut f = std::fs::File::create(&config).unwrap();
    writeln!(
        f,
        "[daemon]\nvehicles = [\"{vehicle}\"]\nsummary-period-s = 0.5\n[daemon.wait]\nspin-budget = 0.5\nspin-lead-us = 1000.0"
    )
    .unwrap();
    DaemonLaunch::with_config_file(DAEMON, config)
        .log(dir.join("daemon.log"))
        .spawn()
        .expect("filter-daemon starts and serves")
}

/// Pins the calling thread to `cpu`.
fn pin_self(cpu: usize) {
    realtime::pin_thread(0, cpu).unwrap();
}

/// Pins every thread of process `pid` to `cpu`, at the lowest weight.
fn pin_process(pid: u32, cpu: usize) {
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let tid: i32 = t.unwrap().file_name().to_string_lossy().parse().unwrap();
        match realtime::pin_thread(tid, cpu) {
            Err(e) if e.raw_os_error() != Some(libc::ESRCH) => panic!("pinning {tid}: {e}"),
            _ => {} // pinned, or the thread is gone
        }
        // SAFETY: a plain syscall on thread `tid` of our own child. The lowest weight: the busy
        // threads take the CPU from its spins.
        unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19) };
    }
}

fn vehicle_stats(v: &str) -> filter_daemon::stats::VehicleStats {
    let out = Command::new(DAEMON)
        .args(["stats", "--vehicle", v, "--format", "json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut all: Vec<filter_daemon::stats::VehicleStats> =
        serde_json::from_slice(&out.stdout).unwrap();
    all.remove(0)
}

#[test]
fn a_hybrid_daemon_degrades_to_event_mode_under_cpu_pressure_and_says_so() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    if std::thread::available_parallelism().map_or(1, |n| n.get()) < 2 {
        eprintln!("needs 2 CPUs: the client must tick on one while the other is contended");
        return;
    }
    let v = format!("t{}-pressure", std::process::id());
    let daemon = start_daemon(&v);
    // The daemon (no --rt: SCHED_OTHER, at nice 19) shares CPU 0 with two busy threads; the
    // client ticks at 200 Hz from CPU 1. After 1 s of learning and spinning freely, the busy
    // threads start, for 1.5 s. (At nice 0 the daemon, asleep most of the time, keeps its CPU
    // for its short spins against them and rightly goes on spinning.)
    pin_process(daemon.pid(), 0);
    let stop = Arc::new(AtomicBool::new(false));
    let mut hogs = Vec::new();
    pin_self(1);
    let mut c = client(&v);
    let period = Duration::from_millis(5);
    let mut next = Instant::now();
    let mut calm = None;
    for k in 0..500u32 {
        if k == 200 {
            // Let a diagnostics sample (every 0.5 s) show the calm phase.
            std::thread::sleep(Duration::from_millis(1200));
            calm = Some(vehicle_stats(&v));
            next = Instant::now();
            for _ in 0..2 {
                let stop = stop.clone();
                hogs.push(std::thread::spawn(move || {
                    pin_self(0);
                    while !stop.load(Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                }));
            }
        }
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        // Answers under pressure may come late or not at all; neither is this test's concern.
        let _ = c.filter(&hover_state(), &NominalCommand::default(), DEADLINE);
    }
    std::thread::sleep(Duration::from_millis(700));
    let pressed = vehicle_stats(&v);
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().unwrap();
    }
    let calm = calm.unwrap();
    // Calm: the wait learned the 5 ms period and spun for most of the 200 ticks.
    let spins = |s: &filter_daemon::stats::VehicleStats| s.spin_hits + s.spin_misses;
    assert!(
        (calm.learned_period_ms - 5.0).abs() < 1.0 && spins(&calm) > 100,
        "{calm:?}"
    );
    // Under pressure it stopped spinning for most of the 300 ticks, and stats say why: its
    // spins lost the CPU and it degraded, or the commands it answered late no longer had a
    // cadence (hybrid-learning, on the event).
    assert!(
        spins(&pressed) - spins(&calm) < 150,
        "{calm:?}\n{pressed:?}"
    );
    assert!(
        pressed.wait_degradations > calm.wait_degradations
            || pressed.wait_mode == "hybrid-learning"
            || pressed.wait_mode == "hybrid-degraded",
        "{pressed:?}"
    );
}
