//! Shared body of `daemon_loop_no_alloc_{event,spin}.rs`: the whole serving loop of a real
//! `Daemon` (WaitSet wake-ups or busy polling, receiving, filtering, publishing, notifying, the
//! histograms, the watchdog's fallback commands) runs on a thread whose every allocation is
//! counted. Steady state must allocate nothing and log nothing: a tracing subscriber with every
//! level enabled counts the events logged on the serving thread. In spin mode the serving thread
//! must also never block (no lock wait, no sleep, no blocking call): its voluntary context
//! switches, from /proc, stay constant. One daemon per test binary, since the counts cover the
//! whole process.

use crate::common::{Rng, envelope_state, nominal_command};
use client_sdk::prelude::*;
use filter_daemon::daemon::{DaemonConfig, LoopMode, RunOptions, WaitMode, spawn};
use filter_daemon::{FilterConfig, SafetyFilter};
use iceoryx2::prelude::{NodeBuilder, SignalHandlingMode, ipc};
use leash_testkit::{watch_this_thread, watched_allocations};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tracing_subscriber::layer::{Context, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;

static DAEMON_EVENTS: AtomicU64 = AtomicU64::new(0);
static DAEMON_TID: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// The serving thread's (voluntary, involuntary) context switches.
fn switches() -> (u64, u64) {
    let tid = DAEMON_TID.load(Ordering::Relaxed);
    let status = std::fs::read_to_string(format!("/proc/self/task/{tid}/status")).unwrap();
    let get = |k: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(k))
            .unwrap()
            .trim()
            .parse::<u64>()
            .unwrap()
    };
    (
        get("voluntary_ctxt_switches:"),
        get("nonvoluntary_ctxt_switches:"),
    )
}

/// Counts every tracing event (all levels enabled) logged on the daemon's serving thread.
struct CountDaemonEvents;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for CountDaemonEvents {
    fn on_event(&self, _event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        if std::thread::current().name() == Some("leash-daemon") {
            DAEMON_EVENTS.fetch_add(1, Ordering::Relaxed);
        }
    }
}

const TIMEOUT: Duration = Duration::from_secs(1);

/// `wait` is the daemon's `[daemon.wait]` mode (the event loop's); `pace` a fixed tick period
/// of the client (an autopilot at a fixed rate, which gives the hybrid wait a cadence to learn).
/// Returns the daemon's last diagnostics sample.
pub fn serving_loop_allocates_nothing_in_steady_state(
    mode: LoopMode,
    wait: WaitMode,
    pace: Option<Duration>,
) -> Diagnostics {
    tracing_subscriber::registry()
        .with(CountDaemonEvents)
        .with(tracing_subscriber::filter::LevelFilter::TRACE)
        .init();
    let vehicle = format!("loopalloc{}", std::process::id());
    let mut config = DaemonConfig::default();
    config.daemon.vehicles = vec![vehicle.clone()];
    // No housekeeping or summary inside the measured windows: those are periodic, not per tick.
    config.daemon.housekeeping_period_ms = 30_000.0;
    config.daemon.summary_period_s = 600.0;
    config.daemon.wait.mode = wait;
    let options = RunOptions {
        vehicles: vec![VehicleId::new(&vehicle).unwrap()],
        mode,
        histogram_log: None,
        handle_signals: false,
    };
    let daemon = spawn(config, options, || {
        watch_this_thread();
        // SAFETY: gettid has no preconditions.
        DAEMON_TID.store(unsafe { libc::gettid() }, Ordering::Relaxed);
    })
    .expect("the daemon starts");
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
        let mut next = std::time::Instant::now();
        for (s, n) in &inputs {
            if let Some(p) = pace {
                next += p;
                let early = next.checked_sub(Duration::from_micros(100)).unwrap_or(next);
                std::thread::sleep(early.saturating_duration_since(std::time::Instant::now()));
                while std::time::Instant::now() < next {
                    std::hint::spin_loop();
                }
            }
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
    let events_before = DAEMON_EVENTS.load(Ordering::Relaxed);
    let sw0 = switches();
    let mut modified = 0;
    for _ in 0..4 {
        modified += round_trips(&mut client);
    }
    let steady = watched_allocations() - before;
    let steady_events = DAEMON_EVENTS.load(Ordering::Relaxed) - events_before;
    let sw1 = switches();
    watchdog_episode(&mut client);
    round_trips(&mut client);
    let with_watchdog = watched_allocations() - before;

    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let reader = filter_daemon::stats::DiagnosticsReader::open(&node, client.vehicle()).unwrap();
    daemon.stop().expect("the daemon stops cleanly");
    let last = reader
        .latest()
        .unwrap()
        .expect("the daemon publishes diagnostics when it stops");

    assert!(modified > 100, "the QP path must be exercised ({modified})");
    assert!(
        DAEMON_EVENTS.load(Ordering::Relaxed) > 0,
        "the counter must see the daemon's start-up and watchdog logs"
    );
    assert_eq!(
        steady_events, 0,
        "{steady_events} log events on the serving thread in 2000 steady-state ticks"
    );
    assert_eq!(
        steady, 0,
        "{steady} allocations on the serving thread in 2000 steady-state ticks"
    );
    if mode == LoopMode::Spin {
        assert_eq!(
            sw1.0,
            sw0.0,
            "the spinning serving thread blocked {} times in 2000 ticks",
            sw1.0 - sw0.0
        );
    }
    assert_eq!(
        with_watchdog, 0,
        "{with_watchdog} allocations on the serving thread across a watchdog episode"
    );
    last
}
