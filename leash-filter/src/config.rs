//! Filter configuration: TOML, kebab-case keys with units, unknown keys refused, and a
//! `validate()` that names the key, the value and the allowed range of anything nonsensical.

use serde::{Deserialize, Serialize};

/// Most keep-out spheres one filter accepts (the constraint bitmask has 32 bits for them).
pub const MAX_KEEP_OUT_ZONES: usize = 32;

/// Why a configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A key holds a value outside its allowed range.
    #[error("config key `{key}` = {value} is out of range: allowed {allowed}")]
    OutOfRange {
        /// Dotted key path, e.g. `limits.max-tilt-deg`.
        key: String,
        /// The offending value, as written.
        value: String,
        /// The allowed range, in words.
        allowed: String,
    },
    /// The text is not valid TOML for this schema (unknown key, wrong type, syntax).
    #[error("config is not valid: {0}")]
    Parse(String),
    /// The file could not be read.
    #[error("cannot read config {path}: {message}")]
    Io {
        /// The path that was tried.
        path: String,
        /// The OS error.
        message: String,
    },
}

impl ConfigError {
    fn range(key: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        Self::OutOfRange {
            key: key.to_owned(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// The key this error names, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::OutOfRange { key, .. } => Some(key),
            _ => None,
        }
    }
}

/// Rigid-body and aerodynamic parameters the filter's drift model uses (paper Table 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct VehicleParams {
    /// Vehicle mass, kg.
    pub mass_kg: f64,
    /// Gravitational acceleration, m/s².
    pub gravity_mps2: f64,
    /// Linear drag coefficients A_x, A_y, A_z, N·s/m (the paper gives none; see BARRIER.md).
    pub drag_coeff_nspm: [f64; 3],
    /// Tether linear density, kg/m: its weight pulls the vehicle down (paper Table 1: 0.034).
    pub tether_density_kgpm: f64,
    /// Share of the paid-out tether's weight that hangs on the vehicle (½ for a free catenary).
    pub tether_weight_fraction: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            mass_kg: 2.84,
            gravity_mps2: 9.81,
            drag_coeff_nspm: [0.25, 0.25, 0.35],
            tether_density_kgpm: 0.034,
            tether_weight_fraction: 0.5,
        }
    }
}

/// Thrust and tilt limits, second-order cones on `u + g·e3`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct InputLimits {
    /// Maximum collective thrust over weight (dimensionless).
    pub thrust_to_weight: f64,
    /// Minimum collective thrust over weight, to keep the rotors spinning (dimensionless).
    pub min_thrust_to_weight: f64,
    /// Maximum tilt of the thrust vector from vertical, degrees.
    pub max_tilt_deg: f64,
}

impl Default for InputLimits {
    fn default() -> Self {
        Self {
            thrust_to_weight: 2.0,
            min_thrust_to_weight: 0.1,
            max_tilt_deg: 35.0,
        }
    }
}

