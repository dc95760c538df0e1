//! The disturbance observer: one per vehicle, it estimates the acceleration the filter's model
//! leaves out (wind, mass error, sensor bias, anything) from consecutive states and the commands
//! actually applied, and bounds its own error. BARRIER.md, "The observer".
//!
//! The model is `p̈ = u_a + f(x) + d`, where `u_a` is the applied command seen through the
//! inner loop's lag (first order, time constant τ) and `f` the known drift. Between two states
//! the velocity changes by `∫(u_a + f + d)`, so the mean of `d` over the interval is measured
//! from the velocity difference (or read directly from a measured acceleration), and the
//! estimate follows it through a first-order filter of bandwidth λ:
//! `d̂ ← d̂ + (1 − e^(−λ·Δt))·(d_measured − d̂)`. With `‖ḋ‖ ≤ ḋ_max` and velocity errors
//! `≤ n_v` its error obeys `‖d − d̂‖ ≤ e0·e^(−λ·t) + ḋ_max/λ + ḋ_max·Δt + 2λ·n_v`
//! (Alan, Molnar, Daş, Ames, Orosz, L-CSS 2023, discretised), `t` the time since the last reset.

use crate::config::RobustParams;
use leash_contract::VehicleState;
use nalgebra::Vector3;

/// What happened to the observer on one state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverStep {
    /// The state advanced the estimate.
    Updated,
    /// The first state, or one after a gap, a ground contact or a non-monotonic stamp: the
    /// estimate restarted from zero with its full initial error.
    Reset,
    /// The same state as last time (same stamp and sequence): nothing changed.
    Duplicate,
    /// A state older than the last one: ignored.
    OutOfOrder,
}

/// Commands recorded ahead of the states, at most; an older one is integrated early to make room.
const PENDING: usize = 4;

#[derive(Debug, Clone, Copy)]
struct LastState {
    stamp_ns: u64,
    velocity: Vector3<f64>,
    drift: Vector3<f64>,
}

/// The observer of one vehicle. No allocation; `Copy`-sized state only.
#[derive(Debug, Clone)]
pub struct DisturbanceObserver {
    bandwidth_per_s: f64,
    lag_s: f64,
    max_gap_s: f64,
    ground_contact_z_m: f64,
    rate_bound_mps3: f64,
    velocity_noise_mps: f64,
    accel_noise_mps2: f64,
    initial_error_mps2: f64,
    cap_mps2: f64,
    last: Option<LastState>,
    applied_cmd: Vector3<f64>,
    applied_lagged: Vector3<f64>,
    /// ∫u_a from the last state's stamp to `applied_until_ns`, over the commands applied in
    /// turn since (a fallback published between two states changes the command mid-interval).
    applied_integral: Vector3<f64>,
    applied_until_ns: u64,
    /// Commands recorded with a time after `applied_until_ns`, oldest first: they take over at
    /// their time, which may lie after the next state's stamp (a state stamped at its sample
    /// time, older than the command computed from the one before).
    pending: [(u64, Vector3<f64>); PENDING],
    n_pending: usize,
    estimate: Vector3<f64>,
    since_reset_s: f64,
    last_dt_s: f64,
    used_measured_accel: bool,
    resets: u64,
    updates: u64,
}

impl DisturbanceObserver {
    /// An observer with the declared bounds `robust`, the inner-loop lag it assumes, and
    /// `initial_error_mps2`, the largest disturbance it may face right after a reset.
    pub fn new(robust: &RobustParams, lag_s: f64, initial_error_mps2: f64) -> Self {
        Self {
            bandwidth_per_s: robust.observer_bandwidth_per_s,
            lag_s,
            max_gap_s: robust.observer_max_gap_s,
            ground_contact_z_m: robust.ground_contact_z_m,
            rate_bound_mps3: robust.max_disturbance_rate_mps3,
            velocity_noise_mps: robust.velocity_noise_mps,
            accel_noise_mps2: robust.accel_noise_mps2,
            initial_error_mps2,
            // Bounded whatever the input: twice the worst disturbance the bounds allow.
            cap_mps2: 2.0 * initial_error_mps2 + 1.0,
            last: None,
            applied_cmd: Vector3::zeros(),
            applied_lagged: Vector3::zeros(),
            applied_integral: Vector3::zeros(),
            applied_until_ns: 0,
            pending: [(0, Vector3::zeros()); PENDING],
            n_pending: 0,
            estimate: Vector3::zeros(),
            since_reset_s: 0.0,
            last_dt_s: 0.0,
            used_measured_accel: false,
            resets: 0,
            updates: 0,
        }
    }

