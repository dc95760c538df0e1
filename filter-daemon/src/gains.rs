//! The gain rule: barrier gains, margin and operating envelope derived from the braking
//! acceleration that the input limits leave available. The derivation is in BARRIER.md.

use crate::config::{ConfigError, FilterConfig};

/// Numbers derived once from a validated [`FilterConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierGains {
    /// Radius of the largest ball around u = 0 (hover) inside the input set, m/s².
    pub hover_ball_mps2: f64,
    /// Braking acceleration guaranteed in every direction at envelope speed, m/s²:
    /// the hover ball less the worst drag at that speed.
    pub braking_accel_mps2: f64,
    /// Sampling and inner-loop-lag margin plus the configured extra, m.
    pub margin_m: f64,
    /// The sphere the barrier enforces: L_max less the margin, m.
    pub l_eff_m: f64,
    /// Tether barrier gain k1 = k2, 1/s.
    pub tether_gain_per_s: f64,
    /// Ground barrier gain k1 = k2, 1/s.
    pub ground_gain_per_s: f64,
    /// Envelope speed, m/s.
    pub envelope_speed_mps: f64,
    /// Largest envelope speed the rule's gain makes feasible: sqrt(a_b·L_eff / (2√3)), m/s.
    pub max_envelope_speed_mps: f64,
    /// Largest measured tension for which the ground barrier is proven feasible, N.
    pub envelope_tension_n: f64,
}

/// Worst value over r ∈ (0, L] of the tether feasibility margin (BARRIER.md, "Feasibility"):
/// non-negative means every state of the envelope admits a feasible tether row.
pub fn tether_feasibility_margin(braking: f64, l_eff: f64, speed: f64, gain: f64) -> f64 {
    // Condition at the origin: the barrier alone must tolerate the envelope speed.
    let at_origin = gain * gain * l_eff * l_eff / 2.0 - speed * speed;
    // Condition at r*, where the ψ1 ≥ 0 bound on radial speed meets the speed bound.
    let d = speed / gain;
    let r_star = (d * d + l_eff * l_eff).sqrt() - d;
    let at_knee = r_star * (braking - gain * speed) - speed * speed;
    at_origin.min(at_knee)
}

impl BarrierGains {
    /// Derives gains and margin from `cfg`, and refuses gains outside the feasible range.
    pub fn derive(cfg: &FilterConfig) -> Result<Self, ConfigError> {
        let g = cfg.vehicle.gravity_mps2;
        let l = &cfg.limits;
        let b = &cfg.barrier;
        let thrust_max = l.thrust_to_weight * g;
        let tilt = l.max_tilt_deg.to_radians();
        let hover_ball = (thrust_max - g)
            .min(g * tilt.sin())
            .min(g * (1.0 - l.min_thrust_to_weight));
        let drag_max = cfg
            .vehicle
            .drag_coeff_nspm
            .iter()
            .copied()
            .fold(0.0, f64::max);
        let speed = b.envelope_speed_mps;
        let braking = hover_ball - drag_max * speed / cfg.vehicle.mass_kg;
        if braking <= 0.0 {
            return Err(ConfigError::OutOfRange {
                key: "barrier.envelope-speed-mps".into(),
                value: speed.to_string(),
                allowed: format!(
                    "a speed whose drag leaves braking authority: < {:.3} m/s",
                    hover_ball * cfg.vehicle.mass_kg / drag_max.max(1e-12)
                ),
            });
        }
        // Sampling and lag: the command may be stale by one period plus the lag, during which
        // the vehicle moves at envelope speed and the realised acceleration may differ by up to
        // the full thrust range.
        let stale_s = b.sample_period_s + b.inner_loop_lag_s;
        let margin = speed * stale_s + thrust_max * stale_s * stale_s + b.extra_margin_m;
        let l_eff = b.l_max_m - margin;
        if l_eff < 0.5 * b.l_max_m {
            return Err(ConfigError::OutOfRange {
                key: "barrier.inner-loop-lag-s".into(),
                value: b.inner_loop_lag_s.to_string(),
                allowed: format!(
                    "a lag and period whose margin ({margin:.3} m) stays below half of l-max-m"
                ),
            });
        }
        let max_speed = (braking * l_eff / (2.0 * 3f64.sqrt())).sqrt();
        let rule_gain = braking / (2.0 * speed);
        let tether_gain = b.tether_gain_per_s.unwrap_or(rule_gain);
        let ground_gain = b.ground_gain_per_s.unwrap_or(rule_gain);
        if b.tether_gain_per_s.is_none() && speed > max_speed {
            return Err(ConfigError::OutOfRange {
                key: "barrier.envelope-speed-mps".into(),
                value: speed.to_string(),
                allowed: format!(
                    "≤ {max_speed:.3} m/s = sqrt(a_b·L_eff/(2√3)) with a_b = {braking:.3} m/s²"
                ),
            });
        }
        if tether_feasibility_margin(braking, l_eff, speed, tether_gain) < 0.0 {
            return Err(ConfigError::OutOfRange {
                key: "barrier.tether-gain-per-s".into(),
                value: tether_gain.to_string(),
                allowed: format!(
                    "a gain that keeps the envelope feasible; the rule gives {rule_gain:.4} 1/s"
                ),
            });
        }
        // The ground row needs k·v_max of authority plus the downward pull of the tether.
        let ground_left = braking - ground_gain * speed;
        if ground_left <= 0.0 {
            return Err(ConfigError::OutOfRange {
                key: "barrier.ground-gain-per-s".into(),
                value: ground_gain.to_string(),
                allowed: format!("< {:.4} 1/s (a_b / v_max)", braking / speed),
            });
        }
        Ok(Self {
            hover_ball_mps2: hover_ball,
            braking_accel_mps2: braking,
            margin_m: margin,
            l_eff_m: l_eff,
            tether_gain_per_s: tether_gain,
            ground_gain_per_s: ground_gain,
            envelope_speed_mps: speed,
            max_envelope_speed_mps: max_speed,
            envelope_tension_n: ground_left * cfg.vehicle.mass_kg,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_gains_follow_the_rule() {
        let g = BarrierGains::derive(&FilterConfig::default()).unwrap();
        // Hover ball of the default limits is the tilt bound g·sin 35°.
        assert!((g.hover_ball_mps2 - 9.81 * 35f64.to_radians().sin()).abs() < 1e-12);
        assert!((g.tether_gain_per_s - g.braking_accel_mps2 / 8.0).abs() < 1e-12);
        assert!(g.envelope_speed_mps <= g.max_envelope_speed_mps);
        assert!(
            g.margin_m > 0.2 && g.margin_m < 0.5,
            "margin {}",
            g.margin_m
        );
        assert!(
            tether_feasibility_margin(g.braking_accel_mps2, g.l_eff_m, 4.0, g.tether_gain_per_s)
                >= 0.0
        );
    }

    #[test]
    fn too_high_a_gain_is_refused_with_its_key() {
        let mut cfg = FilterConfig::default();
        cfg.barrier.tether_gain_per_s = Some(2.0);
        let err = BarrierGains::derive(&cfg).unwrap_err();
        assert_eq!(err.key(), Some("barrier.tether-gain-per-s"));
    }

    #[test]
    fn too_fast_an_envelope_is_refused() {
        let mut cfg = FilterConfig::default();
        cfg.barrier.envelope_speed_mps = 8.0;
        assert_eq!(
            BarrierGains::derive(&cfg).unwrap_err().key(),
            Some("barrier.envelope-speed-mps")
        );
    }
}
