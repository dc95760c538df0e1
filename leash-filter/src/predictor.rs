//! The state over the loop's delay, predicted from the commands already sent (BARRIER.md,
//! "Prediction over the delay").
//!
//! A command stamped at `t_c` acts through the inner loop `τ` later, and the state it answers
//! was sampled at `t_s ≤ t_c`. Until `t_c + τ` the vehicle flies commands the filter has
//! already sent: with the inner loop read as a dead time `τ`, the acceleration realised at
//! `t' ∈ [t_s, t_c + τ]` is the command in force at `t' − τ`, plus the drift and the
//! disturbance. So the state at `t_c + τ`, when the new command takes over, is known up to
//! bounded errors, and the barriers are applied there. What the dead time reads wrong (a lag,
//! a jerk limit, the gain) is declared as `robust.inner-loop-error-mps2` and pushed into the
//! prediction in each barrier's worst direction, with the observer's error bound.
//!
//! The history is a fixed ring: no allocation after construction. A prediction whose window
//! reaches before the oldest command kept (the first `τ` after a start, or a ring too short
//! for the command rate) is not made, and the filter uses the full lag margin for that tick.

use crate::config::RobustParams;
use nalgebra::Vector3;

/// Commands kept: 2 s at 1 kHz (the delay and the inner loop's settle window).
pub const HISTORY: usize = 2048;

/// The commands sent, each with the time from which it is in force (the state stamps' clock).
#[derive(Debug, Clone)]
pub struct CommandHistory {
    ring: Box<[(u64, Vector3<f64>); HISTORY]>,
    /// Index of the oldest entry.
    head: usize,
    len: usize,
}

/// A state carried over the delay: position and velocity, and the horizon, s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Position at the end of the horizon, m.
    pub p: Vector3<f64>,
    /// Velocity at the end of the horizon, m/s.
    pub v: Vector3<f64>,
    /// The horizon, s.
    pub horizon_s: f64,
}

impl Prediction {
    /// The same prediction with an extra acceleration `a` acting over the whole horizon (a
    /// worst-case error along one barrier's direction).
    pub fn pushed(&self, a: &Vector3<f64>) -> Self {
        let h = self.horizon_s;
        Self {
            p: self.p + a * (0.5 * h * h),
            v: self.v + a * h,
            ..*self
        }
    }
}

impl Default for CommandHistory {
    fn default() -> Self {
        Self::new()
    }
}

impl CommandHistory {
    /// An empty history (allocates its ring once).
    pub fn new() -> Self {
        Self {
            ring: Box::new([(0, Vector3::zeros()); HISTORY]),
            head: 0,
            len: 0,
        }
    }

