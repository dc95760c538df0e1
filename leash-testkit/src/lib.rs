//! A counting global allocator for allocation tests and benchmarks: install it with
//! `#[global_allocator] static A: CountingAlloc = CountingAlloc;` and wrap the code under test
//! in [`count_allocations`], or mark a whole thread with [`watch_this_thread`] and read
//! [`watched_allocations`].

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Forwards to the system allocator and counts allocations while counting is on.
#[derive(Debug)]
pub struct CountingAlloc;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static WATCHED_ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    // Const-initialised and without a destructor: reading it never allocates.
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

#[inline]
fn count() {
    if COUNTING.load(Ordering::Relaxed) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
    if WATCHED.try_with(Cell::get).unwrap_or(false) {
        WATCHED_ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Runs `f` and returns its result with the number of allocations (and reallocations) made by
/// any thread meanwhile. Only meaningful when [`CountingAlloc`] is the global allocator; the
/// count is process-wide, so do not run two counted sections at once.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let r = f();
    COUNTING.store(false, Ordering::SeqCst);
    (r, ALLOCS.load(Ordering::SeqCst))
}

/// Counts every later allocation (and reallocation) made by the calling thread into
/// [`watched_allocations`], for as long as the thread lives.
pub fn watch_this_thread() {
    WATCHED.with(|w| w.set(true));
}

/// Allocations made so far by the threads marked with [`watch_this_thread`].
pub fn watched_allocations() -> u64 {
    WATCHED_ALLOCS.load(Ordering::SeqCst)
}
