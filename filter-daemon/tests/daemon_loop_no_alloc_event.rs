//! The daemon's serving loop in event mode allocates nothing in steady state (see loop_alloc/mod.rs).

mod common;
mod loop_alloc;

use filter_daemon::daemon::{LoopMode, WaitMode};
use leash_testkit::CountingAlloc;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn serving_loop_allocates_nothing_in_event_mode() {
    let last = loop_alloc::serving_loop_allocates_nothing_in_steady_state(
        LoopMode::Event,
        WaitMode::Event,
        None,
    );
    assert_eq!(last.wait_mode, client_sdk::WaitInForce::Event as u8);
}