    /// Forgets every command.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Commands kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no command is kept.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn at(&self, i: usize) -> (u64, Vector3<f64>) {
        self.ring[(self.head + i) % HISTORY]
    }

    /// The newest entry in force at `t_ns` (at or before it), by bisection: the stamps
    /// increase strictly ([`CommandHistory::record`]). A scan from the newest cost a few µs at
    /// 1 kHz with a quarter-second delay.
    fn in_force_at(&self, t_ns: u64) -> Option<usize> {
        // The first entry after t_ns; the one before it is in force.
        let (mut lo, mut hi) = (0, self.len);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.at(mid).0 <= t_ns {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo.checked_sub(1)
    }

    /// Records `u`, in force from `at_ns`. A time before the newest entry's counts as the
    /// newest's (the newer command replaces it from then); a non-finite command is ignored.
    pub fn record(&mut self, u: &Vector3<f64>, at_ns: u64) {
        if !u.iter().all(|x| x.is_finite()) {
            return;
        }
        if self.len > 0 {
            let newest = (self.head + self.len - 1) % HISTORY;
            if at_ns <= self.ring[newest].0 {
                self.ring[newest].1 = *u;
                return;
            }
        }
        if self.len == HISTORY {
            self.head = (self.head + 1) % HISTORY;
            self.len -= 1;
        }
        self.ring[(self.head + self.len) % HISTORY] = (at_ns, *u);
        self.len += 1;
    }

    /// How far the commands in force over `[from_ns, to_ns]` spread: the largest distance of
    /// one of them from the one in force at `to_ns`, m/s². `None` when the history does not
    /// reach back to `from_ns` (or the window is empty).
    pub fn spread(&self, from_ns: u64, to_ns: u64) -> Option<f64> {
        self.spread_up_to(from_ns, to_ns, f64::INFINITY)
    }

    /// [`CommandHistory::spread`], or a distance at least `cap` once one reaches it: the
    /// search stops there (a window of a second at 1 kHz is a thousand commands).
    pub fn spread_up_to(&self, from_ns: u64, to_ns: u64, cap: f64) -> Option<f64> {
        if self.len == 0 || to_ns < from_ns {
            return None;
        }
        let first = self.in_force_at(from_ns)?;
        let last = self.in_force_at(to_ns).unwrap_or(first).max(first);
        let newest = self.at(last).1;
        let cap2 = cap * cap;
        let mut widest = 0.0f64;
        for i in first..last {
            widest = widest.max((self.at(i).1 - newest).norm_squared());
            if widest >= cap2 {
                break;
            }
        }
        Some(widest.sqrt())
    }

    /// The state at `until_ns` from the state `(p, v)` sampled at `state_ns`, when the
    /// realised acceleration at `t'` is the command in force at `t' − dead_s` plus `extra`
    /// (drift and disturbance, held). `None` when the window `[state_ns − dead_s, until_ns −
    /// dead_s]` starts before the oldest command kept, or the times are inconsistent.
    pub fn predict(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        state_ns: u64,
        until_ns: u64,
        dead_s: f64,
        extra: &Vector3<f64>,
    ) -> Option<Prediction> {
        if self.len == 0 || until_ns < state_ns || dead_s.is_nan() || dead_s < 0.0 {
            return None;
        }
        let dead_ns = (dead_s * 1e9).round() as u64;
        let from = state_ns.checked_sub(dead_ns)?;
        let to = until_ns.checked_sub(dead_ns)?;
        let horizon = (until_ns - state_ns) as f64 * 1e-9;
        // The command in force at `from`: the newest entry at or before it.
        let first = self.in_force_at(from)?;
        let (mut dp, mut dv) = (Vector3::zeros(), Vector3::zeros());
        let mut t = from;
        for i in first..self.len {
            let (_, u) = self.at(i);
            let end = if i + 1 < self.len {
                self.at(i + 1).0.min(to)
            } else {
                to
            };
            if end <= t {
                continue;
            }
            // Over [t, end] of the window (σ from its start), u acts; its share of the position
            // at the horizon is u·(Δ·(H − σ_end) + Δ²/2).
            let d = (end - t) as f64 * 1e-9;
            let left = (to - end) as f64 * 1e-9;
            dp += u * (d * left + 0.5 * d * d);
            dv += u * d;
            t = end;
            if t >= to {
                break;
            }
        }
        Some(Prediction {
            p: p + v * horizon + dp + extra * (0.5 * horizon * horizon),
            v: v + dv + extra * horizon,
            horizon_s: horizon,
        })
    }
}

/// What the prediction did since the filter was built (`SafetyFilter::prediction_stats`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PredictionStats {
    /// Ticks whose rows saw the predicted state.
    pub predicted: u64,
    /// Ticks without a prediction (the history did not reach back over the delay): the full
    /// lag margin applied.
    pub unpredicted: u64,
    /// States the prediction was checked against ([`PredictionCheck`]).
    pub checks: u64,
    /// Checks over `robust.inner-loop-error-mps2` plus the observer's bound.
    pub exceeded: u64,
    /// The largest error seen, m/s².
    pub peak_error_mps2: f64,
}

/// States kept for [`PredictionCheck`].
const CHECKED: usize = 64;

/// Checks the prediction against the states that come: for each new state, the velocity
/// predicted from an earlier state at least the dead time before it, over the commands sent
/// since, against the velocity the state reports. The error over the horizon, as an
/// acceleration (`|v − ṽ|/h`), is what the inner loop's error at the commands' spread
/// (`RobustParams::inner_loop_error_at`) plus the observer's bound declare it to stay within;
/// a larger one is counted. It measures the estimate's velocity
/// noise too.
#[derive(Debug, Clone)]
pub struct PredictionCheck {
    /// (stamp, velocity, drift plus disturbance estimate, observer error bound).
    past: [(u64, Vector3<f64>, Vector3<f64>, f64); CHECKED],
    head: usize,
    len: usize,
    /// Checks made, and those over the declared bound.
    pub checks: u64,
    /// Checks whose error was over the declared bound.
    pub exceeded: u64,
    /// Largest error seen, m/s².
    pub peak_mps2: f64,
}

impl Default for PredictionCheck {
    fn default() -> Self {
        Self {
            past: [(0, Vector3::zeros(), Vector3::zeros(), 0.0); CHECKED],
            head: 0,
            len: 0,
            checks: 0,
            exceeded: 0,
            peak_mps2: 0.0,
        }
    }
}

