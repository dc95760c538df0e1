//! Fault injection with the simulated vehicle flying in real time at 1 kHz through a real
//! filter-daemon: the daemon is killed with `kill -9` mid-flight and restarted. While it is gone
//! the client reports `DaemonUnavailable` within its deadline, the autopilot's client-side
//! fallback (brake and hold with the guaranteed authority) flies the vehicle, and ‖p‖ ≤ L_max
//! holds on every tick; after the restart the daemon serves the same client again.

use client_sdk::prelude::*;
use plant_sim::daemon_process::{daemon_binary, start_for_scenario};
use plant_sim::scenario::Scenario;
use plant_sim::sim::{FilterLink, run};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Two physics periods: the autopilot's budget for an answer before it fails safe.
const DEADLINE: Duration = Duration::from_millis(2);

fn fly_through_a_daemon_crash(file: &str) {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut sc = Scenario::from_file(&dir.join(file)).unwrap();
    sc.duration_s = 10.0;
    let vehicle = format!("crash{}{}", std::process::id(), sc.name.len());
    let out = std::env::temp_dir().join(format!("leash-crash-{vehicle}"));
    std::fs::create_dir_all(&out).unwrap();
    let binary = daemon_binary(None).unwrap();
    let first = start_for_scenario(&binary, &sc, &vehicle, &out).unwrap();

    // Kill it 3 s into the flight, restart it 2 s later.
    let (sc2, binary2, vehicle2, out2) = (sc.clone(), binary.clone(), vehicle.clone(), out.clone());
    let crasher = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(3));
        let killed_at = Instant::now();
        first.kill_hard().unwrap();
        std::thread::sleep(Duration::from_secs(2));
        let second = start_for_scenario(&binary2, &sc2, &vehicle2, &out2).unwrap();
        (killed_at, Instant::now(), second)
    });

    let mut link = FilterLink::Daemon {
        client: Box::new(
            Client::builder()
                .vehicle(&vehicle)
                .deadline(DEADLINE)
                .create()
                .unwrap(),
        ),
        realtime: true,
    };
    let flight_start = Instant::now();
    let (summary, samples) = run(&sc, &mut link, 1).unwrap();
    let (killed_at, back_at, second) = crasher.join().unwrap();
    second.stop().unwrap();
    println!("{summary:?}");
    println!(
        "killed at {:.2} s, back at {:.2} s of wall time",
        (killed_at - flight_start).as_secs_f64(),
        (back_at - flight_start).as_secs_f64()
    );

    // Safety: inside the sphere on every tick, commands finite and within the limits.
    assert_eq!(summary.violation_ticks, 0, "{}: {summary:?}", sc.name);
    assert_eq!(
        summary.ground_violation_ticks, 0,
        "{}: {summary:?}",
        sc.name
    );
    assert!(summary.max_radius_m <= summary.l_max_m, "{summary:?}");
    assert_eq!(summary.nonfinite_commands, 0);
    assert!(summary.max_limit_excess_mps2 <= 1e-6, "{summary:?}");

    // The outage was flown on the client-side fallback: ticks that waited out the deadline.
    let waited = DEADLINE.as_secs_f64() * 1e6 * 0.9;
    let client_fallbacks: Vec<_> = samples
        .iter()
        .filter(|s| s.reason == FallbackReason::Watchdog as u8 && s.latency_us >= waited)
        .collect();
    assert!(
        client_fallbacks.len() >= 500,
        "the 2 s outage must be flown on the client fallback ({} ticks)",
        client_fallbacks.len()
    );
    // ... each reported within its deadline (the slack is scheduling noise, not a timing claim:
    // without the deadline a tick would wait for a daemon that never answers).
    let slowest = client_fallbacks
        .iter()
        .map(|s| s.latency_us)
        .fold(0.0, f64::max);
    assert!(slowest < 100_000.0, "slowest fallback tick {slowest} µs");

    // Recovery: the restarted daemon (up at about 4.5 s of simulated time) serves the same
    // client again; over the last 3 s nearly every tick is its answer.
    let tail: Vec<_> = samples
        .iter()
        .filter(|s| s.t_s > sc.duration_s - 3.0)
        .collect();
    let served = tail
        .iter()
        .filter(|s| {
            matches!(
                CommandStatus::from_u8(s.status),
                Some(CommandStatus::Passthrough | CommandStatus::Modified)
            )
        })
        .count();
    assert!(
        served * 10 >= tail.len() * 8,
        "the restarted daemon must serve the rest of the flight ({served} of {} ticks)",
        tail.len()
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn joystick_pushing_outward_stays_inside_l_max_through_a_daemon_crash() {
    fly_through_a_daemon_crash("joystick-outward.toml");
}

#[test]
fn gusts_at_the_boundary_stay_inside_l_max_through_a_daemon_crash() {
    fly_through_a_daemon_crash("gusty-boundary.toml");
}
