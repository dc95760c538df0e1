//! The gain rule: the braking curve, the robust margins and the operating envelope, derived once
//! from the input limits and the declared disturbance bounds. The derivation is in BARRIER.md.

use crate::barrier::{BrakingCurve, ROW_SCALE_FLOOR_M};
use crate::config::{ConfigError, FilterConfig};
use nalgebra::Vector3;

/// The input set in thrust-acceleration space `a = u + g·e3`: thrust ball, tilt cone, and the
/// minimum-thrust plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputSet {
    /// g, m/s².
    pub gravity_mps2: f64,
    /// ‖a‖ ≤ this, m/s².
    pub thrust_max_mps2: f64,
    /// ‖a_h‖ ≤ tan_tilt·a_z.
    pub tan_tilt: f64,
    /// a_z ≥ this, m/s².
    pub thrust_min_mps2: f64,
}

impl InputSet {
    /// The input set of `cfg`.
    pub fn of(cfg: &FilterConfig) -> Self {
        let g = cfg.vehicle.gravity_mps2;
        Self {
            gravity_mps2: g,
            thrust_max_mps2: cfg.limits.thrust_to_weight * g,
            tan_tilt: cfg.limits.max_tilt_deg.to_radians().tan(),
            thrust_min_mps2: cfg.limits.min_thrust_to_weight * g,
        }
    }

    /// The `u` of the input set that goes furthest along `dir` (maximises `dirᵀu`), in closed
    /// form: the optimum of a linear function over ball ∩ cone ∩ half-space lies on one of
    /// their faces or rims, in the azimuth of `dir`.
    pub fn furthest_along(&self, dir: &Vector3<f64>) -> Vector3<f64> {
        let (t, tmax, amin) = (self.tan_tilt, self.thrust_max_mps2, self.thrust_min_mps2);
        let n = dir.norm();
        let c = if n > 1e-12 { dir / n } else { Vector3::z() };
        let h = c.xy().norm();
        let ch = if h > 1e-12 {
            c.xy() / h
        } else {
            nalgebra::Vector2::x()
        };
        let inside = |a: &Vector3<f64>| {
            a.norm() <= tmax * (1.0 + 1e-12)
                && a.xy().norm() <= t * a.z * (1.0 + 1e-12) + 1e-12
                && a.z >= amin * (1.0 - 1e-12)
        };
        let cos = 1.0 / (1.0 + t * t).sqrt();
        let sin = t * cos;
        let plane_r = (amin * t).min((tmax * tmax - amin * amin).max(0.0).sqrt());
        let candidates = [
            c * tmax,
            Vector3::new(ch.x * sin, ch.y * sin, cos) * tmax,
            Vector3::new(ch.x * plane_r, ch.y * plane_r, amin),
            Vector3::new(0.0, 0.0, amin),
            Vector3::new(0.0, 0.0, tmax),
        ];
        let mut best = Vector3::new(0.0, 0.0, amin.max(1e-9));
        let mut best_val = f64::NEG_INFINITY;
        for a in candidates.iter().filter(|a| inside(a)) {
            let val = c.dot(a);
            if val > best_val {
                best_val = val;
                best = *a;
            }
        }
        // A hair toward the set's interior, so that rounding never leaves it.
        let centre = Vector3::new(0.0, 0.0, 0.5 * (amin + tmax));
        let best = centre + (best - centre) * (1.0 - 1e-9);
        best - Vector3::z() * self.gravity_mps2
    }

    /// Support value `max_{u∈S} dirᵀu` for a unit `dir`, m/s².
    pub fn support(&self, dir: &Vector3<f64>) -> f64 {
        dir.dot(&self.furthest_along(dir))
    }

    /// Radius of the largest ball around hover (`u = 0`) inside the set, m/s².
    pub fn hover_ball(&self) -> f64 {
        let g = self.gravity_mps2;
        let sin = self.tan_tilt / (1.0 + self.tan_tilt * self.tan_tilt).sqrt();
        (self.thrust_max_mps2 - g)
            .min(g * sin)
            .min(g - self.thrust_min_mps2)
    }
}

/// The factor κ = m_model / m_plant by which the plant realises a commanded thrust acceleration,
/// at the two ends of the declared mass error.
pub fn thrust_factor_range(mass_error: f64) -> (f64, f64) {
    (1.0 / (1.0 + mass_error), 1.0 / (1.0 - mass_error))
}

