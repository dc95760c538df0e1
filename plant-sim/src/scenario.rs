//! Scenario files (TOML, documented in SCENARIOS.md): initial state, duration, an L_max
//! override, vehicle parameters, a reference, and disturbances.

use crate::controller::WinchLaw;
use crate::plant::PlantParams;
use leash_filter::FilterConfig;
use leash_filter::envelope::Rng;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A reference trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Reference {
    /// Hold a point.
    Setpoint {
        /// Target, m.
        #[serde(rename = "target-m")]
        target_m: [f64; 3],
    },
    /// Move along a straight line at constant velocity.
    Line {
        /// Start, m.
        #[serde(rename = "start-m")]
        start_m: [f64; 3],
        /// Velocity, m/s.
        #[serde(rename = "velocity-mps")]
        velocity_mps: [f64; 3],
    },
    /// A horizontal circle around the winch.
    Circle {
        /// Radius, m.
        #[serde(rename = "radius-m")]
        radius_m: f64,
        /// Height, m.
        #[serde(rename = "height-m")]
        height_m: f64,
        /// Angular rate, rad/s.
        #[serde(rename = "rate-radps")]
        rate_radps: f64,
    },
    /// Fly through waypoints at constant speed, then hold the last.
    Waypoints {
        /// Points, m.
        #[serde(rename = "points-m")]
        points_m: Vec<[f64; 3]>,
        /// Speed, m/s.
        #[serde(rename = "speed-mps")]
        speed_mps: f64,
    },
    /// An operator's joystick: the setpoint is pushed by seeded random or scripted kicks,
    /// the paper's "incorrect user inputs".
    Joystick {
        /// Where the stick starts, m.
        #[serde(rename = "start-m")]
        start_m: [f64; 3],
        /// Seed of the random pushes.
        seed: u64,
        /// Time between pushes, s.
        #[serde(rename = "push-period-s")]
        push_period_s: f64,
        /// Size of a push, m.
        #[serde(rename = "push-m")]
        push_m: f64,
        /// Fraction of each push pointing away from the winch (0: random, 1: straight out).
        #[serde(rename = "outward-bias", default)]
        outward_bias: f64,
    },
}

/// Disturbances applied to the plant only; the filter does not know them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Disturbances {
    /// Constant wind, m/s.
    pub wind_mps: [f64; 3],
    /// Gust amplitude, m/s (seeded, smoothly varying).
    pub gust_mps: f64,
    /// Gust time scale, s.
    pub gust_period_s: f64,
    /// Plant mass over the filter's model mass, minus one (0.1: plant 10 % heavier).
    pub mass_mismatch: f64,
    /// Bias added to the tension the filter and the autopilot measure, N.
    pub tension_bias_n: f64,
    /// Seed of the gusts.
    pub seed: u64,
}

/// What the autopilot's estimator gets wrong: seeded noise (uniform in a ball of the given
/// radius, so it is bounded) and a delay of the state it sees.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Sensors {
    /// Position noise bound, m.
    pub position_noise_m: f64,
    /// Velocity noise bound, m/s.
    pub velocity_noise_mps: f64,
    /// Tension noise bound, N.
    pub tension_noise_n: f64,
    /// Age of the state when the autopilot and the filter see it, s.
    pub delay_s: f64,
    /// Seed of the noise.
    pub seed: u64,
}

/// Filter keys a user would change, applied on top of the defaults the scenario implies.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct FilterKeys {
    /// `barrier.envelope-speed-mps`.
    pub envelope_speed_mps: Option<f64>,
    /// `barrier.braking-accel-mps2`.
    pub braking_accel_mps2: Option<f64>,
    /// `barrier.recovery-rate-per-s`.
    pub recovery_rate_per_s: Option<f64>,
    /// `barrier.curve-smoothing-mps`.
    pub curve_smoothing_mps: Option<f64>,
    /// `barrier.inner-loop-lag-s`.
    pub inner_loop_lag_s: Option<f64>,
    /// `barrier.extra-margin-m`.
    pub extra_margin_m: Option<f64>,
    /// `barrier.ground-z-min-m`.
    pub ground_z_min_m: Option<f64>,
    /// `barrier.predict-delay`.
    pub predict_delay: Option<bool>,
    /// `robust.max-disturbance-mps2`.
    pub max_disturbance_mps2: Option<f64>,
    /// `robust.max-disturbance-rate-mps3`.
    pub max_disturbance_rate_mps3: Option<f64>,
    /// `robust.tension-error-n`.
    pub tension_error_n: Option<f64>,
    /// `robust.mass-error`.
    pub mass_error: Option<f64>,
    /// `robust.velocity-noise-mps`.
    pub velocity_noise_mps: Option<f64>,
    /// `robust.observer-bandwidth-per-s`.
    pub observer_bandwidth_per_s: Option<f64>,
}