    /// The current estimate d̂, m/s².
    pub fn estimate(&self) -> Vector3<f64> {
        self.estimate
    }

    /// The applied command as the inner loop realises it now (the lag model), m/s².
    pub fn applied(&self) -> Vector3<f64> {
        self.applied_lagged
    }

    /// Resets since construction.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// States that advanced the estimate since construction.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Bound on ‖d − d̂‖ now, m/s²: the decaying initial error plus the steady part.
    pub fn error_bound(&self) -> f64 {
        self.transient_error() + self.steady_error()
    }

    /// The decaying part of the error bound, m/s².
    pub fn transient_error(&self) -> f64 {
        self.initial_error_mps2 * (-self.bandwidth_per_s * self.since_reset_s).exp()
    }

    /// The steady part of the error bound: rate, interval and noise terms, m/s².
    pub fn steady_error(&self) -> f64 {
        let noise = if self.used_measured_accel {
            self.accel_noise_mps2
        } else {
            2.0 * self.bandwidth_per_s * self.velocity_noise_mps
        };
        self.rate_bound_mps3 * (1.0 / self.bandwidth_per_s + self.last_dt_s) + noise
    }

    /// Forgets everything: the next state starts afresh (a restart of the vehicle's stream).
    pub fn reset(&mut self) {
        self.last = None;
        self.estimate = Vector3::zeros();
        self.since_reset_s = 0.0;
        self.resets += 1;
    }

    /// Records the command that will be applied until the next state, m/s², from the last
    /// known time (the last state's stamp, or the last command's recorded time).
    pub fn set_applied(&mut self, u: &Vector3<f64>) {
        self.set_applied_at(u, 0);
    }

    /// Records the command applied from `at_ns` (the state stamps' clock) until the next
    /// command: the one before it is integrated up to `at_ns`, which may come after the next
    /// state. A time before the last known one counts as the last known one. A time further
    /// than the observer's maximum gap past the last state is not trusted and counts the same.
    pub fn set_applied_at(&mut self, u: &Vector3<f64>, at_ns: u64) {
        if !u.iter().all(|x| x.is_finite()) {
            return;
        }
        let Some(last) = self.last else {
            self.applied_cmd = *u;
            self.n_pending = 0;
            return;
        };
        let known_ns = match self.n_pending {
            0 => self.applied_until_ns,
            n => self.pending[n - 1].0,
        };
        let trusted = at_ns.saturating_sub(last.stamp_ns) as f64 * 1e-9 <= self.max_gap_s;
        let at_ns = if trusted {
            at_ns.max(known_ns)
        } else {
            known_ns
        };
        if at_ns <= self.applied_until_ns {
            self.applied_cmd = *u;
            return;
        }
        if let Some(newest) = self.pending[..self.n_pending].last_mut()
            && newest.0 == at_ns
        {
            newest.1 = *u;
            return;
        }
        if self.n_pending == PENDING
            && let Some((t, cmd)) = self.pop_pending(u64::MAX)
        {
            self.advance_applied(t);
            self.applied_cmd = cmd;
        }
        self.pending[self.n_pending] = (at_ns, *u);
        self.n_pending += 1;
    }

    /// Applies the recorded commands due by `t_ns` in turn and runs the lag model up to it,
    /// adding to the interval's integral.
    fn advance_applied_through(&mut self, t_ns: u64) {
        while let Some((at, cmd)) = self.pop_pending(t_ns) {
            self.advance_applied(at);
            self.applied_cmd = cmd;
        }
        self.advance_applied(t_ns);
    }

    /// Takes the oldest recorded command if it is due by `t_ns`.
    fn pop_pending(&mut self, t_ns: u64) -> Option<(u64, Vector3<f64>)> {
        let first = self.pending[..self.n_pending]
            .first()
            .copied()
            .filter(|(at, _)| *at <= t_ns)?;
        self.pending.copy_within(1.., 0);
        self.n_pending -= 1;
        Some(first)
    }

    /// Runs the lag model with the held command up to `t_ns`, adding to the interval's
    /// integral.
    fn advance_applied(&mut self, t_ns: u64) {
        let dt = t_ns.saturating_sub(self.applied_until_ns) as f64 * 1e-9;
        let (decay, integral) = if self.lag_s > 0.0 {
            let decay = (-dt / self.lag_s).exp();
            let integral = self.applied_cmd * dt
                + (self.applied_lagged - self.applied_cmd) * (self.lag_s * (1.0 - decay));
            (decay, integral)
        } else {
            (0.0, self.applied_cmd * dt)
        };
        self.applied_lagged = self.applied_cmd + (self.applied_lagged - self.applied_cmd) * decay;
        self.applied_integral += integral;
        self.applied_until_ns = self.applied_until_ns.max(t_ns);
    }

