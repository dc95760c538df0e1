//! The daemon's serving loop in hybrid mode allocates nothing in steady state (see
//! loop_alloc/mod.rs): a client at a fixed 1 kHz, whose cadence the daemon learns and spins for.

mod common;
mod loop_alloc;

use filter_daemon::daemon::{LoopMode, WaitMode};
use leash_testkit::CountingAlloc;
use std::time::Duration;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn serving_loop_allocates_nothing_in_hybrid_mode() {
    let last = loop_alloc::serving_loop_allocates_nothing_in_steady_state(
        LoopMode::Event,
        WaitMode::Hybrid,
        Some(Duration::from_millis(1)),
    );
    // The hybrid path ran: the daemon learned the cadence and spun in its windows, so the
    // counts above cover it. (How many spins hit is the benchmark's business on a shared
    // machine, not a test's.)
    assert!(last.spin_hits + last.spin_misses > 0, "{last:?}");
}