/// What the winch's own controller does: its torque is the nominal one, which Leash passes
/// through, or with `commanded` filters with the vehicle's command (`tether.commands-winch`).
/// The drum's limits are the vehicle's `drum-torque-limit-nm` and `drum-speed-limit-mps`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct WinchSpec {
    /// From this time on the winch holds its drum still (a braked drum), s; before it, and
    /// without it, the winch follows the vehicle with 0.3 m of slack.
    pub hold_from_s: Option<f64>,
    /// Leash commands the winch (`tether.commands-winch`).
    pub commanded: bool,
    /// The slack floor T_min, N (`tether.slack-floor-n`, with `commanded`): the run counts the
    /// ticks under it from the first the tension reached it.
    pub slack_floor_n: Option<f64>,
    /// The tether's slack at the start, m (default: the winch's 0.3 m).
    pub initial_slack_m: Option<f64>,
}

/// The winch's own controller over a run: its law at each tick, and the length it brakes at.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WinchController {
    hold_from_s: Option<f64>,
    braked_at_m: Option<f64>,
}

impl WinchController {
    /// The controller of `spec`, before its first tick.
    pub fn new(spec: &WinchSpec) -> Self {
        Self {
            hold_from_s: spec.hold_from_s,
            braked_at_m: None,
        }
    }

    /// The law at time `t_s` with the paid-out length the winch measures, `length_m`: the
    /// brake comes on at the first tick from `hold-from-s` and holds the longest length paid
    /// out since (a drum that was still turning, or that the tension back-drove, is held where
    /// it got to: a brake never winds in).
    pub fn law(&mut self, t_s: f64, length_m: f64) -> WinchLaw {
        match self.hold_from_s {
            Some(from) if t_s >= from => {
                let held = self.braked_at_m.get_or_insert(length_m);
                *held = held.max(length_m);
                WinchLaw::Hold { length_m: *held }
            }
            _ => WinchLaw::Follow,
        }
    }
}

/// Initial state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Initial {
    /// Position, m.
    pub position_m: [f64; 3],
    /// Velocity, m/s.
    pub velocity_mps: [f64; 3],
    /// Yaw, rad.
    pub yaw_rad: f64,
}

impl Default for Initial {
    fn default() -> Self {
        Self {
            position_m: [0.0, 0.0, 1.0],
            velocity_mps: [0.0; 3],
            yaw_rad: 0.0,
        }
    }
}

/// One scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Scenario {
    /// Name in the summary.
    pub name: String,
    /// One line on what it shows.
    #[serde(default)]
    pub description: String,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Physics step, s (≤ 0.001).
    #[serde(default = "default_dt")]
    pub dt_s: f64,
    /// Control period: the autopilot and the filter run every this, and the command is held
    /// in between (zero-order hold), s (1–20 ms; default: the physics step).
    #[serde(default)]
    pub control_period_s: Option<f64>,
    /// Tether reach override, m (default 13).
    #[serde(default)]
    pub l_max_m: Option<f64>,
    /// Whether tracking is expected to converge (inside the sphere), for the summary check.
    #[serde(default)]
    pub expect_tracking: bool,
    /// The scenario leaves the filter's operating envelope on purpose (e.g. far too fast):
    /// flagged maximum-brake fallbacks are expected, every one of them flagged.
    #[serde(default)]
    pub expect_fallback: bool,
    /// Initial state.
    #[serde(default)]
    pub initial: Initial,
    /// Plant parameters.
    #[serde(default)]
    pub vehicle: PlantParams,
    /// The winch's own controller.
    #[serde(default)]
    pub winch: WinchSpec,
    /// Reference.
    pub reference: Reference,
    /// Disturbances.
    #[serde(default)]
    pub disturbance: Disturbances,
    /// Sensor errors.
    #[serde(default)]
    pub sensors: Sensors,
    /// Filter keys.
    #[serde(default)]
    pub filter: FilterKeys,
}