/// Numbers derived once from a validated [`FilterConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierGains {
    /// Radius of the largest ball around u = 0 (hover) inside the input set, m/s².
    pub hover_ball_mps2: f64,
    /// Braking authority left in the worst direction after the declared disturbances (additive,
    /// tension error and mass error), m/s² (BARRIER.md, "The budget").
    pub authority_mps2: f64,
    /// Same, for the ground row (the upward direction), m/s².
    pub ground_authority_mps2: f64,
    /// Deceleration of the braking curve a_b, m/s².
    pub braking_accel_mps2: f64,
    /// Rate γ at which the vehicle may close on its braking curve, 1/s.
    pub recovery_rate_per_s: f64,
    /// Rate at which the vehicle may close on the envelope speed, [`speed_rate`] of the loop's
    /// delay `T_s + τ + δ`, 1/s.
    pub speed_rate_per_s: f64,
    /// Smoothing speed of the braking curve at the boundary, m/s.
    pub curve_smoothing_mps: f64,
    /// Sampling and inner-loop-lag margin at the configured period, plus the extra, m. With
    /// `barrier.predict-delay`, the margin around the predicted state.
    pub margin_m: f64,
    /// The margin without a prediction (worst motion over the lag) at the envelope speed, m:
    /// the keep-out spheres'. Equal to `margin_m` without the prediction.
    pub lag_margin_m: f64,
    /// With `barrier.predict-delay`, the fastest state a tick whose prediction the command
    /// history cannot make may have (faster is outside its envelope, a brake): the fastest the
    /// sphere of the full lag margin admits, or the envelope speed if that is slower, m/s.
    /// Equal to the envelope speed without the prediction.
    pub unpredicted_speed_mps: f64,
    /// The full lag margin at `unpredicted_speed_mps`: the tether's on a tick without a
    /// prediction, m.
    pub unpredicted_margin_m: f64,
    /// The sphere the barrier enforces at the configured period: L_max less the margin, m.
    pub l_eff_m: f64,
    /// Envelope speed, m/s.
    pub envelope_speed_mps: f64,
    /// Largest envelope speed the feasibility check admits with this braking curve, m/s.
    pub max_envelope_speed_mps: f64,
    /// Largest pull down the tether of the measured tension, `T·z/‖p‖`, for which the ground
    /// row is proven feasible, N: the upward authority left after the braking curve, drag at
    /// the envelope speed and the tether's weight, times the mass. A tether straight down
    /// may carry this much; a shallower one more (`envelope::envelope_tension_at`).
    pub envelope_tension_n: f64,
    /// Largest tether weight on the vehicle the budget allows for (at L_max), N.
    pub tether_weight_n: f64,
    /// Steady part of the observer's error bound (rate, noise and tension terms), m/s².
    pub observer_error_mps2: f64,
    /// Initial error of the observer after a reset: the largest disturbance at hover, m/s².
    pub observer_initial_error_mps2: f64,
    /// Distance from L_eff at which a vehicle pushed outward comes to rest when the observer is
    /// at its steady error bound (with `barrier.predict-delay`, at the worst point of the tube
    /// over the usual horizon), m (BARRIER.md, "Use of the tether").
    pub rest_offset_m: f64,
}

/// The sampling and lag margin for a command period `period_s`: over one period plus the lag
/// the vehicle moves at most `v·s` and the realised acceleration may differ from the command by
/// the full thrust range.
pub fn sampling_margin(speed_mps: f64, thrust_max_mps2: f64, period_s: f64, lag_s: f64) -> f64 {
    let s = period_s + lag_s;
    speed_mps * s + thrust_max_mps2 * s * s
}

/// The speed row's rate for a loop delay of `delay_s`: `1/(e·s)`, the largest rate at which
/// `v̇ = γ·(v_max − v(t − s))` approaches `v_max` without overshoot, 1/s.
pub fn speed_rate(delay_s: f64) -> f64 {
    1.0 / (std::f64::consts::E * delay_s.max(1e-4))
}