/// Barrier geometry, gains and margins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct BarrierParams {
    /// Tether reach: the vehicle must keep ‖p‖ ≤ l-max-m, m.
    pub l_max_m: f64,
    /// Lowest allowed altitude, m (the ground barrier z ≥ z-min-m).
    pub ground_z_min_m: f64,
    /// Speed bound of the operating envelope, m/s: the QP is proven feasible for ‖v‖ ≤ this.
    /// Absent: the largest speed the feasibility proof admits (BARRIER.md).
    pub envelope_speed_mps: Option<f64>,
    /// Deceleration of the braking curve `v_out ≤ sqrt(2·a·distance)`, m/s². Absent: half of
    /// the authority left after the declared disturbances (the gain rule, BARRIER.md).
    pub braking_accel_mps2: Option<f64>,
    /// Rate at which the barrier lets the vehicle close on its braking curve, 1/s.
    pub recovery_rate_per_s: f64,
    /// Smoothing of the braking curve at the boundary, m/s: within it the curve turns into an
    /// exponential approach, so its slope stays finite.
    pub curve_smoothing_mps: f64,
    /// Control period of the loop the filter runs in, s (sampling margin). The filter measures
    /// the real period and widens the margin when that is longer.
    pub sample_period_s: f64,
    /// Inner (attitude) loop lag: time for the realised acceleration to follow the command, s.
    pub inner_loop_lag_s: f64,
    /// The lag `leash-mavlink identify` measured for the autopilot flown, s. When it is given,
    /// an `inner-loop-lag-s` shorter than it is refused: the margin would assume a faster
    /// autopilot than the one measured.
    pub identified_inner_loop_lag_s: Option<f64>,
    /// Age of the oldest state the filter is given, s: a delay in the loop that the sampling
    /// margin counts on top of the lag (the disturbance observer's lag model does not). A
    /// daemon that accepts states up to `max-state-age-ms` old is covered when this is at least
    /// that age; 0 when states are fresh (lockstep, or stamped as they are sampled and
    /// answered at once).
    pub state_delay_s: f64,
    /// Extra margin on top of the sampling and lag margin, m.
    pub extra_margin_m: f64,
    /// Apply the tether, ground and speed rows to the state predicted over the loop's delay
    /// (the state's age plus `inner-loop-lag-s`, read as a dead time) from the commands
    /// already sent, instead of widening the sphere by the worst motion over the delay
    /// (BARRIER.md, "Prediction over the delay"). What the dead time reads wrong is declared
    /// as `robust.inner-loop-error-mps2`.
    pub predict_delay: bool,
}

impl Default for BarrierParams {
    fn default() -> Self {
        Self {
            l_max_m: 13.0,
            ground_z_min_m: 0.5,
            envelope_speed_mps: None,
            braking_accel_mps2: None,
            recovery_rate_per_s: 2.0,
            curve_smoothing_mps: 0.5,
            sample_period_s: 0.001,
            inner_loop_lag_s: 0.05,
            identified_inner_loop_lag_s: None,
            state_delay_s: 0.0,
            extra_margin_m: 0.0,
            predict_delay: false,
        }
    }
}

/// Declared bounds on what the model leaves out, and the disturbance observer that estimates
/// it. The robust margin of every row is derived from these (BARRIER.md, "Robustness").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RobustParams {
    /// Largest additive unmodelled acceleration (wind and gust drag, rotor effects), m/s².
    pub max_disturbance_mps2: f64,
    /// Largest rate of change of the unmodelled acceleration, m/s³.
    pub max_disturbance_rate_mps3: f64,
    /// Largest error of the tension reading, N (bias and noise together).
    pub tension_error_n: f64,
    /// Largest relative error of the model mass: the plant weighs (1 ± this)·mass-kg.
    pub mass_error: f64,
    /// Largest error of the velocity estimate, m/s (noise; enters the observer's error bound).
    pub velocity_noise_mps: f64,
    /// Largest error of a measured acceleration (`VehicleState::accel_mps2`), m/s².
    pub accel_noise_mps2: f64,
    /// Observer bandwidth λ, 1/s: its error decays as e^(−λt) and its steady error is ḋ/λ.
    pub observer_bandwidth_per_s: f64,
    /// A state gap longer than this resets the observer, s.
    pub observer_max_gap_s: f64,
    /// At or below this altitude the vehicle may rest on the ground: the observer resets, m.
    pub ground_contact_z_m: f64,
    /// Largest error of the state estimate's position (an EKF's against the truth), m. The
    /// margin grows by it: the vehicle may be that much further out than the filter sees.
    pub estimate_position_error_m: f64,
    /// Largest error of the state estimate's velocity, m/s (a slow bias, unlike the noise of
    /// `velocity-noise-mps`). The margin grows by the extra distance it takes to stop:
    /// `e_v·(T_s + τ + δ) + e_v²/(2·a_b)`.
    pub estimate_velocity_error_mps: f64,
    /// With `barrier.predict-delay`: the largest difference between the acceleration the
    /// inner loop realises and the command it was sent `inner-loop-lag-s` earlier (a lag's
    /// or a jerk limit's shape, a gain), m/s². The prediction is pushed by it, with the
    /// observer's error bound, in each barrier's worst direction. It bounds the error
    /// whatever the commands did (for steps up to those `identify` flew).
    pub inner_loop_error_mps2: f64,
    /// With `barrier.predict-delay`: the same error while the commands already sent held
    /// still over `inner-loop-settle-s` before the prediction, m/s² (what a loop with unit
    /// gain misses when nothing changed: noise, and the first response to the newest step).
    /// Not given: `inner-loop-error-mps2`, whatever the commands did.
    pub inner_loop_steady_error_mps2: Option<f64>,
    /// With `barrier.predict-delay`: how much the error grows per m/s² of spread of the
    /// commands sent over `inner-loop-settle-s` (their largest distance from the newest one),
    /// up to `inner-loop-error-mps2`.
    pub inner_loop_error_per_step: f64,
    /// The inner loop's memory, s: a command step older than this before the prediction's
    /// state no longer shows in what the loop realises.
    pub inner_loop_settle_s: f64,
}