impl PredictionCheck {
    /// Forgets the states kept (the counters stay).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Checks the state `(stamp_ns, v)` against the prediction from the newest kept state at
    /// least `dead_s` older (and at most `max_horizon_s`), then keeps it with `extra` (drift and
    /// disturbance estimate) and the observer's `error_bound`. The inner loop's declared error
    /// is `robust`'s at the spread of the commands the prediction knew (those in force from
    /// `inner-loop-settle-s` before the earlier state to `dead_s` before this one).
    #[allow(clippy::too_many_arguments)]
    pub fn observe(
        &mut self,
        history: &CommandHistory,
        stamp_ns: u64,
        v: &Vector3<f64>,
        extra: &Vector3<f64>,
        error_bound: f64,
        dead_s: f64,
        max_horizon_s: f64,
        robust: &RobustParams,
    ) {
        let dead_ns = (dead_s * 1e9).round() as u64;
        let from = (0..self.len)
            .rev()
            .map(|i| self.past[(self.head + i) % CHECKED])
            .find(|e| e.0 + dead_ns <= stamp_ns);
        if let Some((t0, v0, extra0, e0)) = from {
            let h = (stamp_ns - t0) as f64 * 1e-9;
            if h > 0.0
                && h <= max_horizon_s
                && let Some(pr) =
                    history.predict(&Vector3::zeros(), &v0, t0, stamp_ns, dead_s, &extra0)
            {
                let err = (v - pr.v).norm() / h;
                let settle_ns = (robust.inner_loop_settle_s * 1e9) as u64;
                let declared =
                    robust.inner_loop_error_at(robust.inner_loop_spread_cap().and_then(|cap| {
                        history.spread_up_to(
                            t0.saturating_sub(settle_ns),
                            stamp_ns.saturating_sub(dead_ns),
                            cap,
                        )
                    }));
                if err.is_finite() {
                    self.checks += 1;
                    self.peak_mps2 = self.peak_mps2.max(err);
                    if err > declared + e0 {
                        self.exceeded += 1;
                    }
                }
            }
        }
        if !(v.iter().chain(extra.iter()).all(|x| x.is_finite())) {
            return;
        }
        if self.len == CHECKED {
            self.head = (self.head + 1) % CHECKED;
            self.len -= 1;
        }
        self.past[(self.head + self.len) % CHECKED] = (stamp_ns, *v, *extra, error_bound);
        self.len += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_held_command_integrates_as_a_constant_acceleration() {
        let mut h = CommandHistory::new();
        h.record(&Vector3::new(2.0, 0.0, 0.0), 0);
        let p = Vector3::new(1.0, 0.0, 0.0);
        let v = Vector3::new(0.5, 0.0, 0.0);
        let pr = h
            .predict(&p, &v, 1000 * MS, 1300 * MS, 0.25, &Vector3::zeros())
            .unwrap();
        assert!((pr.horizon_s - 0.3).abs() < 1e-12);
        assert!(
            (pr.p.x - (1.0 + 0.5 * 0.3 + 0.5 * 2.0 * 0.09)).abs() < 1e-12,
            "{pr:?}"
        );
        assert!((pr.v.x - (0.5 + 2.0 * 0.3)).abs() < 1e-12, "{pr:?}");
    }

    #[test]
    fn a_step_inside_the_window_is_flown_from_its_dead_time_on() {
        // 0 until 900 ms, then 1 m/s²; state at 1000 ms, horizon 1200 ms, dead time 0.2 s: the
        // window [800, 1000] ms holds 0 for 0.1 s then 1 for 0.1 s.
        let mut h = CommandHistory::new();
        h.record(&Vector3::zeros(), 0);
        h.record(&Vector3::new(1.0, 0.0, 0.0), 900 * MS);
        // A newer command than the window: not flown yet.
        h.record(&Vector3::new(-5.0, 0.0, 0.0), 1100 * MS);
        let pr = h
            .predict(
                &Vector3::zeros(),
                &Vector3::zeros(),
                1000 * MS,
                1200 * MS,
                0.2,
                &Vector3::zeros(),
            )
            .unwrap();
        assert!((pr.v.x - 0.1).abs() < 1e-12, "{pr:?}");
        assert!((pr.p.x - 0.5 * 0.1 * 0.1).abs() < 1e-12, "{pr:?}");
    }

    /// Whether `h` can predict from a state at `state_ms` to `until_ms` over `dead_s`.
    fn reaches(h: &CommandHistory, state_ms: u64, until_ms: u64, dead_s: f64) -> bool {
        let z = Vector3::zeros();
        h.predict(&z, &z, state_ms * MS, until_ms * MS, dead_s, &z)
            .is_some()
    }

    #[test]
    fn no_prediction_before_the_history_reaches_back() {
        let mut h = CommandHistory::new();
        assert!(!reaches(&h, 1000, 1100, 0.2));
        h.record(&Vector3::zeros(), 900 * MS);
        assert!(!reaches(&h, 1000, 1100, 0.2));
        assert!(reaches(&h, 1100, 1200, 0.2));
        // A full ring forgets its oldest: 2100 commands 1 ms apart keep the last 2048
        // (from 2052 ms).
        for i in 0..2100u64 {
            h.record(&Vector3::zeros(), 2000 * MS + i * MS);
        }
        assert_eq!(h.len(), HISTORY);
        assert!(!reaches(&h, 4100, 4100, 2.1));
        assert!(reaches(&h, 4100, 4100, 2.0));
    }

    #[test]
    fn the_check_counts_a_vehicle_that_does_not_fly_its_commands() {
        let mut h = CommandHistory::new();
        let mut c = PredictionCheck::default();
        let r = RobustParams {
            inner_loop_error_mps2: 0.3,
            ..RobustParams::default()
        };
        let u = Vector3::new(1.0, 0.0, 0.0);
        h.record(&u, 0);
        // A vehicle that flies the command exactly (v = t·u from 0 after the 0.2 s dead time).
        for k in 0..40u64 {
            let t = k as f64 * 0.02;
            let v = u * (t - 0.2).max(0.0);
            c.observe(&h, k * 20 * MS, &v, &Vector3::zeros(), 0.1, 0.2, 0.5, &r);
        }
        assert!(
            c.checks >= 20 && c.exceeded == 0 && c.peak_mps2 < 1e-9,
            "{c:?}"
        );
        // One that does not fly it at all.
        let mut c = PredictionCheck::default();
        for k in 0..40u64 {
            c.observe(
                &h,
                k * 20 * MS,
                &Vector3::zeros(),
                &Vector3::zeros(),
                0.1,
                0.2,
                0.5,
                &r,
            );
        }
        assert!(c.exceeded > 10 && c.peak_mps2 > 0.9, "{c:?}");
    }

    #[test]
    fn the_spread_is_the_farthest_command_in_force_over_the_window_from_the_newest() {
        let mut h = CommandHistory::new();
        let x = |a: f64| Vector3::new(a, 0.0, 0.0);
        h.record(&x(1.0), 1000 * MS);
        h.record(&x(3.0), 1100 * MS);
        h.record(&x(2.0), 1200 * MS);
        h.record(&x(2.5), 1300 * MS);
        // [1050, 1250]: 1.0 (in force at the start), 3.0 and 2.0 (the newest there).
        assert_eq!(h.spread(1050 * MS, 1250 * MS), Some(1.0));
        // Held still over the window: no spread.
        assert_eq!(h.spread(1210 * MS, 1290 * MS), Some(0.0));
        // Up to now: 2.5 is the newest, 1.0 the farthest.
        assert_eq!(h.spread(1000 * MS, 2000 * MS), Some(1.5));
        // Before the oldest command the history knows nothing.
        assert_eq!(h.spread(900 * MS, 2000 * MS), None);
        assert_eq!(h.spread(1300 * MS, 1200 * MS), None);
        // Capped, the search may stop at the first distance past the cap, never below it.
        let capped = h.spread_up_to(1000 * MS, 2000 * MS, 1.2).unwrap();
        assert!((1.2..=1.5).contains(&capped), "{capped}");
        assert_eq!(h.spread_up_to(1000 * MS, 2000 * MS, 2.0), Some(1.5));
        assert_eq!(h.spread_up_to(900 * MS, 2000 * MS, 1.0), None);
    }

    #[test]
    fn the_inner_loop_error_grows_with_the_spread_up_to_the_declared_error() {
        let mut r = RobustParams {
            inner_loop_error_mps2: 1.0,
            ..RobustParams::default()
        };
        // Without a steady error, the declared one whatever the commands did.
        assert_eq!(r.inner_loop_error_at(Some(0.0)), 1.0);
        r.inner_loop_steady_error_mps2 = Some(0.4);
        r.inner_loop_error_per_step = 0.2;
        assert_eq!(r.inner_loop_error_at(Some(0.0)), 0.4);
        assert!((r.inner_loop_error_at(Some(1.5)) - 0.7).abs() < 1e-12);
        assert_eq!(r.inner_loop_error_at(Some(10.0)), 1.0);
        // A history that does not reach back over the window, or a spread that is not a
        // number: the declared error.
        assert_eq!(r.inner_loop_error_at(None), 1.0);
        assert_eq!(r.inner_loop_error_at(Some(f64::NAN)), 1.0);
    }

    #[test]
    fn a_pushed_prediction_adds_the_acceleration_over_the_horizon() {
        let pr = Prediction {
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            horizon_s: 0.2,
        };
        let w = pr.pushed(&Vector3::new(0.0, 3.0, 0.0));
        assert!(
            (w.p.y - 0.06).abs() < 1e-12 && (w.v.y - 0.6).abs() < 1e-12,
            "{w:?}"
        );
    }
}
