//! The daemon's serving loop in spin mode allocates nothing in steady state (see loop_alloc/mod.rs).

mod common;
mod loop_alloc;

use filter_daemon::daemon::{LoopMode, WaitMode};
use leash_testkit::CountingAlloc;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn serving_loop_allocates_nothing_in_spin_mode() {
    let last = loop_alloc::serving_loop_allocates_nothing_in_steady_state(
        LoopMode::Spin,
        WaitMode::Hybrid,
        None,
    );
    assert_eq!(last.wait_mode, client_sdk::WaitInForce::Spin as u8);
}