impl RobustParams {
    /// The commands' spread beyond which [`RobustParams::inner_loop_error_at`] no longer
    /// grows, m/s² (`None`: it never depends on the spread, without a steady error): a search
    /// for the spread may stop there.
    pub fn inner_loop_spread_cap(&self) -> Option<f64> {
        self.inner_loop_steady_error_mps2.map(|steady| {
            if self.inner_loop_error_per_step > 0.0 {
                ((self.inner_loop_error_mps2 - steady) / self.inner_loop_error_per_step).max(0.0)
            } else {
                0.0
            }
        })
    }

    /// The inner loop's error against the dead-time reading (`ε`, m/s²) when the commands sent
    /// over the settle window spread by `spread` m/s² (`None`: the history does not reach
    /// back over it): `min(ε_max, ε_steady + ρ·spread)`.
    pub fn inner_loop_error_at(&self, spread: Option<f64>) -> f64 {
        let max = self.inner_loop_error_mps2;
        match (self.inner_loop_steady_error_mps2, spread) {
            (Some(steady), Some(s)) if s.is_finite() => {
                (steady + self.inner_loop_error_per_step * s).min(max)
            }
            _ => max,
        }
    }
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            max_disturbance_mps2: 2.0,
            max_disturbance_rate_mps3: 3.0,
            tension_error_n: 2.0,
            mass_error: 0.2,
            velocity_noise_mps: 0.02,
            accel_noise_mps2: 0.3,
            observer_bandwidth_per_s: 6.0,
            observer_max_gap_s: 0.1,
            ground_contact_z_m: 0.1,
            estimate_position_error_m: 0.0,
            estimate_velocity_error_mps: 0.0,
            inner_loop_error_mps2: 1.0,
            inner_loop_steady_error_mps2: None,
            inner_loop_error_per_step: 0.0,
            inner_loop_settle_s: 1.0,
        }
    }
}

/// Physical plausibility bounds on the inputs; anything outside is rejected with its own reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct InputEnvelope {
    /// Largest plausible distance from the winch, m.
    pub max_range_m: f64,
    /// Largest plausible speed, m/s.
    pub max_speed_mps: f64,
    /// Largest plausible |roll|, |pitch|, rad.
    pub max_roll_pitch_rad: f64,
    /// Largest plausible |yaw| (unwrapped), rad.
    pub max_abs_yaw_rad: f64,
    /// Largest plausible angular rate, rad/s.
    pub max_rate_radps: f64,
    /// Largest plausible tether length paid out, m.
    pub max_tether_length_m: f64,
    /// Largest plausible tether tension, N.
    pub max_tension_n: f64,
    /// Largest plausible |payout speed| of the drum, m/s (a state that carries it).
    pub max_tether_rate_mps: f64,
    /// Largest accepted |u_i| of a nominal command, m/s².
    pub max_nominal_accel_mps2: f64,
    /// Largest accepted |winch torque| of a nominal command, N·m.
    pub max_winch_torque_nm: f64,
}

