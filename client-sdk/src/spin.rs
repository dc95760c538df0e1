//! Busy-polling that gives way: a spin that hands its CPU to any thread queued behind it every
//! few microseconds.
//!
//! Why: on a virtual machine the scheduler avoids waking a thread onto an idle vCPU (the
//! hypervisor reports a halted vCPU as preempted), so a client woken by its timer can be queued
//! behind a spinning daemon on the daemon's own CPU, and wait there until the spin ends. On
//! this 2-vCPU VM that was 130-200 µs of every 100 Hz round trip, and made the daemon's
//! hybrid spins miss nearly every command. A `sched_yield` every [`YIELD_EVERY_NS`] lets such
//! a thread run at once (and the daemon and client yield to each other while they share a
//! CPU); with nobody queued it returns at once, a syscall and no switch.

/// How often a spin gives way, ns.
/// cbindgen:ignore
pub const YIELD_EVERY_NS: u64 = 4_000;

/// When a spin last gave way.
#[derive(Debug, Clone, Copy)]
pub struct Courtesy {
    last_ns: u64,
}

impl Courtesy {
    /// A spin that starts at `now_ns` (any clock, as long as [`Courtesy::due`] gets the same).
    pub fn new(now_ns: u64) -> Self {
        Self { last_ns: now_ns }
    }

    /// True, once every [`YIELD_EVERY_NS`] of `now_ns`, when the spin should give way.
    pub fn due(&mut self, now_ns: u64) -> bool {
        let due = now_ns.saturating_sub(self.last_ns) >= YIELD_EVERY_NS;
        if due {
            self.last_ns = now_ns;
        }
        due
    }
}

/// Gives the CPU to any runnable thread queued on it; returns at once when there is none.
pub fn give_way() {
    // SAFETY: sched_yield has no arguments and no preconditions.
    unsafe { libc::sched_yield() };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn due_once_per_interval() {
        let mut c = Courtesy::new(1_000);
        assert!(!c.due(1_000 + YIELD_EVERY_NS - 1));
        assert!(c.due(1_000 + YIELD_EVERY_NS));
        assert!(!c.due(1_000 + YIELD_EVERY_NS + 1));
        assert!(c.due(1_000 + 2 * YIELD_EVERY_NS + 5));
    }
}
