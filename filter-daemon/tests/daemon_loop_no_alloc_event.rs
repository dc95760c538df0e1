//! The daemon's serving loop in event mode allocates nothing in steady state (see loop_alloc/mod.rs).

mod common;
mod loop_alloc;

use filter_daemon::daemon::LoopMode;
use leash_testkit::CountingAlloc;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn serving_loop_allocates_nothing_in_event_mode() {
    loop_alloc::serving_loop_allocates_nothing_in_steady_state(LoopMode::Event);
}
