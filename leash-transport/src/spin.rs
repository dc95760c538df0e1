//! When to stop spinning: the verdicts on the last spins, shared by the daemon's hybrid wait
//! (for the commands it expects) and the client's (for the answers it expects).
//!
//! A spin either caught what it waited for or missed it (it came only after the spin ended),
//! and it may have lost its CPU to another thread on the way. When too many of the last 16
//! spins ([`HISTORY`](crate::spin::SpinVerdicts::HISTORY)) missed or lost the CPU, spinning
//! stops for a hold-off that doubles with each hold-off in a row, so that a machine where
//! spinning never works pays for the retries less and less. A full history of good spins
//! clears the strikes.

/// The last [`HISTORY`](Self::HISTORY) spins' verdicts and the hold-offs earned in a row.
/// `Copy`, no allocation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SpinVerdicts {
    /// One bit per spin, newest lowest: it missed.
    missed: u16,
    /// One bit per spin, newest lowest: it lost its CPU.
    preempted: u16,
    recorded: u32,
    /// Hold-offs in a row, without a full history of good spins between them.
    strikes: u32,
}

impl SpinVerdicts {
    /// Spins judged together (the width of the bit histories).
    pub const HISTORY: u32 = u16::BITS;
    /// Stop when this many of the last [`HISTORY`](Self::HISTORY) spins missed...
    pub const MAX_MISSES: u32 = 12;
    /// ...or this many lost their CPU.
    pub const MAX_PREEMPTED: u32 = 4;
    /// The first hold-off, ns.
    pub const HOLD_OFF_NS: u64 = 2_000_000_000;
    /// At most this many doublings of the hold-off (64 s).
    pub const MAX_BACKOFF_SHIFT: u32 = 5;

    /// Records one spin. Returns the hold-off to stop spinning for, ns, when the full history
    /// has too many misses or preemptions; the history then starts over.
    pub fn record(&mut self, missed: bool, preempted: bool) -> Option<u64> {
        self.missed = (self.missed << 1) | u16::from(missed);
        self.preempted = (self.preempted << 1) | u16::from(preempted);
        self.recorded = (self.recorded + 1).min(Self::HISTORY);
        if self.recorded < Self::HISTORY {
            return None;
        }
        if self.preempted.count_ones() >= Self::MAX_PREEMPTED
            || self.missed.count_ones() >= Self::MAX_MISSES
        {
            let hold_ns = Self::HOLD_OFF_NS << self.strikes.min(Self::MAX_BACKOFF_SHIFT);
            *self = Self {
                strikes: self.strikes.saturating_add(1),
                ..Self::default()
            };
            Some(hold_ns)
        } else {
            self.strikes = 0;
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::SpinVerdicts as V;

    /// Records a full history; the hold-off it earned, if any.
    fn history(
        v: &mut V,
        missed: impl Fn(u32) -> bool,
        preempted: impl Fn(u32) -> bool,
    ) -> Option<u64> {
        (0..V::HISTORY).fold(None, |held, i| held.or(v.record(missed(i), preempted(i))))
    }

    #[test]
    fn misses_or_preemptions_over_a_full_history_earn_a_hold_off() {
        let mut v = V::default();
        assert_eq!(
            history(&mut v, |i| i < 11, |i| i < 3),
            None,
            "11 misses, 3 preempted"
        );
        assert_eq!(history(&mut v, |_| true, |_| false), Some(V::HOLD_OFF_NS));
        let mut p = V::default();
        assert_eq!(
            history(&mut p, |_| false, |i| i % 4 == 0),
            Some(V::HOLD_OFF_NS),
            "4 of 16"
        );
        // Nothing is judged before the history is full.
        let mut early = V::default();
        assert!((1..V::HISTORY).all(|_| early.record(true, true).is_none()));
    }

    #[test]
    fn hold_offs_in_a_row_double_up_to_the_cap_and_a_good_history_resets_them() {
        let mut v = V::default();
        let held: Vec<_> = (0..8)
            .map(|_| history(&mut v, |_| true, |_| false).unwrap())
            .collect();
        assert_eq!(
            &held[..3],
            &[V::HOLD_OFF_NS, 2 * V::HOLD_OFF_NS, 4 * V::HOLD_OFF_NS]
        );
        assert!(
            held[5..]
                .iter()
                .all(|&h| h == V::HOLD_OFF_NS << V::MAX_BACKOFF_SHIFT)
        );
        assert_eq!(history(&mut v, |_| false, |_| false), None);
        assert_eq!(history(&mut v, |_| true, |_| false), Some(V::HOLD_OFF_NS));
    }
}
