//! The daemon's steady-state tick (receive the state and the nominal command, filter, publish,
//! notify, record the histograms, the watchdog check) allocates nothing. Upstream iceoryx2 0.10
//! allocated once per loaned sample; the vendored patch removes it
//! (vendor/UPSTREAM.md). The client runs in the same process; only the daemon side
//! is counted. `daemon_loop_no_alloc_*.rs` count the whole serving loop, wake-ups included.

mod common;
use client_sdk::prelude::*;
use common::{Rng, envelope_state, nominal_command};
use filter_daemon::daemon::{DaemonParams, VehicleWorker};
use filter_daemon::{FilterConfig, SafetyFilter};
use iceoryx2::prelude::*;
use leash_testkit::{CountingAlloc, count_allocations};
use std::time::Duration;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn steady_state_daemon_tick_allocates_nothing() {
    let vehicle = format!("alloc{}", std::process::id());
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let params = DaemonParams {
        vehicles: vec![vehicle.clone()],
        ..DaemonParams::default()
    };
    let mut worker = VehicleWorker::new(
        &node,
        VehicleId::new(&vehicle).unwrap(),
        &FilterConfig::default(),
        &params,
    )
    .unwrap();
    let mut client = Client::builder().vehicle(&vehicle).create().unwrap();
    let sampler = SafetyFilter::new(FilterConfig::default()).unwrap();
    let mut rng = Rng::new(3);
    let inputs: Vec<_> = (0..500)
        .map(|_| {
            (
                envelope_state(&sampler, &mut rng),
                nominal_command(&mut rng),
            )
        })
        .collect();
    // Returns the filtered command and the allocations of the daemon side of the tick.
    let mut tick = |s: &VehicleState, n: &NominalCommand| {
        client.publish_state(s).unwrap();
        client.publish_nominal(n).unwrap();
        let (answered, allocs) = count_allocations(|| {
            let answered = worker.process_nominals();
            worker.watchdog(monotonic_ns());
            answered
        });
        assert_eq!(answered, 1);
        let cmd = client.recv_filtered(Duration::from_secs(1)).unwrap();
        assert!(cmd.accel_mps2.iter().all(|a| a.is_finite()));
        (cmd, allocs)
    };
    for (s, n) in &inputs {
        tick(s, n);
    }
    let (mut modified, mut allocs) = (0, 0);
    for _ in 0..4 {
        for (s, n) in &inputs {
            let (cmd, a) = tick(s, n);
            modified += (cmd.status() == Some(CommandStatus::Modified)) as u32;
            allocs += a;
        }
    }
    assert!(modified > 100, "the QP path must be exercised ({modified})");
    let ticks = 4 * inputs.len();
    assert_eq!(allocs, 0, "{allocs} allocations in {ticks} daemon ticks");
    assert_eq!(worker.counters.ticks, 5 * inputs.len() as u64);
}