fn default_dt() -> f64 {
    0.001
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let s: Self =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        s.validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(s)
    }

    /// Rejects nonsense with the key named.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 36_000.0) {
            return Err(format!(
                "duration-s = {} must be in (0, 36000] s",
                self.duration_s
            ));
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= 0.001) {
            return Err(format!(
                "dt-s = {} must be in (0, 0.001] s (physics at 1 kHz or faster)",
                self.dt_s
            ));
        }
        if let Some(c) = self.control_period_s
            && !(c.is_finite() && (self.dt_s..=0.020 + 1e-12).contains(&c))
        {
            return Err(format!(
                "control-period-s = {c} must be in [dt-s, 0.02] s (1 to 20 ms)"
            ));
        }
        let sn = &self.sensors;
        for (key, v, hi) in [
            ("sensors.position-noise-m", sn.position_noise_m, 10.0),
            ("sensors.velocity-noise-mps", sn.velocity_noise_mps, 10.0),
            ("sensors.tension-noise-n", sn.tension_noise_n, 1000.0),
            ("sensors.delay-s", sn.delay_s, 0.5),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be in [0, {hi}]"));
            }
        }
        let v = &self.vehicle;
        for (key, value) in [
            ("vehicle.drum-torque-limit-nm", v.drum_torque_limit_nm),
            ("vehicle.drum-speed-limit-mps", v.drum_speed_limit_mps),
            ("vehicle.tether-working-load-n", v.tether_working_load_n),
            ("winch.hold-from-s", self.winch.hold_from_s),
            ("winch.slack-floor-n", self.winch.slack_floor_n),
            ("winch.initial-slack-m", self.winch.initial_slack_m),
        ] {
            if let Some(x) = value.filter(|x| !(x.is_finite() && *x >= 0.0)) {
                return Err(format!("{key} = {x} must be finite and ≥ 0"));
            }
        }
        if let Some(l) = self.l_max_m.filter(|l| !(l.is_finite() && *l > 1.0)) {
            return Err(format!("l-max-m = {l} must be > 1 m"));
        }
        if let Reference::Waypoints {
            points_m,
            speed_mps,
        } = &self.reference
            && (points_m.is_empty() || !speed_mps.is_finite() || *speed_mps <= 0.0)
        {
            return Err("reference: waypoints need points-m and speed-mps > 0".into());
        }
        Ok(())
    }

    /// L_max of this scenario, m.
    pub fn l_max(&self) -> f64 {
        self.l_max_m.unwrap_or(13.0)
    }

    /// Physics steps per control period (≥ 1).
    pub fn control_steps(&self) -> u64 {
        self.control_period_s
            .map_or(1, |c| (c / self.dt_s).round().max(1.0) as u64)
    }
}

/// A reference evaluated along time: position, velocity, acceleration.
#[derive(Debug)]
pub struct ReferenceGen {
    reference: Reference,
    rng: Rng,
    joystick: Vector3<f64>,
    next_push_s: f64,
}

impl ReferenceGen {
    /// Starts a reference.
    pub fn new(reference: &Reference) -> Self {
        let (seed, start) = match reference {
            Reference::Joystick { seed, start_m, .. } => (*seed, Vector3::from(*start_m)),
            _ => (0, Vector3::zeros()),
        };
        Self {
            reference: reference.clone(),
            rng: Rng::new(seed),
            joystick: start,
            next_push_s: 0.0,
        }
    }

    /// Reference at time `t` (called with increasing `t`).
    pub fn at(&mut self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let zero = Vector3::zeros();
        match &self.reference {
            Reference::Setpoint { target_m } => (Vector3::from(*target_m), zero, zero),
            Reference::Line {
                start_m,
                velocity_mps,
            } => {
                let v = Vector3::from(*velocity_mps);
                (Vector3::from(*start_m) + v * t, v, zero)
            }
            Reference::Circle {
                radius_m,
                height_m,
                rate_radps,
            } => {
                let (s, c) = (rate_radps * t).sin_cos();
                let (r, w) = (*radius_m, *rate_radps);
                (
                    Vector3::new(r * c, r * s, *height_m),
                    Vector3::new(-r * w * s, r * w * c, 0.0),
                    Vector3::new(-r * w * w * c, -r * w * w * s, 0.0),
                )
            }
            Reference::Waypoints {
                points_m,
                speed_mps,
            } => {
                let mut remaining = t * speed_mps;
                for pair in points_m.windows(2) {
                    let (a, b) = (Vector3::from(pair[0]), Vector3::from(pair[1]));
                    let len = (b - a).norm();
                    if remaining <= len && len > 0.0 {
                        let dir = (b - a) / len;
                        return (a + dir * remaining, dir * *speed_mps, zero);
                    }
                    remaining -= len;
                }
                (
                    Vector3::from(*points_m.last().expect("validated non-empty")),
                    zero,
                    zero,
                )
            }
            Reference::Joystick {
                push_period_s,
                push_m,
                outward_bias,
                ..
            } => {
                if t >= self.next_push_s {
                    self.next_push_s = t + push_period_s;
                    let random = self.rng.direction();
                    let out = if self.joystick.norm() > 1e-6 {
                        self.joystick / self.joystick.norm()
                    } else {
                        Vector3::x()
                    };
                    let mut push = (random * (1.0 - outward_bias) + out * *outward_bias) * *push_m;
                    // The operator keeps the vehicle above the ground.
                    if self.joystick.z + push.z < 1.0 {
                        push.z = push.z.abs();
                    }
                    self.joystick += push;
                }
                (self.joystick, zero, zero)
            }
        }
    }
}