    /// Advances the estimate with a validated state and the known drift at that state.
    pub fn update(&mut self, state: &VehicleState, drift: &Vector3<f64>) -> ObserverStep {
        let velocity = Vector3::from(state.velocity_mps);
        let here = LastState {
            stamp_ns: state.stamp_ns,
            velocity,
            drift: *drift,
        };
        let Some(last) = self.last else {
            return self.restart(here);
        };
        // The same instant again (a re-sent or re-numbered sample): nothing new to learn.
        if state.stamp_ns == last.stamp_ns {
            return ObserverStep::Duplicate;
        }
        if state.stamp_ns < last.stamp_ns {
            return ObserverStep::OutOfOrder;
        }
        let dt = (state.stamp_ns - last.stamp_ns) as f64 * 1e-9;
        // Integrated past this state's time (more commands between two states than are kept
        // pending): what was applied over the interval is not known, so start afresh.
        if dt <= 0.0
            || dt > self.max_gap_s
            || state.position_m[2] <= self.ground_contact_z_m
            || state.stamp_ns < self.applied_until_ns
        {
            return self.restart(here);
        }
        // The lag model over the interval: u_a relaxes toward each held command in turn.
        self.advance_applied_through(state.stamp_ns);
        let integral = std::mem::take(&mut self.applied_integral);
        let measured = match state.measured_accel() {
            Some(a) => {
                self.used_measured_accel = true;
                Vector3::from(a) - self.applied_lagged - drift
            }
            None => {
                self.used_measured_accel = false;
                (velocity - last.velocity - integral - (last.drift + drift) * (0.5 * dt)) / dt
            }
        };
        if !measured.iter().all(|x| x.is_finite()) {
            return self.restart(here);
        }
        let alpha = 1.0 - (-self.bandwidth_per_s * dt).exp();
        self.estimate += (measured - self.estimate) * alpha;
        let n = self.estimate.norm();
        if n > self.cap_mps2 {
            self.estimate *= self.cap_mps2 / n;
        }
        self.since_reset_s += dt;
        self.last_dt_s = dt;
        self.last = Some(here);
        self.updates += 1;
        ObserverStep::Updated
    }