impl Default for InputEnvelope {
    fn default() -> Self {
        Self {
            max_range_m: 1000.0,
            max_speed_mps: 40.0,
            max_roll_pitch_rad: std::f64::consts::PI,
            max_abs_yaw_rad: 1.0e4,
            max_rate_radps: 35.0,
            max_tether_length_m: 1000.0,
            max_tension_n: 2000.0,
            max_tether_rate_mps: 20.0,
            max_nominal_accel_mps2: 100.0,
            max_winch_torque_nm: 50.0,
        }
    }
}

/// Solver bounds and weighting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct SolverParams {
    /// Interior-point iteration limit.
    pub max_iter: u32,
    /// Wall-time limit of one solve, µs.
    pub time_limit_us: u64,
    /// Weights W of ½‖u − u_nom‖²_W per axis (dimensionless, > 0).
    pub weights: [f64; 3],
    /// Use the exact closed-form path when no cone is active (cross-checked in tests).
    pub fast_path: bool,
}

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            max_iter: 50,
            time_limit_us: 2000,
            weights: [1.0, 1.0, 1.0],
            fast_path: true,
        }
    }
}

/// The tether's own limits (BARRIER.md, "The tether's tension"). For a winch Leash does not
/// command (the default) its torque passes through, and the tension row acts on the vehicle
/// alone; with `commands-winch` the winch's torque is a variable of the same QP, bounded by the
/// drum's torque and speed limits, and a slack floor may keep the tether taut (BARRIER.md, "A
/// drum Leash commands"). Without `working-load-n` the filter has no tension row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct TetherParams {
    /// The tether's working load T_max, N: the tension it may carry.
    pub working_load_n: Option<f64>,
    /// The tether's stiffness K_t, N/m: tension per metre of stretch.
    pub stiffness_npm: f64,
    /// The drum's torque limit, N·m. A tension above it over `drum-radius-m` back-drives the
    /// drum past its speed limit, so the row holds the tension under that too. Absent: the
    /// drum holds any tension.
    pub drum_torque_limit_nm: Option<f64>,
    /// The drum's radius, m.
    pub drum_radius_m: f64,
    /// Rate α of the tension barrier `ḣ ≥ −α·h`, 1/s.
    pub rate_per_s: f64,
    /// Leash commands the winch: the nominal torque is filtered with the vehicle's command in
    /// one QP. Needs `working-load-n`, `drum-torque-limit-nm`, `drum-speed-limit-mps`, and
    /// states that carry the drum's speed (`TETHER_RATE_VALID`).
    pub commands_winch: bool,
    /// The drum's payout speed limit, both ways, m/s (with `commands-winch`).
    pub drum_speed_limit_mps: Option<f64>,
    /// The drum's inertia I_w, kg·m² (with `commands-winch`).
    pub drum_inertia_kgm2: f64,
    /// The drum's viscous friction β, N·m·s/rad (with `commands-winch`).
    pub drum_friction_nmspr: f64,
    /// The largest error of the drum's speed reading, m/s (with `commands-winch`).
    pub drum_rate_error_mps: f64,
    /// Rate α of the drum's speed rows `ḣ ≥ −α·h`, 1/s (with `commands-winch`).
    pub drum_rate_per_s: f64,
    /// The slack floor T_min, N: while set, the tether is kept taut, at least this tension
    /// (with `commands-winch`: the drum takes the slack in). Absent: no floor.
    pub slack_floor_n: Option<f64>,
    /// Rate α of the drum's second-order barriers on the tension band (the working load's and
    /// the slack floor's), 1/s (with `commands-winch`): the band is a few centimetres of
    /// stretch, so α²·(its width) must exceed the margins on both sides (BARRIER.md).
    pub drum_tension_rate_per_s: f64,
    /// The speed a slack tether is taken in at, at most, m/s: far below the floor the barrier
    /// asks for this rate of the stretch, not for `α²·h`'s acceleration.
    pub slack_recovery_mps: f64,
    /// Weight of the drum's deviation from its nominal acceleration in the QP, against the
    /// vehicle's (dimensionless): small, so that the drum gives way before the vehicle does.
    pub drum_weight: f64,
}