/// The whole margin of the tether sphere: the sampling and lag margin over `period_s` and
/// `lag_s` (lag plus state age), the configured extra, and the estimate's declared errors (the
/// position error as it is, the velocity error as the distance it adds to a stop at
/// `braking_mps2`). With `predicted`, the barriers see the state predicted over `lag_s` (its
/// errors pushed into the prediction), so the motion over the lag leaves the sampling margin:
/// only one period `period_s` remains.
pub fn tether_margin(
    cfg: &FilterConfig,
    speed_mps: f64,
    thrust_max_mps2: f64,
    braking_mps2: f64,
    period_s: f64,
    lag_s: f64,
    predicted: bool,
) -> f64 {
    let r = &cfg.robust;
    let e_v = r.estimate_velocity_error_mps;
    let sampled_over = if predicted { 0.0 } else { lag_s };
    sampling_margin(speed_mps, thrust_max_mps2, period_s, sampled_over)
        + cfg.barrier.extra_margin_m
        + r.estimate_position_error_m
        + e_v * (period_s + lag_s)
        + e_v * e_v / (2.0 * braking_mps2)
}

/// The tube around a predicted state that the rows see with `barrier.predict-delay`: its
/// worst point is pushed `push_m` outward and `push_mps` faster outward than the prediction,
/// which moves at the prediction's velocity (BARRIER.md, "Prediction over the delay").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tube {
    /// Position push, m.
    pub push_m: f64,
    /// Velocity push, m/s.
    pub push_mps: f64,
}

impl Tube {
    /// No tube: the rows see the state itself.
    pub const NONE: Tube = Tube {
        push_m: 0.0,
        push_mps: 0.0,
    };

    /// The tube of an error `w` m/s² over a horizon `horizon_s`.
    pub fn of(w_mps2: f64, horizon_s: f64) -> Self {
        Self {
            push_m: 0.5 * w_mps2 * horizon_s * horizon_s,
            push_mps: w_mps2 * horizon_s,
        }
    }
}

/// Largest braking demand of the tether row over the envelope states at speed `speed`
/// (radius in (0, L], every split of the speed into radial and tangential parts, inside the
/// braking curve), m/s², for the worst point of `tube` (the state itself with
/// [`Tube::NONE`]). BARRIER.md, "Feasibility".
pub fn tether_demand(
    curve: &BrakingCurve,
    l: f64,
    speed: f64,
    rate: f64,
    drag_per_mps: f64,
    tube: Tube,
) -> f64 {
    let mut worst = f64::NEG_INFINITY;
    let n_r = 400;
    let n_v = 60;
    let (dp, dv) = (tube.push_m, tube.push_mps);
    for i in 1..=n_r {
        let r = l * (i as f64 / n_r as f64);
        if r <= dp {
            // The worst point is at least the push from the winch.
            continue;
        }
        let h = l * l - r * r;
        let s = curve.value(h);
        let slope = curve.slope(h);
        for j in 0..=n_v {
            let vr = speed * (2.0 * j as f64 / n_v as f64 - 1.0);
            let hdot = -2.0 * r * vr;
            let hb = s + hdot;
            if hb < 0.0 {
                continue;
            }
            // Row: t̂ᵀu ≤ [−2·v_cᵀv − 2·δ·‖v_⊥‖²/r_c + s'·ḣ_c + γ·h_b]/(2r) − t̂ᵀf − D, the
            // centre moving at v_c = v − δv·t̂ (ḣ_c = ḣ + 2·r·δv); demand = −(first part) + drag.
            let along = speed * speed - dv * vr;
            let turn = dp * (speed * speed - vr * vr) / (r - dp).max(ROW_SCALE_FLOOR_M);
            let bound =
                (-2.0 * (along + turn) + slope * (hdot + 2.0 * r * dv) + rate * hb) / (2.0 * r);
            worst = worst.max(-bound + drag_per_mps * speed);
        }
    }
    worst
}

