//! Allocation counts per tick, measured in this process with a counting global allocator: the
//! filter call alone, and the daemon's tick (its `VehicleWorker` against an in-process client,
//! only the daemon side counted).

use client_sdk::prelude::*;
use filter_daemon::alloc_counter::count_allocations as counted;
use filter_daemon::daemon::{DaemonParams, VehicleWorker};
use filter_daemon::{FilterConfig, SafetyFilter};
use iceoryx2::prelude::*;
use std::sync::OnceLock;
use std::time::Duration;

/// Allocations per `SafetyFilter::filter` call in steady state.
pub fn filter_allocs_per_tick(inputs: &[(VehicleState, NominalCommand)]) -> f64 {
    let mut filter = SafetyFilter::new(FilterConfig::default()).expect("default config");
    for (s, n) in inputs {
        filter.filter(s, n);
    }
    let (_, allocs) = counted(|| {
        for (s, n) in inputs {
            std::hint::black_box(filter.filter(s, n));
        }
    });
    allocs as f64 / inputs.len() as f64
}

/// Allocations per daemon tick in steady state (measured once, then cached).
pub fn daemon_tick_allocs() -> Option<f64> {
    static CACHE: OnceLock<Option<f64>> = OnceLock::new();
    *CACHE.get_or_init(|| {
        let vehicle = format!("benchalloc{}", std::process::id());
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .ok()?;
        let params = DaemonParams {
            vehicles: vec![vehicle.clone()],
            ..DaemonParams::default()
        };
        let mut worker = VehicleWorker::new(
            &node,
            VehicleId::new(&vehicle).ok()?,
            &FilterConfig::default(),
            &params,
        )
        .ok()?;
        let mut client = Client::builder().vehicle(&vehicle).create().ok()?;
        let inputs = crate::roundtrip::envelope_inputs(1000);
        let mut total = 0;
        for (pass, (s, n)) in inputs.iter().cycle().take(3000).enumerate() {
            client.publish_state(s).ok()?;
            client.publish_nominal(n).ok()?;
            let (_, a) = counted(|| worker.process_nominals());
            if pass >= 1000 {
                total += a;
            }
            client.recv_filtered(Duration::from_secs(1)).ok()?;
        }
        Some(total as f64 / 2000.0)
    })
}
