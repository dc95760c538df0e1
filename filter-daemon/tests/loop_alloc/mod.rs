//! Shared body of `daemon_loop_no_alloc_{event,spin}.rs`: the whole serving loop of a real
//! `Daemon` (WaitSet wake-ups or busy polling, receiving, filtering, publishing, notifying, the
//! histograms, the watchdog's fallback commands) runs on a thread whose every allocation is
//! counted. Steady state must allocate nothing. One daemon per test binary, since the count
//! covers every watched thread of the process.

use crate::common::{Rng, envelope_state, nominal_command};
use client_sdk::prelude::*;
use filter_daemon::alloc_counter::{watch_this_thread, watched_allocations};
use filter_daemon::daemon::{DaemonConfig, LoopMode, RunOptions, spawn};
use filter_daemon::{FilterConfig, SafetyFilter};
use std::time::Duration;

const TIMEOUT: Duration = Duration::from_secs(1);

pub fn serving_loop_allocates_nothing_in_steady_state(mode: LoopMode) {
    let vehicle = format!("loopalloc{}", std::process::id());
    let mut config = DaemonConfig::default();
    config.daemon.vehicles = vec![vehicle.clone()];
    // No housekeeping or summary inside the measured windows: those are periodic, not per tick.
    config.daemon.housekeeping_period_ms = 30_000.0;
    config.daemon.summary_period_s = 600.0;
    let options = RunOptions {
        vehicles: vec![VehicleId::new(&vehicle).unwrap()],
        mode,
        histogram_log: None,
        handle_signals: false,
    };
    let daemon = spawn(config, options, watch_this_thread).expect("the daemon starts");
    let mut client = Client::builder()
        .vehicle(&vehicle)
        .deadline(TIMEOUT)
        .create()
        .unwrap();
    let sampler = SafetyFilter::new(FilterConfig::default()).unwrap();
    let mut rng = Rng::new(11);
    let inputs: Vec<_> = (0..500)
        .map(|_| {
            (
                envelope_state(&sampler, &mut rng),
                nominal_command(&mut rng),
            )
        })
        .collect();
    let round_trips = |client: &mut Client| {
        let mut modified = 0;
        for (s, n) in &inputs {
            let cmd = client.filter(s, n, TIMEOUT).expect("the daemon answers");
            assert!(cmd.accel_mps2.iter().all(|a| a.is_finite()));
            modified += (cmd.status() == Some(CommandStatus::Modified)) as u32;
        }
        modified
    };
    // The inputs stop: the watchdog publishes flagged fallback commands.
    let watchdog_episode = |client: &mut Client| {
        std::thread::sleep(Duration::from_millis(100));
        let mut fallbacks = 0;
        let until = std::time::Instant::now() + Duration::from_millis(100);
        while std::time::Instant::now() < until {
            let cmd = client
                .recv_filtered(TIMEOUT)
                .expect("fallback commands flow");
            fallbacks += (cmd.reason() == Some(FallbackReason::Watchdog)) as u32;
        }
        assert!(fallbacks > 0, "the watchdog must publish fallback commands");
    };

    // The daemon starts on its thread: wait until it answers.
    let (s0, n0) = &inputs[0];
    let ready = (0..50).any(|_| client.filter(s0, n0, Duration::from_millis(200)).is_ok());
    assert!(ready, "the daemon never answered");
    // Warm-up: first loans, first wake-ups, one watchdog episode.
    round_trips(&mut client);
    watchdog_episode(&mut client);
    round_trips(&mut client);

    let before = watched_allocations();
    let mut modified = 0;
    for _ in 0..4 {
        modified += round_trips(&mut client);
    }
    let steady = watched_allocations() - before;
    watchdog_episode(&mut client);
    round_trips(&mut client);
    let with_watchdog = watched_allocations() - before;

    daemon.stop().expect("the daemon stops cleanly");

    assert!(modified > 100, "the QP path must be exercised ({modified})");
    assert_eq!(
        steady, 0,
        "{steady} allocations on the serving thread in 2000 steady-state ticks"
    );
    assert_eq!(
        with_watchdog, 0,
        "{with_watchdog} allocations on the serving thread across a watchdog episode"
    );
}