    fn restart(&mut self, here: LastState) -> ObserverStep {
        self.reset();
        // The commands recorded up to this state: the last of them is in force; later ones
        // stay pending.
        while let Some((_, cmd)) = self.pop_pending(here.stamp_ns) {
            self.applied_cmd = cmd;
        }
        self.applied_lagged = self.applied_cmd;
        self.applied_integral = Vector3::zeros();
        self.applied_until_ns = here.stamp_ns;
        self.last = Some(here);
        ObserverStep::Reset
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envelope::Rng;

    fn state(seq: u64, t_s: f64, p: Vector3<f64>, v: Vector3<f64>) -> VehicleState {
        VehicleState {
            seq,
            stamp_ns: (t_s * 1e9).round() as u64,
            position_m: p.into(),
            velocity_mps: v.into(),
            ..VehicleState::default()
        }
    }

    /// Simulates p̈ = u_a + d(t) with the lag model and feeds the observer every `dt`.
    #[allow(clippy::too_many_arguments)]
    fn fly(
        obs: &mut DisturbanceObserver,
        d: impl Fn(f64) -> Vector3<f64>,
        u: impl Fn(f64) -> Vector3<f64>,
        dt: f64,
        duration: f64,
        noise: f64,
        rng: &mut Rng,
        mut check: impl FnMut(f64, &DisturbanceObserver, Vector3<f64>),
    ) {
        let (mut p, mut v) = (Vector3::new(0.0, 0.0, 5.0), Vector3::zeros());
        let mut ua = Vector3::zeros();
        let sub = 100;
        let h = dt / sub as f64;
        let steps = (duration / dt) as u64;
        for k in 0..steps {
            let t = k as f64 * dt;
            let noisy = v + rng.in_ball(noise);
            obs.update(&state(k + 1, t, p, noisy), &Vector3::zeros());
            check(t, obs, d(t));
            let cmd = u(t);
            obs.set_applied(&cmd);
            for j in 0..sub {
                let tt = t + j as f64 * h;
                ua += (cmd - ua) * (h / obs.lag_s);
                let a = ua + d(tt);
                v += a * h;
                p += v * h;
            }
        }
    }

    /// States every 40 ms; halfway between two, the command changes (a fallback the daemon
    /// published for a refused state) and is recorded with its time.
    fn fly_with_a_command_change_between_states(timed: bool) -> Vector3<f64> {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let d = Vector3::new(0.3, 0.1, -1.0);
        let (mut p, mut v, mut ua) = (
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let h = 1e-5;
        for k in 0..100u64 {
            let t = k as f64 * 0.04;
            obs.update(&state(k + 1, t, p, v), &Vector3::zeros());
            for (half, cmd) in [Vector3::new(2.0, -1.0, 0.5), Vector3::new(-1.0, 0.5, 1.5)]
                .into_iter()
                .enumerate()
            {
                let at_ns = ((t + 0.02 * half as f64) * 1e9).round() as u64;
                if timed {
                    obs.set_applied_at(&cmd, at_ns);
                } else {
                    obs.set_applied(&cmd);
                }
                for _ in 0..2000 {
                    ua += (cmd - ua) * (h / obs.lag_s);
                    v += (ua + d) * h;
                    p += v * h;
                }
            }
        }
        obs.estimate() - d
    }

    #[test]
    fn a_command_changed_between_two_states_is_integrated_in_turn() {
        let error = fly_with_a_command_change_between_states(true).norm();
        assert!(error < 0.02, "{error}");
        // Taking the last command for the whole interval is off by half the change.
        let untimed = fly_with_a_command_change_between_states(false).norm();
        assert!(untimed > 1.0, "{untimed}");
    }

    #[test]
    fn a_command_time_the_observer_cannot_trust_counts_from_the_last_known_time() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let p = Vector3::new(0.0, 0.0, 5.0);
        obs.update(&state(1, 1.0, p, Vector3::zeros()), &Vector3::zeros());
        // Far past the maximum gap (another clock), and before the last state: in force now.
        obs.set_applied_at(&Vector3::new(1.0, 0.0, 0.0), 50_000_000_000);
        assert_eq!((obs.n_pending, obs.applied_cmd), (0, Vector3::x()));
        obs.set_applied_at(&Vector3::new(0.0, 1.0, 0.0), 10);
        assert_eq!((obs.n_pending, obs.applied_cmd), (0, Vector3::y()));
        // More commands between two states than are kept: the oldest is integrated early, and
        // a state before that time restarts the observer.
        for k in 1..=5u64 {
            obs.set_applied_at(&Vector3::z(), 1_000_000_000 + k * 10_000_000);
        }
        assert_eq!(obs.n_pending, PENDING);
        let step = obs.update(&state(2, 1.005, p, Vector3::zeros()), &Vector3::zeros());
        assert_eq!(step, ObserverStep::Reset);
        assert!(obs.estimate().iter().all(|x| x.is_finite()));
    }

    /// A 1 kHz loop whose states carry their sample time and whose commands apply 1.5 ms
    /// after it: each command takes over after the next state's stamp.
    #[test]
    fn a_command_that_applies_after_the_next_state_is_kept_until_its_time() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let d = Vector3::new(-0.4, 0.2, 0.9);
        let (mut p, mut v, mut ua) = (
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let (period_ns, latency_ns, h_ns) = (1_000_000u64, 1_500_000u64, 10_000u64);
        let mut queue: Vec<(u64, Vector3<f64>)> = Vec::new();
        let mut cmd = Vector3::zeros();
        let mut resets = 0;
        for t_ns in (0..3_000_000_000u64).step_by(h_ns as usize) {
            if t_ns % period_ns == 0 {
                let k = t_ns / period_ns;
                let step = obs.update(&state(k + 1, t_ns as f64 * 1e-9, p, v), &Vector3::zeros());
                resets += usize::from(step == ObserverStep::Reset);
                let t = t_ns as f64 * 1e-9;
                let u = Vector3::new(
                    (7.0 * t).sin(),
                    0.5 * (5.0 * t).cos(),
                    0.8 * (3.0 * t).sin(),
                );
                obs.set_applied_at(&u, t_ns + latency_ns);
                queue.push((t_ns + latency_ns, u));
            }
            while queue.first().is_some_and(|(at, _)| *at <= t_ns) {
                cmd = queue.remove(0).1;
            }
            let h = h_ns as f64 * 1e-9;
            ua += (cmd - ua) * (h / obs.lag_s);
            v += (ua + d) * h;
            p += v * h;
        }
        assert_eq!(resets, 1, "only the first state");
        let error = (obs.estimate() - d).norm();
        assert!(error < 0.05, "{error}");
    }

    #[test]
    fn tracks_a_constant_disturbance_and_the_bound_holds() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let mut rng = Rng::new(1);
        let d = Vector3::new(1.2, -0.4, 0.8);
        fly(
            &mut obs,
            |_| d,
            |t| Vector3::new((t * 2.0).sin(), 0.0, 0.3 * (t * 3.0).cos()),
            0.001,
            5.0,
            0.0,
            &mut rng,
            |t, o, truth| {
                if t > 0.002 {
                    assert!(
                        (truth - o.estimate()).norm() <= o.error_bound() + 1e-6,
                        "t {t}: error {} > bound {}",
                        (truth - o.estimate()).norm(),
                        o.error_bound()
                    );
                }
            },
        );
        assert!((obs.estimate() - d).norm() < 0.01, "{}", obs.estimate());
    }

