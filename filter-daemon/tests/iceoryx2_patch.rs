//! The vendored iceoryx2 patch (vendor/UPSTREAM.md) replaces the `Rc` of the
//! single-threaded sync policy with a reference count whose blocks are recycled per thread.
//! These tests pin the semantics upstream's `Rc` had (shared ownership, one drop after the last
//! handle, abandonment) and the recycling the patch is for.

use core::cell::Cell;
use core::ptr::NonNull;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::arc_sync_policy::ArcSyncPolicy;
use iceoryx2_cal::arc_sync_policy::single_threaded::SingleThreaded;
use leash_testkit::{CountingAlloc, watch_this_thread, watched_allocations};
use std::rc::Rc;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[derive(Debug)]
struct Probe {
    value: u64,
    drops: Rc<Cell<u32>>,
}
// SAFETY: test only; a probe never leaves its thread.
unsafe impl Send for Probe {}
impl Abandonable for Probe {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}
impl Drop for Probe {
    fn drop(&mut self) {
        self.drops.set(self.drops.get() + 1);
    }
}

fn probe(value: u64, drops: &Rc<Cell<u32>>) -> SingleThreaded<Probe> {
    SingleThreaded::new(Probe {
        value,
        drops: drops.clone(),
    })
    .unwrap()
}

fn address(p: &SingleThreaded<Probe>) -> usize {
    &*p.lock() as *const Probe as usize
}

#[test]
fn shared_ownership_drops_the_value_once_after_the_last_handle() {
    let drops = Rc::new(Cell::new(0));
    let a = probe(7, &drops);
    let b = a.clone();
    assert_eq!(address(&a), address(&b));
    assert_eq!(a.lock().value, 7);
    drop(a);
    assert_eq!(drops.get(), 0);
    assert_eq!(b.lock().value, 7);
    drop(b);
    assert_eq!(drops.get(), 1);
}

#[test]
fn freed_blocks_are_recycled_without_allocating_and_values_stay_intact() {
    let drops = Rc::new(Cell::new(0));
    let first = probe(1, &drops);
    let addr = address(&first);
    drop(first);
    // Every further create/drop cycle reuses the block: no allocation at all (only this test's
    // thread is counted; the others of this binary run alongside).
    watch_this_thread();
    let before = watched_allocations();
    let reused = {
        let mut same = true;
        for i in 0..1000 {
            let p = SingleThreaded::new(Probe {
                value: i,
                drops: drops.clone(),
            })
            .unwrap();
            same &= address(&p) == addr && p.lock().value == i;
        }
        same
    };
    let allocs = watched_allocations() - before;
    assert!(reused, "a freed block is handed out again");
    assert_eq!(allocs, 0, "{allocs} allocations in 1000 create/drop cycles");
    // Many alive at once: distinct blocks, each value intact, every value dropped once.
    let many: Vec<_> = (0..200).map(|i| probe(i, &drops)).collect();
    let mut addrs: Vec<_> = many.iter().map(address).collect();
    addrs.sort_unstable();
    addrs.dedup();
    assert_eq!(addrs.len(), 200);
    for (i, p) in many.iter().enumerate() {
        assert_eq!(p.lock().value, i as u64);
    }
    drop(many);
    assert_eq!(drops.get(), 1201);
}

#[test]
fn a_handle_dropped_on_another_thread_is_freed_there() {
    let value = SingleThreaded::new(Message(41)).unwrap();
    let moved = SendAnyway(value);
    std::thread::spawn(move || {
        let v = moved.into_inner();
        assert_eq!(v.lock().0, 41);
        drop(v);
        // The block went onto this thread's list and is reused here.
        let again = SingleThreaded::new(Message(42)).unwrap();
        assert_eq!(again.lock().0, 42);
    })
    .join()
    .unwrap();
}

#[derive(Debug)]
struct Message(u64);
impl Abandonable for Message {
    unsafe fn abandon_in_place(_this: NonNull<Self>) {}
}
struct SendAnyway(SingleThreaded<Message>);
impl SendAnyway {
    fn into_inner(self) -> SingleThreaded<Message> {
        self.0
    }
}
// SAFETY: the only handle moves with it, as iceoryx2 moves a port's loans with the port.
unsafe impl Send for SendAnyway {}

#[test]
fn abandoning_a_shared_handle_releases_only_that_reference() {
    let drops = Rc::new(Cell::new(0));
    let a = probe(3, &drops);
    let mut b = core::mem::ManuallyDrop::new(a.clone());
    // SAFETY: `b` is abandoned once and never used or dropped again.
    unsafe { SingleThreaded::abandon_in_place(NonNull::from(&mut *b)) };
    assert_eq!(drops.get(), 0);
    assert_eq!(a.lock().value, 3);
    drop(a);
    assert_eq!(drops.get(), 1);
}

#[test]
fn abandoning_the_last_handle_does_not_drop_the_value() {
    let drops = Rc::new(Cell::new(0));
    let mut only = core::mem::ManuallyDrop::new(probe(5, &drops));
    // SAFETY: abandoned once, never used again (the block is leaked, as upstream's Rc was).
    unsafe { SingleThreaded::abandon_in_place(NonNull::from(&mut *only)) };
    assert_eq!(drops.get(), 0);
}
