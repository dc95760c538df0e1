//! Allocation counts per tick, measured in this process with a counting global allocator: the
//! filter call alone, and the daemon's serving loop (an embedded daemon against an in-process
//! client, only the daemon's thread counted).

use crate::workload::stamped;
use client_sdk::prelude::*;
use filter_daemon::daemon::{DaemonConfig, LoopMode, RunOptions, spawn};
use leash_filter::{FilterConfig, SafetyFilter};
use leash_testkit::{count_allocations as counted, watch_this_thread, watched_allocations};
use std::sync::OnceLock;
use std::time::Duration;

/// Allocations per `SafetyFilter::filter` call in steady state.
pub fn filter_allocs_per_tick(
    config: &FilterConfig,
    inputs: &[(VehicleState, NominalCommand)],
    restamp: bool,
) -> f64 {
    let mut filter = SafetyFilter::new(config.clone()).expect("a valid config");
    for (k, input) in inputs.iter().enumerate() {
        let (s, n) = stamped(k, input, restamp);
        filter.filter(&s, &n);
    }
    let (_, allocs) = counted(|| {
        for (k, input) in inputs.iter().enumerate() {
            let (s, n) = stamped(inputs.len() + k, input, restamp);
            std::hint::black_box(filter.filter(&s, &n));
        }
    });
    allocs as f64 / inputs.len() as f64
}

/// Allocations per tick of the daemon's whole serving loop in `mode` (wake-up or spin,
/// receive, filter, publish, notify, histograms), in steady state: a daemon embedded on a
/// thread of this process, only that thread counted; the hybrid client ticks at 1 kHz so that
/// the daemon's hybrid wait spins. Measured once per mode, then cached.
pub fn daemon_tick_allocs(mode: crate::workload::Mode) -> Option<f64> {
    use crate::workload::Mode;
    static CACHE: [OnceLock<Option<f64>>; 3] = [OnceLock::new(), OnceLock::new(), OnceLock::new()];
    let slot = match mode {
        Mode::Event => 0,
        Mode::Hybrid => 1,
        Mode::Spin => 2,
    };
    *CACHE[slot].get_or_init(|| {
        let vehicle = format!("benchalloc{}{}", std::process::id(), mode.as_str());
        let mut config = DaemonConfig::default();
        config.daemon.vehicles = vec![vehicle.clone()];
        config.daemon.wait.mode = mode.daemon_wait();
        // Housekeeping and summaries are periodic work, not tick work: keep them out.
        config.daemon.housekeeping_period_ms = 30_000.0;
        config.daemon.summary_period_s = 600.0;
        let options = RunOptions {
            vehicles: vec![VehicleId::new(&vehicle).ok()?],
            mode: if mode == Mode::Spin {
                LoopMode::Spin
            } else {
                LoopMode::Event
            },
            histogram_log: None,
            handle_signals: false,
        };
        let daemon = spawn(config, options, watch_this_thread).ok()?;
        let mut client = Client::builder()
            .vehicle(&vehicle)
            .deadline(Duration::from_secs(1))
            .wait(mode.client_wait())
            .create()
            .ok()?;
        let period = (mode == Mode::Hybrid).then(|| Duration::from_millis(1));
        let mut next = std::time::Instant::now();
        let inputs = crate::workload::envelope_inputs(1000);
        let mut before = 0;
        let mut answered = true;
        for (pass, (s, n)) in inputs.iter().cycle().take(3000).enumerate() {
            if pass == 1000 {
                before = watched_allocations();
            }
            crate::workload::pace(&mut next, period);
            answered &= client.filter(s, n, Duration::from_secs(1)).is_ok();
        }
        let allocs = watched_allocations() - before;
        daemon.stop().ok()?;
        answered.then_some(allocs as f64 / 2000.0)
    })
}