impl BarrierGains {
    /// Derives the braking curve, margins and envelope from `cfg`, and refuses a configuration
    /// whose declared bounds leave no feasible envelope, naming the key.
    pub fn derive(cfg: &FilterConfig) -> Result<Self, ConfigError> {
        let set = InputSet::of(cfg);
        let g = set.gravity_mps2;
        let m = cfg.vehicle.mass_kg;
        let b = &cfg.barrier;
        let r = &cfg.robust;
        let (k_lo, k_hi) = thrust_factor_range(r.mass_error);
        let additive = r.max_disturbance_mps2 + r.tension_error_n / m;
        // Authority in direction −n that the plant surely realises, less the declared additive
        // disturbances: min over κ of κ·σ(n) − (κ − 1)·g·n_z (BARRIER.md, "The budget").
        let authority_along = |n: &Vector3<f64>| {
            let sigma = set.support(&-n);
            [k_lo, k_hi]
                .iter()
                .map(|k| k * sigma - (k - 1.0) * g * n.z)
                .fold(f64::INFINITY, f64::min)
                - additive
        };
        let mut authority = f64::INFINITY;
        for i in 0..=720 {
            let th = std::f64::consts::PI * (i as f64 / 720.0 - 0.5);
            authority = authority.min(authority_along(&Vector3::new(th.cos(), 0.0, th.sin())));
        }
        let ground_authority = authority_along(&-Vector3::z());
        let tether_weight =
            cfg.vehicle.tether_weight_fraction * cfg.vehicle.tether_density_kgpm * b.l_max_m * g;
        if authority <= 0.0 {
            return Err(ConfigError::OutOfRange {
                key: "robust.max-disturbance-mps2".into(),
                value: r.max_disturbance_mps2.to_string(),
                allowed: format!(
                    "bounds that leave braking authority: with mass-error {} and tension-error-n {} \
                     the input limits leave {:.3} m/s² for the additive disturbance",
                    r.mass_error,
                    r.tension_error_n,
                    authority + r.max_disturbance_mps2
                ),
            });
        }
        let drag_max = cfg
            .vehicle
            .drag_coeff_nspm
            .iter()
            .copied()
            .fold(0.0, f64::max)
            / m;
        let braking = b.braking_accel_mps2.unwrap_or(0.5 * authority);
        if braking >= authority {
            return Err(ConfigError::OutOfRange {
                key: "barrier.braking-accel-mps2".into(),
                value: braking.to_string(),
                allowed: format!("< {authority:.3} m/s², the authority the declared bounds leave"),
            });
        }
        let rate = b.recovery_rate_per_s;
        // The state's age is a delay in the loop like the inner loop's lag.
        let lag = b.inner_loop_lag_s + b.state_delay_s;
        let lambda = r.observer_bandwidth_per_s;
        let observer_error =
            r.max_disturbance_rate_mps3 / lambda + 2.0 * lambda * r.velocity_noise_mps;
        let initial = r.max_disturbance_mps2
            + r.tension_error_n / m
            + (k_hi - 1.0).max(1.0 - k_lo) * g
            + tether_weight / m;
        // With the prediction, the rows see the worst point of the tube `w = e + ε` spans over
        // the horizon: the state's age (as measured, at most the observer's gap) plus the
        // inner loop's dead time. The observer's bound `e` falls from its initial value after
        // a reset (whose first τ is not predicted) to its steady value; both ends are checked.
        let horizon = b.inner_loop_lag_s + b.state_delay_s.max(r.observer_max_gap_s);
        let tubes =
            [observer_error, initial].map(|e| Tube::of(e + r.inner_loop_error_mps2, horizon));
        let thrust_max = set.thrust_max_mps2;
        // Speed and L_eff depend on each other through the margin; iterate (converges in a few
        // steps: the margin grows slowly with speed).
        // With the prediction, the sphere of a tick without one (the full lag margin) must be
        // feasible too.
        let margin_at = |speed: f64, predicted: bool| {
            tether_margin(
                cfg,
                speed,
                thrust_max,
                braking,
                b.sample_period_s,
                lag,
                predicted,
            )
        };
        // The sphere at `speed`, with or without the prediction, if the QP is feasible on it.
        let sphere_at = |speed: f64, predicted: bool| -> Option<f64> {
            let margin = margin_at(speed, predicted);
            let l_eff = b.l_max_m - margin;
            if l_eff < 0.5 * b.l_max_m {
                return None;
            }
            let curve = BrakingCurve::tether(braking, l_eff, b.curve_smoothing_mps);
            let tubes: &[Tube] = if predicted { &tubes } else { &[Tube::NONE] };
            tubes
                .iter()
                .all(|t| tether_demand(&curve, l_eff, speed, rate, drag_max, *t) <= authority)
                .then_some(l_eff)
        };
        let fastest = |predicted: bool| {
            let (mut lo, mut hi) = (0.0, 50.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if sphere_at(mid, predicted).is_some() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo
        };
        // Without the prediction every tick sees the full lag margin, and the envelope speed is
        // the fastest that sphere admits. With it, the ticks that cannot be predicted (the
        // first τ after a start or an observer reset) see the full lag margin at the fastest
        // speed it admits, and a state faster than that is outside their envelope (a brake):
        // the envelope speed is the predicted sphere's.
        let unpredicted_max = fastest(false);
        if unpredicted_max <= 0.05 {
            return Err(ConfigError::OutOfRange {
                key: "barrier.inner-loop-lag-s".into(),
                value: format!("{}", b.inner_loop_lag_s),
                allowed: format!(
                    "a lag whose margin leaves a feasible sphere of at least half of L_max                      ({:.2} m) at some speed above 0.05 m/s",
                    0.5 * b.l_max_m
                ),
            });
        }
        let max_speed = if b.predict_delay {
            fastest(true)
        } else {
            unpredicted_max
        };
        let speed = b.envelope_speed_mps.unwrap_or(max_speed);
        let Some(l_eff) = sphere_at(speed, b.predict_delay).filter(|_| speed > 0.05) else {
            return Err(ConfigError::OutOfRange {
                key: "barrier.envelope-speed-mps".into(),
                value: format!("{speed:.3}"),
                allowed: format!(
                    "≤ {max_speed:.3} m/s, the largest speed the feasibility check admits with \
                     a braking curve of {braking:.3} m/s² (and > 0.05 m/s)"
                ),
            });
        };
        let unpredicted_speed = speed.min(unpredicted_max);
        let margin = b.l_max_m - l_eff;
        let lag_margin = margin_at(speed, false);
        let unpredicted_margin = margin_at(unpredicted_speed, false);
        // Ground row: braking curve, drag, tether weight and measured tension all pull down.
        let ground_left = ground_authority - braking - drag_max * speed - tether_weight / m;
        if ground_left <= 0.0 {
            return Err(ConfigError::OutOfRange {
                key: "vehicle.tether-density-kgpm".into(),
                value: cfg.vehicle.tether_density_kgpm.to_string(),
                allowed: format!(
                    "a tether whose weight at L_max ({tether_weight:.2} N) leaves upward \
                     authority: {:.3} m/s² are left for it after the braking curve and the \
                     declared bounds",
                    ground_authority - braking - drag_max * speed
                ),
            });
        }
        // Rest point when pushed outward: γ·s(h) = 2·r·e with the steady error e; with the
        // prediction, at the worst point of the steady tube over the usual horizon (its
        // velocity push must still be stoppable): s(h)/(2r) = δv + e/γ, a further δ inside.
        let e = observer_error;
        let vs = b.curve_smoothing_mps;
        // At rest the commands hold still, so the inner loop's error is its steady one.
        let rest_tube = if b.predict_delay {
            Tube::of(e + r.inner_loop_error_at(Some(0.0)), lag)
        } else {
            Tube::NONE
        };
        let rest_offset = ((vs + rest_tube.push_mps + e / rate).powi(2) - vs * vs)
            / (2.0 * braking)
            + rest_tube.push_m;
        Ok(Self {
            hover_ball_mps2: set.hover_ball(),
            authority_mps2: authority,
            ground_authority_mps2: ground_authority,
            braking_accel_mps2: braking,
            recovery_rate_per_s: rate,
            speed_rate_per_s: speed_rate(b.sample_period_s + lag),
            curve_smoothing_mps: vs,
            margin_m: margin,
            lag_margin_m: lag_margin,
            unpredicted_speed_mps: unpredicted_speed,
            unpredicted_margin_m: unpredicted_margin,
            l_eff_m: l_eff,
            envelope_speed_mps: speed,
            max_envelope_speed_mps: max_speed,
            envelope_tension_n: ground_left * m,
            tether_weight_n: tether_weight,
            observer_error_mps2: observer_error,
            observer_initial_error_mps2: initial,
            rest_offset_m: rest_offset,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn support_matches_a_brute_force_search() {
        let set = InputSet::of(&FilterConfig::default());
        let mut rng = crate::envelope::Rng::new(7);
        for _ in 0..200 {
            let dir = rng.direction();
            let best = set.support(&dir);
            // Brute force over a grid of the set.
            let mut brute = f64::NEG_INFINITY;
            for i in 0..=60 {
                for j in 0..=60 {
                    let az = (i as f64 / 60.0) * std::f64::consts::TAU;
                    let a_z = set.thrust_min_mps2
                        + (set.thrust_max_mps2 - set.thrust_min_mps2) * j as f64 / 60.0;
                    let rmax = (set.tan_tilt * a_z)
                        .min((set.thrust_max_mps2.powi(2) - a_z * a_z).max(0.0).sqrt());
                    let a = Vector3::new(rmax * az.cos(), rmax * az.sin(), a_z);
                    brute = brute.max(dir.dot(&(a - Vector3::z() * set.gravity_mps2)));
                }
            }
            assert!(
                best >= brute - 1e-6,
                "closed form {best} below brute force {brute}"
            );
            assert!(
                best <= brute + 0.5,
                "closed form {best} far above brute force {brute}"
            );
        }
    }

    #[test]
    fn horizontal_braking_while_climbing_is_about_11_mps2() {
        let set = InputSet::of(&FilterConfig::default());
        let u = set.furthest_along(&-Vector3::x());
        assert!((u.x + 19.62 * 35f64.to_radians().sin()).abs() < 1e-6, "{u}");
        assert!(u.z > 6.0, "climbs while braking: {u}");
    }

    #[test]
    fn the_tube_lowers_the_demand_where_the_row_binds() {
        // At the braking curve's edge, moving outward, the worst point of a tube moves with
        // its centre (slower outward than itself), so the row asks less braking of it than of
        // a state with the worst point's own velocity; the feasibility check sees both.
        let (l, speed, rate) = (12.5, 2.8, 2.0);
        let curve = BrakingCurve::tether(1.5, l, 0.5);
        let plain = tether_demand(&curve, l, speed, rate, 0.1, Tube::NONE);
        let tube = tether_demand(&curve, l, speed, rate, 0.1, Tube::of(1.74, 0.28));
        eprintln!("demand {plain:.3} plain, {tube:.3} with the tube");
        assert!(plain.is_finite() && tube.is_finite());
        assert!(tube < plain, "{tube} vs {plain}");
        // A wide tube (the observer's bound right after a reset) stays bounded too.
        let wide = tether_demand(&curve, l, speed, rate, 0.1, Tube::of(6.1, 0.35));
        assert!(wide.is_finite() && wide < plain + 1.0, "{wide} vs {plain}");
    }

    #[test]
    fn default_bounds_leave_a_feasible_envelope() {
        let g = BarrierGains::derive(&FilterConfig::default()).unwrap();
        assert!(g.braking_accel_mps2 > 0.5, "{g:?}");
        assert!(g.envelope_speed_mps >= 2.0, "{g:?}");
        assert!(g.margin_m > 0.0 && g.margin_m < 0.6, "{g:?}");
        assert!(g.rest_offset_m < 0.3, "{g:?}");
    }

    #[test]
    fn short_and_long_tethers_derive_an_envelope() {
        // The paper's tether (0.034 kg/m) up to where its weight leaves no upward authority.
        for l in [3.0, 5.0, 13.0, 20.0, 25.0] {
            let mut cfg = FilterConfig::default();
            cfg.barrier.l_max_m = l;
            let g = BarrierGains::derive(&cfg).unwrap_or_else(|e| panic!("L_max {l}: {e}"));
            assert!(g.envelope_speed_mps > 0.3, "L_max {l}: {g:?}");
        }
        let mut cfg = FilterConfig::default();
        cfg.barrier.l_max_m = 60.0;
        assert_eq!(
            BarrierGains::derive(&cfg).unwrap_err().key(),
            Some("vehicle.tether-density-kgpm"),
            "10 N of tether at 60 m: refused, naming the key"
        );
        // A light tether (5 g/m, a thin data and strength line) from 3 m to 100 m.
        for l in [3.0, 30.0, 60.0, 100.0] {
            let mut cfg = FilterConfig::default();
            cfg.barrier.l_max_m = l;
            cfg.vehicle.tether_density_kgpm = 0.005;
            let g = BarrierGains::derive(&cfg).unwrap_or_else(|e| panic!("L_max {l}: {e}"));
            assert!(g.envelope_speed_mps > 0.3, "L_max {l}: {g:?}");
        }
    }

    #[test]
    fn bounds_without_authority_are_refused_with_their_key() {
        let mut cfg = FilterConfig::default();
        cfg.robust.max_disturbance_mps2 = 20.0;
        assert_eq!(
            BarrierGains::derive(&cfg).unwrap_err().key(),
            Some("robust.max-disturbance-mps2")
        );
        let mut cfg = FilterConfig::default();
        cfg.barrier.envelope_speed_mps = Some(30.0);
        assert_eq!(
            BarrierGains::derive(&cfg).unwrap_err().key(),
            Some("barrier.envelope-speed-mps")
        );
    }
}