impl Default for TetherParams {
    fn default() -> Self {
        Self {
            working_load_n: None,
            stiffness_npm: 1000.0,
            drum_torque_limit_nm: None,
            drum_radius_m: 0.05,
            rate_per_s: 5.0,
            commands_winch: false,
            drum_speed_limit_mps: None,
            drum_inertia_kgm2: 0.002,
            drum_friction_nmspr: 0.01,
            drum_rate_error_mps: 0.02,
            drum_rate_per_s: 20.0,
            slack_floor_n: None,
            drum_tension_rate_per_s: 40.0,
            slack_recovery_mps: 0.5,
            drum_weight: 0.01,
        }
    }
}

impl TetherParams {
    /// The tension the row keeps the tether under, N: the working load, or the drum's holding
    /// tension if that is lower; `None` without a working load.
    pub fn tension_limit_n(&self) -> Option<f64> {
        // A drum Leash commands holds its speed up to its limit against the friction too.
        let friction_nm = if self.commands_winch {
            self.drum_friction_nmspr * self.drum_speed_limit_mps.unwrap_or(0.0) / self.drum_radius_m
        } else {
            0.0
        };
        let hold = self
            .drum_torque_limit_nm
            .map_or(f64::INFINITY, |t| (t - friction_nm) / self.drum_radius_m);
        self.working_load_n.map(|w| w.min(hold))
    }
}

/// A sphere the vehicle must stay out of (an obstacle, a person, a mast).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct KeepOutZone {
    /// Centre, m.
    pub center_m: [f64; 3],
    /// Radius, m.
    pub radius_m: f64,
}

/// Everything a [`crate::SafetyFilter`] needs. `FilterConfig::default()` is the paper's vehicle.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct FilterConfig {
    /// Vehicle model.
    pub vehicle: VehicleParams,
    /// Input limits.
    pub limits: InputLimits,
    /// Barriers.
    pub barrier: BarrierParams,
    /// Declared disturbance bounds and the observer.
    pub robust: RobustParams,
    /// Input plausibility envelope.
    pub envelope: InputEnvelope,
    /// Solver.
    pub solver: SolverParams,
    /// Optional keep-out spheres, at most 32.
    pub keep_out: Vec<KeepOutZone>,
    /// The tether's own limits.
    pub tether: TetherParams,
}

fn check(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::range(
            key,
            value,
            format!("{lo} ..= {hi} {unit}"),
        ))
    }
}

/// `lo < value ≤ hi`, finite, or an error naming `key`.
pub fn check_open(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
    if value.is_finite() && value > lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::range(
            key,
            value,
            format!("{lo} < value ≤ {hi} {unit}"),
        ))
    }
}

/// Parses TOML `text` into `T` and checks it with `check`: what every configuration file of
/// Leash goes through (the filter's, the daemon's).
#[cfg(feature = "toml")]
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    check: impl FnOnce(&T) -> Result<(), ConfigError>,
) -> Result<T, ConfigError> {
    let cfg: T = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
    check(&cfg)?;
    Ok(cfg)
}

/// Reads the TOML file at `path` and parses and checks it as [`parse_toml`] does.
#[cfg(feature = "toml")]
pub fn read_toml<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    check: impl FnOnce(&T) -> Result<(), ConfigError>,
) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    parse_toml(&text, check)
}