/// Seeded, smoothly varying gusts: a sum of three sinusoids per axis with random phases.
#[derive(Debug)]
pub struct Gusts {
    base: Vector3<f64>,
    amplitude: f64,
    phases: [[f64; 3]; 3],
    periods: [f64; 3],
}

impl Gusts {
    /// Gusts for `d`.
    pub fn new(d: &Disturbances) -> Self {
        let mut rng = Rng::new(d.seed);
        let period = if d.gust_period_s > 0.0 {
            d.gust_period_s
        } else {
            3.0
        };
        let mut phases = [[0.0; 3]; 3];
        for row in &mut phases {
            for p in row.iter_mut() {
                *p = rng.range(0.0, std::f64::consts::TAU);
            }
        }
        Self {
            base: Vector3::from(d.wind_mps),
            amplitude: d.gust_mps,
            phases,
            periods: [period, period * 0.37, period * 0.13],
        }
    }

    /// Wind at time `t`, m/s.
    pub fn at(&self, t: f64) -> Vector3<f64> {
        let mut w = self.base;
        for axis in 0..3 {
            let mut g = 0.0;
            for (k, period) in self.periods.iter().enumerate() {
                g += (std::f64::consts::TAU * t / period + self.phases[axis][k]).sin()
                    / (k as f64 + 1.0);
            }
            w[axis] += self.amplitude * g / 1.833;
        }
        w
    }
}

/// What a scenario implies for the filter and the plant.
impl Scenario {
    /// The filter configuration a scenario implies: the defaults with its L_max, its model vehicle
    /// (the filter knows the model, not the plant's mass error), its control period, and the keys
    /// of its `[filter]` table.
    pub fn filter_config(&self) -> FilterConfig {
        let mut cfg = FilterConfig::default();
        let v = &self.vehicle;
        cfg.barrier.l_max_m = self.l_max();
        cfg.barrier.sample_period_s = self.control_steps() as f64 * self.dt_s;
        cfg.vehicle.mass_kg = v.mass_kg;
        cfg.vehicle.gravity_mps2 = v.gravity_mps2;
        cfg.vehicle.drag_coeff_nspm = v.drag_coeff_nspm;
        cfg.vehicle.tether_density_kgpm = if v.tether_weight {
            v.tether_density_kgpm
        } else {
            0.0
        };
        cfg.limits.thrust_to_weight = v.thrust_to_weight;
        cfg.envelope.max_range_m = cfg.envelope.max_range_m.max(4.0 * self.l_max());
        let k = &self.filter;
        let b = &mut cfg.barrier;
        b.envelope_speed_mps = k.envelope_speed_mps.or(b.envelope_speed_mps);
        b.braking_accel_mps2 = k.braking_accel_mps2.or(b.braking_accel_mps2);
        b.recovery_rate_per_s = k.recovery_rate_per_s.unwrap_or(b.recovery_rate_per_s);
        b.curve_smoothing_mps = k.curve_smoothing_mps.unwrap_or(b.curve_smoothing_mps);
        b.inner_loop_lag_s = k.inner_loop_lag_s.unwrap_or(b.inner_loop_lag_s);
        b.extra_margin_m = k.extra_margin_m.unwrap_or(b.extra_margin_m);
        b.ground_z_min_m = k.ground_z_min_m.unwrap_or(b.ground_z_min_m);
        b.predict_delay = k.predict_delay.unwrap_or(b.predict_delay);
        // The tether's limits the plant declares are the filter's, as its vehicle is.
        let t = &mut cfg.tether;
        t.working_load_n = v.tether_working_load_n;
        t.stiffness_npm = v.tether_stiffness_npm;
        t.drum_torque_limit_nm = v.drum_torque_limit_nm;
        t.drum_radius_m = v.winch_radius_m;
        t.commands_winch = self.winch.commanded;
        t.drum_speed_limit_mps = v.drum_speed_limit_mps;
        t.drum_inertia_kgm2 = v.winch_inertia_kgm2;
        t.drum_friction_nmspr = v.winch_friction_nmspr;
        t.slack_floor_n = self.winch.slack_floor_n;
        let r = &mut cfg.robust;
        r.max_disturbance_mps2 = k.max_disturbance_mps2.unwrap_or(r.max_disturbance_mps2);
        r.max_disturbance_rate_mps3 = k
            .max_disturbance_rate_mps3
            .unwrap_or(r.max_disturbance_rate_mps3);
        r.tension_error_n = k.tension_error_n.unwrap_or(r.tension_error_n);
        r.mass_error = k.mass_error.unwrap_or(r.mass_error);
        r.velocity_noise_mps = k.velocity_noise_mps.unwrap_or(r.velocity_noise_mps);
        r.observer_bandwidth_per_s = k
            .observer_bandwidth_per_s
            .unwrap_or(r.observer_bandwidth_per_s);
        cfg
    }