    #[test]
    fn bound_holds_for_a_varying_disturbance_with_noise_at_20_ms() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let mut rng = Rng::new(2);
        // ‖ḋ‖ ≤ 1.5·2 = 3 m/s³ = the default rate bound.
        let d = |t: f64| Vector3::new(1.5 * (2.0 * t).sin(), 0.5, 0.0);
        fly(
            &mut obs,
            d,
            |t| Vector3::new(0.0, 2.0 * (t * 0.7).sin(), 0.0),
            0.02,
            20.0,
            r.velocity_noise_mps,
            &mut rng,
            |t, o, truth| {
                if t > 0.05 {
                    let err = (truth - o.estimate()).norm();
                    assert!(err <= o.error_bound(), "t {t}: {err} > {}", o.error_bound());
                }
            },
        );
    }

    #[test]
    fn resets_on_gaps_ground_contact_and_ignores_duplicates_and_old_samples() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let p = Vector3::new(0.0, 0.0, 5.0);
        assert_eq!(
            obs.update(&state(1, 0.0, p, Vector3::zeros()), &Vector3::zeros()),
            ObserverStep::Reset
        );
        let s2 = state(2, 0.001, p, Vector3::new(0.01, 0.0, 0.0));
        assert_eq!(obs.update(&s2, &Vector3::zeros()), ObserverStep::Updated);
        assert_eq!(obs.update(&s2, &Vector3::zeros()), ObserverStep::Duplicate);
        let old = state(1, 0.0005, p, Vector3::zeros());
        assert_eq!(
            obs.update(&old, &Vector3::zeros()),
            ObserverStep::OutOfOrder
        );
        let after_gap = state(3, 1.0, p, Vector3::zeros());
        assert_eq!(
            obs.update(&after_gap, &Vector3::zeros()),
            ObserverStep::Reset
        );
        assert_eq!(obs.estimate(), Vector3::zeros());
        assert!((obs.error_bound() - 4.0 - obs.steady_error()).abs() < 1e-12);
        let on_ground = state(4, 1.001, Vector3::new(1.0, 0.0, 0.0), Vector3::zeros());
        assert_eq!(
            obs.update(&on_ground, &Vector3::zeros()),
            ObserverStep::Reset
        );
    }

    #[test]
    fn stays_bounded_on_garbage_velocities() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.05, 4.0);
        let mut rng = Rng::new(3);
        for k in 0..10_000u64 {
            let v = rng.in_ball(40.0);
            obs.update(
                &state(k + 1, k as f64 * 1e-3, Vector3::new(0.0, 0.0, 5.0), v),
                &Vector3::zeros(),
            );
            assert!(obs.estimate().norm() <= 9.0 + 1e-9);
            assert!(obs.estimate().iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn uses_a_measured_acceleration_when_flagged() {
        let r = RobustParams::default();
        let mut obs = DisturbanceObserver::new(&r, 0.0, 4.0);
        let d = Vector3::new(0.0, 0.7, 0.0);
        for k in 0..2000u64 {
            let mut s = state(
                k + 1,
                k as f64 * 1e-3,
                Vector3::new(0.0, 0.0, 5.0),
                Vector3::zeros(),
            );
            s.flags = leash_contract::state_flags::ACCEL_VALID;
            s.accel_mps2 = d.into();
            obs.update(&s, &Vector3::zeros());
        }
        assert!((obs.estimate() - d).norm() < 1e-3);
        let rate = r.max_disturbance_rate_mps3;
        let expected = rate / r.observer_bandwidth_per_s + rate * 1e-3 + r.accel_noise_mps2;
        assert!((obs.steady_error() - expected).abs() < 1e-12);
    }
}
