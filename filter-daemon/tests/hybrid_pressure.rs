//! Under CPU pressure a hybrid daemon stops spinning, waits on the event instead, and says so
//! in `stats`. A starved daemon wakes on the event after its windows have passed, so it rarely
//! spins and few spins are preempted; it gets there because it reads the commands late
//! (`hybrid-degraded`), or because the commands it reads late lose their cadence
//! (`hybrid-learning`). The degrade rules themselves are unit-tested in `daemon/wait.rs`. A
//! binary of its own: its busy threads would slow the other process tests down.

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

/// Every thread of process `pid`.
fn threads(pid: u32) -> Vec<i32> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .map(|t| t.unwrap().file_name().to_string_lossy().parse().unwrap())
        .collect()
}

/// Pins every thread of process `pid` to `cpu`.
fn pin_process(pid: u32, cpu: usize) {
    for tid in threads(pid) {
        match realtime::pin_thread(tid, cpu) {
            Err(e) if e.raw_os_error() != Some(libc::ESRCH) => panic!("pinning {tid}: {e}"),
            _ => {} // pinned, or the thread is gone
        }
    }
}

/// Gives every thread of process `pid` the lowest weight, so that busy threads take the CPU
/// from its spins.
fn lowest_weight(pid: u32) {
    for tid in threads(pid) {
        // SAFETY: a plain syscall on thread `tid` of our own child (ESRCH if it is gone).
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
    // The daemon (no --rt: SCHED_OTHER) is pinned to CPU 0; the client ticks at 200 Hz from
    // CPU 1. Calm first: 200 ticks of learning and spinning, until stats show it spinning (a
    // busy machine may take another round or two). Then the daemon drops to nice 19 and two
    // busy threads take CPU 0 for 300 ticks. (At nice 0 the daemon, asleep most of the time,
    // keeps its CPU for its short spins against them and rightly goes on spinning.)
    pin_process(daemon.pid(), 0);
    pin_self(1);
    let mut c = client(&v);
    let period = Duration::from_millis(5);
    let spins = |s: &filter_daemon::stats::VehicleStats| s.spin_hits + s.spin_misses;
    let is_calm = |s: &filter_daemon::stats::VehicleStats| {
        (s.learned_period_ms - 5.0).abs() < 1.0 && spins(s) > 100
    };
    let tick = |c: &mut Client, next: &mut Instant| {
        *next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
        // Answers under pressure may come late or not at all; neither is this test's concern.
        let _ = c.filter(&hover_state(), &NominalCommand::default(), DEADLINE);
    };
    let mut calm = None;
    for _round in 0..3 {
        let mut next = Instant::now();
        for _ in 0..200 {
            tick(&mut c, &mut next);
        }
        // Let a diagnostics sample (every 0.5 s) show the calm phase.
        std::thread::sleep(Duration::from_millis(700));
        let s = vehicle_stats(&v);
        let done = is_calm(&s);
        calm = Some(s);
        if done {
            break;
        }
    }
    let calm = calm.unwrap();
    // Not spinning, and stats say why: it degraded, or has no cadence to spin for.
    let says_why = |s: &filter_daemon::stats::VehicleStats| {
        s.wait_degradations > 0
            || s.wait_mode == "hybrid-learning"
            || s.wait_mode == "hybrid-degraded"
    };
    if !is_calm(&calm) {
        // Other work holds both CPUs already: the pressure is the machine's own, and the
        // daemon must have stopped spinning under it and say why.
        assert!(
            says_why(&calm),
            "neither spinning for the 5 ms period nor saying why: {calm:?}"
        );
        eprintln!("no calm phase in 3 rounds: judged under the machine's own load");
        return;
    }
    lowest_weight(daemon.pid());
    let stop = Arc::new(AtomicBool::new(false));
    let hogs: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                pin_self(0);
                while !stop.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            })
        })
        .collect();
    let mut next = Instant::now();
    for _ in 0..300 {
        tick(&mut c, &mut next);
    }
    std::thread::sleep(Duration::from_millis(700));
    let pressed = vehicle_stats(&v);
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().unwrap();
    }
    // Under pressure it stopped spinning for most of the 300 ticks, and stats say why: its
    // spins lost the CPU or it read the commands late, and it degraded; or the commands it
    // read late no longer had a cadence (hybrid-learning, on the event).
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