    /// The plant as it really is: the scenario's model vehicle with its mass error applied (the
    /// autopilot and the filter know only the model).
    pub fn true_plant(&self) -> PlantParams {
        PlantParams {
            mass_kg: self.vehicle.mass_kg * (1.0 + self.disturbance.mass_mismatch),
            ..self.vehicle.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoints_are_followed_at_constant_speed_then_held() {
        let mut r = ReferenceGen::new(&Reference::Waypoints {
            points_m: vec![[0.0, 0.0, 2.0], [4.0, 0.0, 2.0], [4.0, 3.0, 2.0]],
            speed_mps: 2.0,
        });
        assert!((r.at(1.0).0 - Vector3::new(2.0, 0.0, 2.0)).norm() < 1e-12);
        assert!((r.at(2.5).0 - Vector3::new(4.0, 1.0, 2.0)).norm() < 1e-12);
        assert!((r.at(2.5).1 - Vector3::new(0.0, 2.0, 0.0)).norm() < 1e-12);
        assert_eq!(r.at(100.0).0, Vector3::new(4.0, 3.0, 2.0));
    }

    #[test]
    fn joystick_is_seeded_and_pushes_outward() {
        let js = Reference::Joystick {
            start_m: [2.0, 0.0, 4.0],
            seed: 3,
            push_period_s: 1.0,
            push_m: 1.0,
            outward_bias: 1.0,
        };
        let (mut a, mut b) = (ReferenceGen::new(&js), ReferenceGen::new(&js));
        for k in 0..10 {
            let t = k as f64 * 0.5;
            assert_eq!(a.at(t).0, b.at(t).0, "same seed, same pushes");
        }
        assert!(
            a.at(5.0).0.norm() > 5.0,
            "fully outward pushes move away from the winch"
        );
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_key_named() {
        let base = "name = \"x\"\nduration-s = 5.0\n[reference]\nkind = \"setpoint\"\ntarget-m = [1.0, 1.0, 1.0]\n";
        assert!(toml::from_str::<Scenario>(base).unwrap().validate().is_ok());
        let bad_dt: Scenario = toml::from_str(&format!("dt-s = 0.01\n{base}")).unwrap();
        assert!(bad_dt.validate().unwrap_err().contains("dt-s"));
        assert!(
            toml::from_str::<Scenario>(&format!("{base}bogus = 1\n")).is_err(),
            "unknown keys are refused"
        );
    }

    #[test]
    fn gusts_are_bounded_and_seeded() {
        let d = Disturbances {
            wind_mps: [1.0, 0.0, 0.0],
            gust_mps: 2.0,
            gust_period_s: 4.0,
            seed: 5,
            ..Disturbances::default()
        };
        let (g1, g2) = (Gusts::new(&d), Gusts::new(&d));
        for k in 0..1000 {
            let t = k as f64 * 0.01;
            assert_eq!(g1.at(t), g2.at(t));
            assert!((g1.at(t) - Vector3::new(1.0, 0.0, 0.0)).amax() <= 2.0 + 1e-9);
        }
    }
}