impl FilterConfig {
    /// Checks every key against its range (the whole check, with the barrier's feasibility, is
    /// [`FilterConfig::validate`], in `validated`).
    pub fn check_fields(&self) -> Result<(), ConfigError> {
        let v = &self.vehicle;
        check_open("vehicle.mass-kg", v.mass_kg, 0.0, 1000.0, "kg")?;
        check("vehicle.gravity-mps2", v.gravity_mps2, 1.0, 30.0, "m/s²")?;
        for (i, d) in v.drag_coeff_nspm.iter().enumerate() {
            check(
                &format!("vehicle.drag-coeff-nspm[{i}]"),
                *d,
                0.0,
                100.0,
                "N·s/m",
            )?;
        }
        check(
            "vehicle.tether-density-kgpm",
            v.tether_density_kgpm,
            0.0,
            10.0,
            "kg/m",
        )?;
        check(
            "vehicle.tether-weight-fraction",
            v.tether_weight_fraction,
            0.0,
            1.0,
            "",
        )?;
        let l = &self.limits;
        check_open("limits.thrust-to-weight", l.thrust_to_weight, 1.0, 20.0, "")?;
        check(
            "limits.min-thrust-to-weight",
            l.min_thrust_to_weight,
            0.0,
            0.95,
            "",
        )?;
        check_open("limits.max-tilt-deg", l.max_tilt_deg, 0.0, 80.0, "deg")?;
        let b = &self.barrier;
        check_open("barrier.l-max-m", b.l_max_m, 0.5, 10_000.0, "m")?;
        check(
            "barrier.ground-z-min-m",
            b.ground_z_min_m,
            -100.0,
            b.l_max_m * 0.5,
            "m",
        )?;
        if let Some(v) = b.envelope_speed_mps {
            check_open("barrier.envelope-speed-mps", v, 0.0, 100.0, "m/s")?;
        }
        if let Some(a) = b.braking_accel_mps2 {
            check_open("barrier.braking-accel-mps2", a, 0.0, 100.0, "m/s²")?;
        }
        check_open(
            "barrier.recovery-rate-per-s",
            b.recovery_rate_per_s,
            0.0,
            100.0,
            "1/s",
        )?;
        check_open(
            "barrier.curve-smoothing-mps",
            b.curve_smoothing_mps,
            0.0,
            10.0,
            "m/s",
        )?;
        check_open("barrier.sample-period-s", b.sample_period_s, 0.0, 0.1, "s")?;
        check(
            "barrier.inner-loop-lag-s",
            b.inner_loop_lag_s,
            0.0,
            1.0,
            "s",
        )?;
        if let Some(measured) = b.identified_inner_loop_lag_s {
            check(
                "barrier.identified-inner-loop-lag-s",
                measured,
                0.0,
                1.0,
                "s",
            )?;
            if b.inner_loop_lag_s < measured {
                return Err(ConfigError::range(
                    "barrier.inner-loop-lag-s",
                    b.inner_loop_lag_s,
                    format!(
                        ">= {measured} s, the lag identified for this autopilot \
                         (barrier.identified-inner-loop-lag-s)"
                    ),
                ));
            }
        }
        check("barrier.state-delay-s", b.state_delay_s, 0.0, 1.0, "s")?;
        check(
            "barrier.extra-margin-m",
            b.extra_margin_m,
            0.0,
            b.l_max_m * 0.5,
            "m",
        )?;
        let r = &self.robust;
        check(
            "robust.max-disturbance-mps2",
            r.max_disturbance_mps2,
            0.0,
            50.0,
            "m/s²",
        )?;
        check(
            "robust.max-disturbance-rate-mps3",
            r.max_disturbance_rate_mps3,
            0.0,
            1000.0,
            "m/s³",
        )?;
        check("robust.tension-error-n", r.tension_error_n, 0.0, 1.0e4, "N")?;
        check("robust.mass-error", r.mass_error, 0.0, 0.5, "")?;
        check(
            "robust.velocity-noise-mps",
            r.velocity_noise_mps,
            0.0,
            5.0,
            "m/s",
        )?;
        check(
            "robust.accel-noise-mps2",
            r.accel_noise_mps2,
            0.0,
            50.0,
            "m/s²",
        )?;
        check_open(
            "robust.observer-bandwidth-per-s",
            r.observer_bandwidth_per_s,
            0.0,
            200.0,
            "1/s",
        )?;
        check_open(
            "robust.observer-max-gap-s",
            r.observer_max_gap_s,
            0.0,
            10.0,
            "s",
        )?;
        check(
            "robust.ground-contact-z-m",
            r.ground_contact_z_m,
            -100.0,
            b.ground_z_min_m,
            "m (at most barrier.ground-z-min-m)",
        )?;
        check(
            "robust.estimate-position-error-m",
            r.estimate_position_error_m,
            0.0,
            0.25 * b.l_max_m,
            "m (at most a quarter of barrier.l-max-m)",
        )?;
        check(
            "robust.estimate-velocity-error-mps",
            r.estimate_velocity_error_mps,
            0.0,
            2.0,
            "m/s",
        )?;
        check(
            "robust.inner-loop-error-mps2",
            r.inner_loop_error_mps2,
            0.0,
            50.0,
            "m/s²",
        )?;
        if let Some(steady) = r.inner_loop_steady_error_mps2 {
            check(
                "robust.inner-loop-steady-error-mps2",
                steady,
                0.0,
                r.inner_loop_error_mps2,
                "m/s² (at most robust.inner-loop-error-mps2)",
            )?;
        }
        check(
            "robust.inner-loop-error-per-step",
            r.inner_loop_error_per_step,
            0.0,
            10.0,
            "(m/s² of error per m/s² of command spread)",
        )?;
        check_open(
            "robust.inner-loop-settle-s",
            r.inner_loop_settle_s,
            0.0,
            10.0,
            "s",
        )?;
        let e = &self.envelope;
        check_open(
            "envelope.max-range-m",
            e.max_range_m,
            b.l_max_m,
            1.0e6,
            "m (above barrier.l-max-m)",
        )?;
        check_open(
            "envelope.max-speed-mps",
            e.max_speed_mps,
            0.0,
            1000.0,
            "m/s",
        )?;
        check_open(
            "envelope.max-roll-pitch-rad",
            e.max_roll_pitch_rad,
            0.0,
            10.0,
            "rad",
        )?;
        check_open(
            "envelope.max-abs-yaw-rad",
            e.max_abs_yaw_rad,
            0.0,
            1.0e9,
            "rad",
        )?;
        check_open(
            "envelope.max-rate-radps",
            e.max_rate_radps,
            0.0,
            1000.0,
            "rad/s",
        )?;
        check_open(
            "envelope.max-tether-length-m",
            e.max_tether_length_m,
            0.0,
            1.0e6,
            "m",
        )?;
        check_open("envelope.max-tension-n", e.max_tension_n, 0.0, 1.0e7, "N")?;
        check_open(
            "envelope.max-tether-rate-mps",
            e.max_tether_rate_mps,
            0.0,
            1.0e3,
            "m/s",
        )?;
        check_open(
            "envelope.max-nominal-accel-mps2",
            e.max_nominal_accel_mps2,
            0.0,
            1.0e4,
            "m/s²",
        )?;
        check_open(
            "envelope.max-winch-torque-nm",
            e.max_winch_torque_nm,
            0.0,
            1.0e6,
            "N·m",
        )?;
        let s = &self.solver;
        if !(5..=10_000).contains(&s.max_iter) {
            return Err(ConfigError::range(
                "solver.max-iter",
                s.max_iter,
                "5 ..= 10000",
            ));
        }
        if !(10..=1_000_000).contains(&s.time_limit_us) {
            return Err(ConfigError::range(
                "solver.time-limit-us",
                s.time_limit_us,
                "10 ..= 1000000 µs",
            ));
        }
        for (i, w) in s.weights.iter().enumerate() {
            check(&format!("solver.weights[{i}]"), *w, 1.0e-3, 1.0e3, "")?;
        }
        let t = &self.tether;
        if let Some(w) = t.working_load_n {
            check_open("tether.working-load-n", w, 0.0, 1.0e6, "N")?;
        }
        check_open("tether.stiffness-npm", t.stiffness_npm, 0.0, 1.0e8, "N/m")?;
        if let Some(tq) = t.drum_torque_limit_nm {
            check_open("tether.drum-torque-limit-nm", tq, 0.0, 1.0e5, "N·m")?;
        }
        check_open("tether.drum-radius-m", t.drum_radius_m, 0.0, 10.0, "m")?;
        check_open("tether.rate-per-s", t.rate_per_s, 0.0, 1.0e3, "1/s")?;
        check_open(
            "tether.drum-inertia-kgm2",
            t.drum_inertia_kgm2,
            0.0,
            1.0e3,
            "kg·m²",
        )?;
        check(
            "tether.drum-friction-nmspr",
            t.drum_friction_nmspr,
            0.0,
            1.0e3,
            "N·m·s/rad",
        )?;
        check(
            "tether.drum-rate-error-mps",
            t.drum_rate_error_mps,
            0.0,
            10.0,
            "m/s",
        )?;
        check_open(
            "tether.drum-rate-per-s",
            t.drum_rate_per_s,
            0.0,
            1.0e3,
            "1/s",
        )?;
        check_open(
            "tether.drum-tension-rate-per-s",
            t.drum_tension_rate_per_s,
            0.0,
            1.0e3,
            "1/s",
        )?;
        check_open(
            "tether.slack-recovery-mps",
            t.slack_recovery_mps,
            0.0,
            100.0,
            "m/s",
        )?;
        check("tether.drum-weight", t.drum_weight, 1.0e-4, 1.0e3, "")?;
        if let Some(v) = t.drum_speed_limit_mps {
            check_open("tether.drum-speed-limit-mps", v, 0.0, 100.0, "m/s")?;
            if v <= t.drum_rate_error_mps {
                return Err(ConfigError::range(
                    "tether.drum-speed-limit-mps",
                    v,
                    format!(
                        "more than tether.drum-rate-error-mps ({} m/s)",
                        t.drum_rate_error_mps
                    ),
                ));
            }
        }
        if t.commands_winch {
            let needs = [
                ("tether.working-load-n", t.working_load_n.is_some()),
                (
                    "tether.drum-torque-limit-nm",
                    t.drum_torque_limit_nm.is_some(),
                ),
                (
                    "tether.drum-speed-limit-mps",
                    t.drum_speed_limit_mps.is_some(),
                ),
            ];
            if let Some((key, _)) = needs.iter().find(|(_, set)| !set) {
                return Err(ConfigError::range(
                    "tether.commands-winch",
                    true,
                    format!(
                        "only with {key} set: the drum's rows need the working load and the \
                         drum's torque and speed limits"
                    ),
                ));
            }
        }
        if let Some(floor) = t.slack_floor_n {
            if !t.commands_winch {
                return Err(ConfigError::range(
                    "tether.slack-floor-n",
                    floor,
                    "only with tether.commands-winch = true: a vehicle alone cannot keep a \
                     tether taut against a drum that may hold or pay out",
                ));
            }
            let top = t.tension_limit_n().unwrap_or(f64::INFINITY);
            let band = 2.0 * self.robust.tension_error_n;
            if !(floor > 0.0 && floor + band < top) {
                return Err(ConfigError::range(
                    "tether.slack-floor-n",
                    floor,
                    format!(
                        "0 < value < {} N: below the tension limit by twice \
                         robust.tension-error-n",
                        top - band
                    ),
                ));
            }
        }
        if let Some(limit) = t.tension_limit_n() {
            if !self.barrier.predict_delay {
                return Err(ConfigError::range(
                    "tether.working-load-n",
                    limit,
                    "only with barrier.predict-delay = true: a stiff tether turns the worst \
                     motion over the inner loop's lag into more tension than a working load \
                     allows, so the tension row sees the state predicted over the delay",
                ));
            }
            if limit <= self.robust.tension_error_n {
                return Err(ConfigError::range(
                    "tether.working-load-n",
                    limit,
                    format!(
                        "more than robust.tension-error-n ({} N), with the drum's holding \
                         tension (drum-torque-limit-nm / drum-radius-m)",
                        self.robust.tension_error_n
                    ),
                ));
            }
        }
        if self.keep_out.len() > MAX_KEEP_OUT_ZONES {
            return Err(ConfigError::range(
                "keep-out",
                format!("{} zones", self.keep_out.len()),
                format!("at most {MAX_KEEP_OUT_ZONES} zones"),
            ));
        }
        for (i, z) in self.keep_out.iter().enumerate() {
            for (j, c) in z.center_m.iter().enumerate() {
                check(
                    &format!("keep-out[{i}].center-m[{j}]"),
                    *c,
                    -1.0e4,
                    1.0e4,
                    "m",
                )?;
            }
            check_open(
                &format!("keep-out[{i}].radius-m"),
                z.radius_m,
                0.0,
                1.0e4,
                "m",
            )?;
        }
        Ok(())
    }
}
