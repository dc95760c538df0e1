//! `SafetyFilter`: validation, barrier rows, the QP, and the fallback, with no I/O and no
//! allocation after construction.

use crate::barrier::{
    DrumModel, DrumTension, GroundBarrier, KeepOutBarrier, LinearRow, PullCap, Radial,
    SpeedBarrier, TensionBarrier, TetherBarrier, drift_accel, inward_speed_row,
    tangential_speed_row,
};
use crate::config::{ConfigError, FilterConfig, MAX_KEEP_OUT_ZONES, RobustParams};
use crate::dual::{DualAnswer, solve_dual};
use crate::exact::{solve_rows_only, solve_rows_with_cones};
use crate::gains::{BarrierGains, InputSet, Tube, tether_margin, thrust_factor_range};
use crate::observer::{DisturbanceObserver, ObserverStep};
use crate::predictor::{CommandHistory, Prediction, PredictionCheck, PredictionStats};
use crate::qp::{
    ClarabelQp, DRUM_ROWS, DrumVar, InputCones, MAX_LINEAR_ROWS, QpOutcome, QpProblem, ROW_GROUND,
    ROW_KEEP_OUT_0, ROW_MIN_THRUST, ROW_SPEED, ROW_TANGENT, ROW_TENSION, ROW_TETHER, drum_row,
};
use crate::validate::{check_nominal, check_state};
use crate::validated::Validated;
use leash_contract::{
    CommandStatus, FallbackReason, FilteredCommand, NominalCommand, VehicleState, command_flags,
};
use nalgebra::Vector3;
use std::time::Instant;

/// Above this speed the fallback brakes with the full guaranteed acceleration, m/s; below it the
/// braking is proportional, so that a vehicle at rest is held without chatter.
pub const FALLBACK_FULL_BRAKE_SPEED_MPS: f64 = 0.5;

/// What the filter did, in the library's own terms (mirrors [`CommandStatus`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterOutcome {
    /// The nominal command satisfied every constraint.
    Passthrough,
    /// The QP changed the command.
    Modified,
    /// No verified solution; the most-braking command was returned.
    Fallback(FallbackReason),
}

impl FilterOutcome {
    /// Decodes the outcome of a filtered command.
    pub fn of(cmd: &FilteredCommand) -> Self {
        match cmd.status() {
            Some(CommandStatus::Passthrough) => Self::Passthrough,
            Some(CommandStatus::Modified) => Self::Modified,
            _ => Self::Fallback(cmd.reason().unwrap_or(FallbackReason::SolverFailure)),
        }
    }
}

/// Of each new command interval, this share enters the smoothed peak of the command period.
const PERIOD_DECAY: f64 = 0.01;
/// A measured state age this far over the declared one (on top of 5 %) is flagged: below it lie
/// the microseconds between a client's state and command publications, s.
const DELAY_FLAG_SLACK_S: f64 = 1e-4;

/// The CBF-QP tether safety filter of one vehicle, with its disturbance observer.
#[derive(Debug)]
pub struct SafetyFilter {
    config: FilterConfig,
    gains: BarrierGains,
    tether: TetherBarrier,
    ground: GroundBarrier,
    speed: SpeedBarrier,
    /// The tether's tension, with `tether.working-load-n`.
    tension: Option<TensionBarrier>,
    keep_out: [Option<KeepOutBarrier>; MAX_KEEP_OUT_ZONES],
    n_linear: usize,
    cones: InputCones,
    input_set: InputSet,
    weights: Vector3<f64>,
    qp: ClarabelQp,
    /// The rows of the dual path's last certificate of infeasibility, if the last solve ended
    /// with one.
    conflict: Option<u64>,
    observer: DisturbanceObserver,
    /// κ = m_model/m_plant at the ends of the declared mass error.
    thrust_factor: (f64, f64),
    /// Declared additive bound plus the tension error over the mass, m/s².
    additive_bound_mps2: f64,
    last_nominal_stamp_ns: Option<u64>,
    period_peak_s: f64,
    /// The state's age when its command was stamped (nominal stamp − state stamp), as a peak
    /// that decays like the period's, s.
    delay_peak_s: f64,
    margin_m: f64,
    /// The margin of a tick without a prediction, m (equal to `margin_m` without
    /// `barrier.predict-delay`), and its sphere.
    lag_margin_m: f64,
    tether_lag: TetherBarrier,
    /// The commands sent, for the prediction over the delay.
    history: CommandHistory,
    /// Ticks whose rows saw the predicted state, and ticks that could not (the history did
    /// not reach back over the delay), with `barrier.predict-delay`.
    predicted_ticks: u64,
    unpredicted_ticks: u64,
    /// The prediction checked against the states that come.
    check: PredictionCheck,
    /// The velocity carried forward from the last usable state while states are stale.
    carried: Option<Carried>,
    /// The paid-out length's rate, for the tension row's assumption of a drum that never
    /// reels in under tension.
    drum: DrumWatch,
    /// The drum's rows, with `tether.commands-winch`.
    winch: Option<WinchRows>,
}

/// The rows of a drum Leash commands (BARRIER.md, "A drum Leash commands").
#[derive(Debug, Clone, Copy, PartialEq)]
struct WinchRows {
    model: DrumModel,
    /// The tension band the drum holds.
    band: DrumTension,
    /// The lowest the band's top goes where it is capped by its pull on the vehicle, m: the
    /// slack floor plus the band its rows need ([`WinchRows::band_room_m`]), 0 without a floor.
    lowest_top_m: f64,
    /// Index of the first drum row.
    row0: usize,
    /// Weight of the drum's deviation.
    weight: f64,
    /// How far the drum's true acceleration may be from the commanded, m/s².
    accel_error_mps2: f64,
    /// The speed reading's error, m/s.
    rate_error_mps: f64,
}

impl WinchRows {
    /// How far the stretch's acceleration may be from what the drum's rows see, m/s², with
    /// the observer's error bound `observer_error`: the vehicle's radial acceleration (that
    /// bound and the inner loop's error) and the drum's own.
    fn offset_mps2(&self, observer_error: f64, robust: &RobustParams) -> f64 {
        observer_error + robust.inner_loop_error_mps2 + self.accel_error_mps2
    }

    /// The speed the drum sustains either way while its band's rows follow the vehicle, m/s,
    /// with the stretch's acceleration off by up to `offset`: its limit less the reading's
    /// error and what its speed rows keep back for the offset (`ℓ̈ ≤ α·(v_max − ℓ̇ − ε)`, so
    /// following an acceleration off by that needs that much over α of speed in hand).
    fn sustained_mps(&self, offset: f64) -> f64 {
        (self.model.speed_limit_mps - self.rate_error_mps - offset / self.model.rate_per_s).max(0.0)
    }

    /// The band a slack floor needs above it, m: the room both of its ends take at rest. The
    /// stretch is known within twice the tension reading's error over the stiffness; each
    /// end's row keeps the steady offset of the stretch's acceleration ([`Self::offset_mps2`]
    /// with the observer's steady error) and twice the band's rate times the rate's error
    /// (BARRIER.md, "The pull on the vehicle"): `2·ε_T/K + (2·ε_a + 4·α·ε_ė)/α²`.
    fn band_room_m(&self, config: &FilterConfig, gains: &BarrierGains) -> f64 {
        let (t, r) = (&config.tether, &config.robust);
        let offset = self.offset_mps2(gains.observer_error_mps2, r);
        let rate_error =
            r.estimate_velocity_error_mps + r.velocity_noise_mps + t.drum_rate_error_mps;
        let a = t.drum_tension_rate_per_s;
        2.0 * r.tension_error_n / t.stiffness_npm + (2.0 * offset + 4.0 * a * rate_error) / (a * a)
    }
}

/// What a soft row's loosening costs against the vehicle's deviation from its nominal
/// ([`SafetyFilter::soft_row`]): a loosening of 0.1 m/s² as much as a deviation of 1 m/s².
/// Made far larger, the answer runs to the end of the sliver the least loosening leaves:
/// beside the winch the tension row's normal is nearly vertical, and its last thousandth
/// sideways moved the answer 16 m/s² horizontally between ticks.
const SOFT_ROW_WEIGHT: f64 = 100.0;

/// The drum's reel-in speed, measured from the paid-out length over windows of at least
/// [`DrumWatch::WINDOW_NS`] (a single tick's difference is mostly the length sensor's noise).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DrumWatch {
    /// Where the current window started: (stamp, length).
    anchor: Option<(u64, f64)>,
    /// The last window's reel-in speed, m/s (0 while paying out or holding).
    reel_in_mps: f64,
}

impl DrumWatch {
    /// The shortest window the rate is measured over, ns.
    pub const WINDOW_NS: u64 = 50_000_000;
    /// Reel-in speeds up to this are read as holding, m/s: a braked drum's give, and the
    /// length sensor's noise over a window.
    pub const TOLERANCE_MPS: f64 = 0.05;

    /// Takes the paid-out length of a state stamped `stamp_ns`; a stamp that goes back starts
    /// over.
    pub fn observe(&mut self, stamp_ns: u64, length_m: f64) {
        match self.anchor {
            Some((t0, l0)) if stamp_ns >= t0 => {
                let dt_ns = stamp_ns - t0;
                if dt_ns >= Self::WINDOW_NS {
                    let rate = (length_m - l0) / (dt_ns as f64 * 1e-9);
                    self.reel_in_mps = (-rate).max(0.0);
                    self.anchor = Some((stamp_ns, length_m));
                }
            }
            _ => {
                self.anchor = Some((stamp_ns, length_m));
                self.reel_in_mps = 0.0;
            }
        }
    }

    /// The last window's reel-in speed, m/s.
    pub fn reel_in_mps(&self) -> f64 {
        self.reel_in_mps
    }

    /// The drum reeled in faster than [`Self::TOLERANCE_MPS`] over the last window.
    pub fn reeling_in(&self) -> bool {
        self.reel_in_mps > Self::TOLERANCE_MPS
    }
}

/// Dead reckoning of the velocity through stale ticks: the last usable state's velocity, then
/// what each stale fallback's brake was expected to do to it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Carried {
    /// `stamp_ns` of the state it started from.
    from_state_ns: u64,
    /// When `v` holds, ns.
    at_ns: u64,
    /// The carried velocity, m/s.
    v: Vector3<f64>,
    /// The net acceleration the last stale fallback asked for (its brake), m/s².
    net: Vector3<f64>,
}

/// Longest a velocity is carried forward from its state, s; past it the stale fallback holds
/// (`u = −f − d̂`) as without a velocity.
pub const CARRY_LIMIT_S: f64 = 5.0;

/// The position and velocity each row of one tick sees (the state, or its prediction).
#[derive(Debug, Clone, Copy)]
struct Views {
    tether: (Vector3<f64>, Vector3<f64>),
    ground: (Vector3<f64>, Vector3<f64>),
    /// The velocity the views move at, which the speed row sees: the state's, or the
    /// prediction's (the tube's pushes are constant, so its worst points move with its centre).
    motion: Vector3<f64>,
    /// How far the tether view is pushed outward from the prediction, m (0 without one).
    push_m: f64,
    /// The prediction's horizon, s (0 without one).
    horizon_s: f64,
    predicted: bool,
}

/// What the robust layer found while building one tick's rows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobustInfo {
    /// The estimate was beyond what the declared bounds allow on some barrier row.
    pub bound_exceeded: bool,
    /// The observer error bound the rows were tightened by, m/s².
    pub observer_error_mps2: f64,
    /// Flags of the drum's rows (a row on the drum that gave way to its limits).
    pub drum_flags: u16,
}

impl SafetyFilter {
    /// Validates `config` and builds the solver workspace. All allocation happens here.
    pub fn new(config: FilterConfig) -> Result<Self, ConfigError> {
        Self::from_validated(Validated::new(config)?)
    }

    /// Builds the solver workspace for a configuration validated before, with the gains
    /// derived then: a fresh filter (its own observer, history and Clarabel workspace) without
    /// deriving the gains again (about 7 ms), for a caller that builds many from one
    /// configuration.
    pub fn from_validated(validated: Validated) -> Result<Self, ConfigError> {
        let (config, gains) = validated.into_parts();
        let g = config.vehicle.gravity_mps2;
        let cones = InputCones {
            gravity_mps2: g,
            thrust_max_mps2: config.limits.thrust_to_weight * g,
            tan_tilt: config.limits.max_tilt_deg.to_radians().tan(),
        };
        let mut keep_out = [None; MAX_KEEP_OUT_ZONES];
        for (slot, zone) in keep_out.iter_mut().zip(&config.keep_out) {
            *slot = Some(KeepOutBarrier::new(
                Vector3::from(zone.center_m),
                zone.radius_m + gains.lag_margin_m,
                gains.braking_accel_mps2,
                gains.curve_smoothing_mps,
                gains.recovery_rate_per_s,
            ));
        }
        let t = &config.tether;
        let winch = t.commands_winch.then(|| {
            let model = DrumModel {
                radius_m: t.drum_radius_m,
                inertia_kgm2: t.drum_inertia_kgm2,
                friction_nmspr: t.drum_friction_nmspr,
                torque_limit_nm: t.drum_torque_limit_nm.unwrap_or(0.0),
                speed_limit_mps: t.drum_speed_limit_mps.unwrap_or(0.0),
                rate_per_s: t.drum_rate_per_s,
            };
            let mut rows = WinchRows {
                model,
                band: DrumTension {
                    top_m: t.tension_limit_n().unwrap_or(f64::INFINITY) / t.stiffness_npm,
                    floor_m: t.slack_floor_n.map(|floor| floor / t.stiffness_npm),
                    rate_per_s: t.drum_tension_rate_per_s,
                    recovery_mps: t.slack_recovery_mps,
                },
                lowest_top_m: 0.0,
                row0: ROW_KEEP_OUT_0 + config.keep_out.len(),
                weight: t.drum_weight,
                accel_error_mps2: model.accel_error_mps2(config.robust.tension_error_n),
                rate_error_mps: t.drum_rate_error_mps,
            };
            if let Some(floor) = t.slack_floor_n {
                rows.lowest_top_m = floor / t.stiffness_npm + rows.band_room_m(&config, &gains);
            }
            rows
        });
        let n_linear =
            ROW_KEEP_OUT_0 + config.keep_out.len() + if winch.is_some() { DRUM_ROWS } else { 0 };
        let weights = Vector3::from(config.solver.weights);
        let observer = DisturbanceObserver::new(
            &config.robust,
            config.barrier.inner_loop_lag_s,
            gains.observer_initial_error_mps2,
        );
        let qp = ClarabelQp::new(
            n_linear,
            &weights,
            &cones,
            config.solver.max_iter,
            config.solver.time_limit_us as f64 * 1e-6,
            winch.map(|w| (w.row0, w.weight)),
        )
        .map_err(|e| ConfigError::Parse(format!("solver setup failed: {e}")))?;
        let b = &config.barrier;
        Ok(Self {
            tether: TetherBarrier::new(
                gains.l_eff_m,
                gains.braking_accel_mps2,
                gains.curve_smoothing_mps,
                gains.recovery_rate_per_s,
            ),
            tether_lag: TetherBarrier::new(
                b.l_max_m - gains.unpredicted_margin_m,
                gains.braking_accel_mps2,
                gains.curve_smoothing_mps,
                gains.recovery_rate_per_s,
            ),
            lag_margin_m: gains.unpredicted_margin_m,
            history: CommandHistory::new(),
            predicted_ticks: 0,
            unpredicted_ticks: 0,
            check: PredictionCheck::default(),
            ground: GroundBarrier::new(
                b.ground_z_min_m,
                gains.braking_accel_mps2,
                gains.curve_smoothing_mps,
                gains.recovery_rate_per_s,
            ),
            speed: SpeedBarrier {
                v_max_mps: gains.envelope_speed_mps,
                rate_per_s: gains.speed_rate_per_s,
            },
            tension: config
                .tether
                .tension_limit_n()
                .map(|limit_n| TensionBarrier {
                    limit_n,
                    stiffness_npm: config.tether.stiffness_npm,
                    mass_kg: config.vehicle.mass_kg * (1.0 + config.robust.mass_error),
                    braking_mps2: gains.braking_accel_mps2,
                    rate_per_s: config.tether.rate_per_s,
                }),
            input_set: InputSet::of(&config),
            thrust_factor: thrust_factor_range(config.robust.mass_error),
            additive_bound_mps2: config.robust.max_disturbance_mps2
                + config.robust.tension_error_n / config.vehicle.mass_kg,
            last_nominal_stamp_ns: None,
            period_peak_s: 0.0,
            delay_peak_s: 0.0,
            margin_m: gains.margin_m,
            carried: None,
            drum: DrumWatch::default(),
            winch,
            observer,
            config,
            gains,
            keep_out,
            n_linear,
            cones,
            weights,
            qp,
            conflict: None,
        })
    }

    /// The validated configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// Gains, margin and envelope derived from the configuration.
    pub fn gains(&self) -> &BarrierGains {
        &self.gains
    }

    /// The disturbance observer.
    pub fn observer(&self) -> &DisturbanceObserver {
        &self.observer
    }

    /// The command period measured from the nominal commands' stamps (a peak that decays by
    /// 1 % per command), s; 0 before two commands.
    pub fn measured_period_s(&self) -> f64 {
        self.period_peak_s
    }

    /// The state's age measured as each command's stamp less its state's (a peak that decays
    /// by 1 % per command), s.
    pub fn measured_state_delay_s(&self) -> f64 {
        self.delay_peak_s
    }

    /// With `barrier.predict-delay`: the ticks predicted and not, and the prediction checked
    /// against the states that came, since construction; `None` without it.
    pub fn prediction_stats(&self) -> Option<PredictionStats> {
        self.config
            .barrier
            .predict_delay
            .then_some(PredictionStats {
                predicted: self.predicted_ticks,
                unpredicted: self.unpredicted_ticks,
                checks: self.check.checks,
                exceeded: self.check.exceeded,
                peak_error_mps2: self.check.peak_mps2,
            })
    }

    /// The sampling and lag margin in force, m: at the configured period, or wider when the
    /// measured period is longer.
    pub fn margin_m(&self) -> f64 {
        self.margin_m
    }

    /// The input set (thrust ball, tilt cone, minimum thrust).
    pub fn input_set(&self) -> &InputSet {
        &self.input_set
    }

    /// The thrust and tilt cones.
    pub fn cones(&self) -> &InputCones {
        &self.cones
    }

    /// QP weights.
    pub fn weights(&self) -> Vector3<f64> {
        self.weights
    }

    /// The tether barrier the filter enforces.
    pub fn tether_barrier(&self) -> &TetherBarrier {
        &self.tether
    }

    /// The ground barrier the filter enforces.
    pub fn ground_barrier(&self) -> &GroundBarrier {
        &self.ground
    }

    /// The drift the filter knows at `state`: tension, tether weight, linear drag.
    pub fn drift(&self, state: &VehicleState) -> Vector3<f64> {
        drift_accel(
            &Vector3::from(state.position_m),
            &Vector3::from(state.velocity_mps),
            state.tether_tension_n,
            state.tether_length_m,
            &self.config.vehicle,
        )
    }

    /// Builds the QP of a validated state and nominal command with the observer as it stands
    /// (it does not advance the observer).
    pub fn problem(&self, state: &VehicleState, nominal: &NominalCommand) -> QpProblem {
        let drift = self.drift(state);
        let views = self.views(state, nominal.stamp_ns, &drift);
        self.problem_with_info(state, &views, &drift, nominal).0
    }

    /// The states each row sees: the state itself, or with `barrier.predict-delay` the state
    /// predicted over the delay (from `state`'s stamp to the command's `stamp_ns` plus the
    /// inner-loop lag, the lag read as a dead time), pushed by the observer's error bound and
    /// `robust.inner-loop-error-mps2` outward for the tether row and downward for the ground
    /// row.
    fn views(&self, state: &VehicleState, stamp_ns: u64, drift: &Vector3<f64>) -> Views {
        let p = Vector3::from(state.position_m);
        let v = Vector3::from(state.velocity_mps);
        let now = Views {
            tether: (p, v),
            ground: (p, v),
            motion: v,
            push_m: 0.0,
            horizon_s: 0.0,
            predicted: false,
        };
        let b = &self.config.barrier;
        if !b.predict_delay {
            return now;
        }
        // The state's age when its command was stamped: as measured, where the stamps allow.
        let age_ns = stamp_ns
            .checked_sub(state.stamp_ns)
            .filter(|&a| a as f64 * 1e-9 <= self.config.robust.observer_max_gap_s)
            .unwrap_or((b.state_delay_s * 1e9) as u64);
        let lag_ns = (b.inner_loop_lag_s * 1e9).round() as u64;
        let extra = drift + self.observer.estimate();
        let Some(pr) = self.history.predict(
            &p,
            &v,
            state.stamp_ns,
            state.stamp_ns.saturating_add(age_ns).saturating_add(lag_ns),
            b.inner_loop_lag_s,
            &extra,
        ) else {
            return now;
        };
        if !(pr.p.iter().chain(pr.v.iter()).all(|x| x.is_finite())) {
            return now;
        }
        // The inner loop's error, from how far the commands it is still answering spread.
        let r = &self.config.robust;
        let settle_ns = (r.inner_loop_settle_s * 1e9) as u64;
        // Only a steady error makes the error depend on the spread, and only up to its cap.
        let spread = r.inner_loop_spread_cap().and_then(|cap| {
            self.history
                .spread_up_to(state.stamp_ns.saturating_sub(settle_ns), stamp_ns, cap)
        });
        let w = self.observer.error_bound() + r.inner_loop_error_at(spread);
        let out = if pr.p.norm() > 1e-9 {
            pr.p.normalize()
        } else {
            Vector3::zeros()
        };
        let at = |q: Prediction| (q.p, q.v);
        Views {
            tether: at(pr.pushed(&(out * w))),
            ground: at(pr.pushed(&(-Vector3::z() * w))),
            motion: pr.v,
            push_m: Tube::of(w, pr.horizon_s).push_m * out.norm(),
            horizon_s: pr.horizon_s,
            predicted: true,
        }
    }

    /// The tether barrier of a tick: the sphere around the predicted state, or the full lag
    /// margin's (the same sphere without `barrier.predict-delay`).
    fn tether_for(&self, views: &Views) -> &TetherBarrier {
        if views.predicted {
            &self.tether
        } else {
            &self.tether_lag
        }
    }

    fn problem_with_info(
        &self,
        state: &VehicleState,
        views: &Views,
        drift: &Vector3<f64>,
        nominal: &NominalCommand,
    ) -> (QpProblem, RobustInfo) {
        let p = Vector3::from(state.position_m);
        let v = Vector3::from(state.velocity_mps);
        let mut rows = [LinearRow::SLACK; MAX_LINEAR_ROWS];
        let (pt, vt) = views.tether;
        let (pg, vg) = views.ground;
        rows[ROW_TETHER] =
            self.tether_for(views)
                .row_of_tube(&pt, &vt, &views.motion, views.push_m, drift);
        rows[ROW_GROUND] = self.ground.row_of_tube(&pg, &vg, &views.motion, drift);
        rows[ROW_SPEED] = self.speed.row(&views.motion, drift);
        let mut winch = [0.0; MAX_LINEAR_ROWS];
        let mut drum_flags = 0;
        let drum = self.winch.as_ref().map(|w| {
            let (drum, flags) =
                self.drum_rows(w, state, views, drift, nominal, &mut rows, &mut winch);
            drum_flags = flags;
            drum
        });
        if let Some(row) = self.tension_row(state, views, drift) {
            rows[ROW_TENSION] = row;
            // The vehicle keeps its tangential speed within what the row's braking leaves (the
            // row's own `‖v⊥‖²/r`), slack or taut, the drum Leash's or not: a tangential speed
            // near the winch turns into radial speed before the row binds, and on a taut, held
            // tether the row asks for more than the authority to turn it.
            rows[ROW_TANGENT] = tangential_speed_row(
                &pt,
                &vt,
                self.tangent_budget_mps2(),
                self.gains.speed_rate_per_s,
                drift,
            );
        }
        for (i, zone) in self.keep_out.iter().flatten().enumerate() {
            rows[ROW_KEEP_OUT_0 + i] = zone.row(&p, &v, drift);
        }
        let mut info = RobustInfo {
            observer_error_mps2: self.observer.error_bound(),
            ..RobustInfo::default()
        };
        for row in rows[..self.n_linear]
            .iter_mut()
            .enumerate()
            .filter(|(i, _)| *i != ROW_MIN_THRUST)
            .map(|(_, r)| r)
        {
            self.robustify(row, info.observer_error_mps2);
        }
        // The tension row assumes a drum that never reels in under tension (BARRIER.md, "The
        // tether's tension"): a taut tether (a reading above its error) reeling in is beyond it.
        // A drum Leash commands reels in only as its own rows allow.
        let reeling_in_taut = self.tension.is_some()
            && self.winch.is_none()
            && self.drum.reeling_in()
            && state.tether_tension_n > self.config.robust.tension_error_n;
        info.bound_exceeded =
            self.estimate_beyond_bounds(info.observer_error_mps2) || reeling_in_taut;
        info.drum_flags = drum_flags;
        let g = self.config.vehicle.gravity_mps2;
        rows[ROW_MIN_THRUST] = LinearRow {
            normal: -Vector3::z(),
            bound: g * (1.0 - self.config.limits.min_thrust_to_weight),
        };
        (
            QpProblem {
                nominal: Vector3::from(nominal.accel_mps2),
                rows,
                n_linear: self.n_linear,
                winch,
                drum,
            },
            info,
        )
    }

    /// An upper bound of the tether's stretch `‖p‖ − ℓ` at `state`, m: from the tension
    /// reading (within `robust.tension-error-n`, it bounds the stretch of a taut tether, and a
    /// slack one's is negative) and from the position and the paid-out length (within
    /// `robust.estimate-position-error-m`), whichever is lower.
    pub fn stretch_upper_m(&self, state: &VehicleState) -> f64 {
        let r = &self.config.robust;
        let from_tension = (state.tether_tension_n.max(0.0) + r.tension_error_n)
            / self.config.tether.stiffness_npm;
        let from_length = Vector3::from(state.position_m).norm() - state.tether_length_m
            + r.estimate_position_error_m;
        from_tension.min(from_length)
    }

    /// A lower bound of the tether's stretch `‖p‖ − ℓ` at `state`, m: from the position and
    /// the paid-out length (within `robust.estimate-position-error-m`), and, where the reading
    /// shows a taut tether (above `robust.tension-error-n`), from the tension too.
    pub fn stretch_lower_m(&self, state: &VehicleState) -> f64 {
        let r = &self.config.robust;
        let from_length = Vector3::from(state.position_m).norm()
            - state.tether_length_m
            - r.estimate_position_error_m;
        let reading = state.tether_tension_n;
        if reading > r.tension_error_n {
            from_length.max((reading - r.tension_error_n) / self.config.tether.stiffness_npm)
        } else {
            from_length
        }
    }

    /// The centripetal budget `a_c` of the tangential row beside a strained tether, m/s²:
    /// half the authority the tension row's braking leaves, `(A − a_b)/2` (BARRIER.md, "The
    /// tangential row").
    pub fn tangent_budget_mps2(&self) -> f64 {
        0.5 * (self.gains.authority_mps2 - self.gains.braking_accel_mps2).max(0.0)
    }

    /// With a drum Leash commands and a slack floor, the lowest its band's top goes where the
    /// top is capped by its pull on the vehicle, N: the floor and the band its rows need.
    pub fn lowest_band_top_n(&self) -> Option<f64> {
        let w = self.winch.as_ref()?;
        w.band.floor_m?;
        Some(w.lowest_top_m * self.config.tether.stiffness_npm)
    }

    /// The tension row before the robust layer, with `tether.working-load-n`: on the vehicle,
    /// the drum held, or for a drum Leash commands, paying out at the speed it can sustain.
    fn tension_row(
        &self,
        state: &VehicleState,
        views: &Views,
        drift: &Vector3<f64>,
    ) -> Option<LinearRow> {
        let tension = self.tension.as_ref()?;
        let p = Vector3::from(state.position_m);
        let (pt, vt) = views.tether;
        let Some(w) = &self.winch else {
            // The stretch at the tether's view (the prediction, pushed outward): what the
            // state says now plus the view's way out, the drum held over the delay.
            let stretch = self.stretch_upper_m(state) + (pt.norm() - p.norm());
            return Some(tension.row(&pt, &vt, stretch, drift));
        };
        // A drum Leash commands holds the stretch under the band's top itself (its own rows)
        // while the vehicle does not outrun the drum: the row keeps the predicted radial speed
        // within the speed the drum sustains, braking on the stretch as it is now plus what
        // the view's way out over the delay gains on the drum at that speed.
        let sustained = self.drum_sustained_mps(w);
        let gained = (pt.norm() - p.norm() - sustained * views.horizon_s).max(0.0);
        let stretch = self.stretch_upper_m(state) + gained;
        Some(tension.row_on_drum(&pt, &vt, stretch, sustained, drift))
    }

    /// The rows of a drum Leash commands, written into `rows` and `winch` (BARRIER.md, "A drum
    /// Leash commands"), and the drum's variable: its target acceleration (the nominal
    /// torque's, or a slack tether's recovery) and the interval its rows allow; with the flags
    /// of the rows on the drum that gave way. The rows on
    /// the drum alone are resolved here, in priority: the torque (what the motor can do), the
    /// speed limits, the band's top, the slack floor. A row that leaves no acceleration with
    /// those before it gives way to the nearest they allow (speed: `SPEED_RELAXED`, dropped;
    /// top: `TENSION_RELAXED`, the fastest payout; floor: `SLACK_DROPPED`, the fastest reel-in
    /// left); the vehicle's own tension row still holds the working load.
    #[allow(clippy::too_many_arguments)]
    fn drum_rows(
        &self,
        w: &WinchRows,
        state: &VehicleState,
        views: &Views,
        drift: &Vector3<f64>,
        nominal: &NominalCommand,
        rows: &mut [LinearRow; MAX_LINEAR_ROWS],
        winch: &mut [f64; MAX_LINEAR_ROWS],
    ) -> (DrumVar, u16) {
        let (tension, rate) = drum_reading(state);
        let p = Vector3::from(state.position_m);
        let v = Vector3::from(state.velocity_mps);
        // Within ROW_SCALE_FLOOR_M of the winch there is no radial frame: the band's rows see
        // no radial motion there.
        let q = Radial::of(&p, &v).unwrap_or(Radial {
            t: Vector3::zeros(),
            r: 1.0,
            rdot: 0.0,
            v_perp2: 0.0,
        });
        let rdot = q.rdot;
        // The vehicle's radial acceleration now, as its inner loop realises the commands sent,
        // and how far it may be off; the drum's own error beside it.
        let accel = self.observer.applied() + drift + self.observer.estimate();
        let radial = q.t.dot(&accel) + q.v_perp2 / q.r;
        let off = self.drum_offset_mps2(w);
        let rb = &self.config.robust;
        let rate_err = rb.estimate_velocity_error_mps + rb.velocity_noise_mps + w.rate_error_mps;
        let edot = rdot - rate;
        // The band's top, capped where its pull down the tether would pass what the ground row
        // is proven to absorb; it moves with the vehicle there.
        let band_top = w.band.pull_top(
            &p,
            &v,
            &accel,
            &PullCap {
                pull_m: self.gains.envelope_tension_n / self.config.tether.stiffness_npm,
                lowest_m: w.lowest_top_m,
                position_error_m: rb.estimate_position_error_m,
                velocity_error_mps: rb.estimate_velocity_error_mps + rb.velocity_noise_mps,
                accel_error_mps2: off,
            },
        );
        let band = DrumTension {
            top_m: band_top.stretch_m,
            ..w.band
        };
        let [out, inn, hi, lo] = w
            .model
            .rows(tension, rate, w.rate_error_mps, w.accel_error_mps2);
        let mut flags = 0;
        // (coefficient, bound) of `c·a_w ≤ b` as an interval.
        let mut interval = (-lo.1, hi.1);
        let meet = |c: f64, b: f64, interval: &mut (f64, f64)| -> bool {
            let (mut a0, mut a1) = *interval;
            if c > 0.0 {
                a1 = a1.min(b / c);
            } else {
                a0 = a0.max(b / c);
            }
            let ok = a0 <= a1;
            if ok {
                *interval = (a0, a1);
            }
            ok
        };
        let mut put = |k: usize, (c, b): (f64, f64), rows: &mut [LinearRow; MAX_LINEAR_ROWS]| {
            rows[w.row0 + k] = LinearRow {
                normal: Vector3::zeros(),
                bound: b,
            };
            winch[w.row0 + k] = c;
        };
        put(drum_row::TORQUE_HI, hi, rows);
        put(drum_row::TORQUE_LO, lo, rows);
        let speed_ok = meet(out.0, out.1, &mut interval) & meet(inn.0, inn.1, &mut interval);
        if speed_ok {
            put(drum_row::PAYOUT_OUT, out, rows);
            put(drum_row::PAYOUT_IN, inn, rows);
        } else {
            // Only the torque is left: back to its interval.
            interval = (-lo.1, hi.1);
            flags |= command_flags::SPEED_RELAXED;
        }
        let stretch_upper = self.stretch_upper_m(state);
        // On the vehicle: no faster outward than the drum, at its fastest, can follow within
        // the band's top. Measured from the radial acceleration it realises: the inner loop's
        // and the drum's error off (the robust layer takes the observer's).
        if q.r > 0.0 && q.t != Vector3::zeros() {
            let most = band.follow_radial_max_mps2(
                stretch_upper,
                edot + rate_err - band_top.rate_mps,
                interval.1 + band_top.accel_mps2,
                self.config.tether.rate_per_s,
            );
            rows[w.row0 + drum_row::FOLLOW] = LinearRow {
                normal: q.t,
                bound: most
                    - q.t.dot(drift)
                    - q.v_perp2 / q.r
                    - rb.inner_loop_error_mps2
                    - w.accel_error_mps2,
            };
        }
        let top = band.min_accel_mps2(
            stretch_upper,
            edot + rate_err - band_top.rate_mps,
            radial + off - band_top.accel_mps2,
        );
        if meet(-1.0, -top, &mut interval) {
            put(drum_row::TENSION, (-1.0, -top), rows);
        } else {
            // Out of the drum's reach: it pays out as fast as its limits allow.
            put(drum_row::TENSION, (-1.0, -interval.1), rows);
            interval.0 = interval.1;
            flags |= command_flags::TENSION_RELAXED;
        }
        let mut target = w.model.accel_mps2(nominal.winch_torque_nm, tension, rate);
        if let Some(floor) = w.band.floor_m {
            let stretch = self.stretch_lower_m(state);
            match w
                .band
                .max_accel_mps2(stretch, edot - rate_err, radial - off)
            {
                Some(most) if meet(1.0, most, &mut interval) => {
                    put(drum_row::SLACK, (1.0, most), rows);
                }
                // Out of the drum's reach: it reels in as fast as its limits (and the top
                // row before it) allow.
                Some(_) => {
                    put(drum_row::SLACK, (1.0, interval.0), rows);
                    interval.1 = interval.0;
                    flags |= command_flags::SLACK_DROPPED;
                }
                // Slack: the drum's target is to take it in, as near as the rows allow.
                None => {
                    let min_closing = off / w.band.rate_per_s + rate_err;
                    if let Some(rec) =
                        w.band
                            .recovery_accel_mps2(stretch, radial, edot - rate_err, min_closing)
                    {
                        target = target.min(rec);
                    }
                }
            }
            // The vehicle no faster inward than the drum reels in, once the tether is taut.
            if stretch >= floor {
                let (pv, vv) = views.ground;
                rows[w.row0 + drum_row::INWARD] = inward_speed_row(
                    &pv,
                    &vv,
                    self.drum_sustained_mps(w),
                    self.gains.speed_rate_per_s,
                    drift,
                );
            }
        }
        let drum = DrumVar {
            row0: w.row0,
            nominal_mps2: target,
            weight: w.weight,
            interval_mps2: interval,
        };
        (drum, flags)
    }

    /// How far the stretch's acceleration may be from what the drum's rows see, m/s²
    /// ([`WinchRows::offset_mps2`] with the observer's current error bound).
    fn drum_offset_mps2(&self, w: &WinchRows) -> f64 {
        w.offset_mps2(self.observer.error_bound(), &self.config.robust)
    }

    /// The speed a drum Leash commands sustains either way while its band's rows follow the
    /// vehicle, m/s ([`WinchRows::sustained_mps`] with [`SafetyFilter::drum_offset_mps2`]).
    fn drum_sustained_mps(&self, w: &WinchRows) -> f64 {
        w.sustained_mps(self.drum_offset_mps2(w))
    }

    /// With a drum Leash commands, the most speed it sustains either way while its band's
    /// rows follow the vehicle, m/s: [`SafetyFilter::drum_sustained_mps`] with the observer
    /// exact, an upper bound on what any tick's rows allow.
    pub fn drum_sustained_bound_mps(&self) -> Option<f64> {
        let w = self.winch.as_ref()?;
        Some(w.sustained_mps(w.offset_mps2(0.0, &self.config.robust)))
    }

    /// The drum's reel-in speed as the paid-out lengths show it.
    pub fn drum(&self) -> &DrumWatch {
        &self.drum
    }

    /// The tension barrier, with `tether.working-load-n`.
    pub fn tension_barrier(&self) -> Option<&TensionBarrier> {
        self.tension.as_ref()
    }

    /// Tightens one barrier row `nᵀ(u + f) ≤ b` for what the model leaves out (BARRIER.md,
    /// "The robust row"). The plant realises `κ·(u + g·e3) − g·e3 + f + d_add` with κ in the
    /// declared mass range; for each end of κ the additive part along n is what the estimate
    /// implies for that κ, widened by the observer's error bound and capped by the declared
    /// additive bound: `nᵀu ≤ min_κ (b − W_κ − (κ − 1)·g·n_z)/κ`.
    fn robustify(&self, row: &mut LinearRow, error_bound: f64) {
        let n = row.normal;
        let scale = n.norm();
        if scale <= 0.0 {
            return;
        }
        let g = self.config.vehicle.gravity_mps2;
        let a_a = self.observer.applied() + Vector3::z() * g;
        let along_est = n.dot(&self.observer.estimate());
        let (cap, e) = (self.additive_bound_mps2 * scale, error_bound * scale);
        let mut bound = f64::INFINITY;
        for k in [self.thrust_factor.0, self.thrust_factor.1] {
            let additive_est = along_est - (k - 1.0) * n.dot(&a_a);
            let worst = (additive_est + e).min(cap).max(additive_est);
            bound = bound.min((row.bound - worst - (k - 1.0) * g * n.z) / k);
        }
        row.bound = bound;
    }

    /// True if no mass error of the declared range leaves an additive part of the estimate
    /// within the declared additive bound plus the observer's error bound:
    /// `min_κ ‖d̂ − (κ − 1)·a_applied‖ > additive + e`. (It implies the same along every row
    /// normal: the additive part along n is linear in κ, so an endpoint of κ explains it too.)
    fn estimate_beyond_bounds(&self, error_bound: f64) -> bool {
        let a_a = self.observer.applied() + Vector3::z() * self.config.vehicle.gravity_mps2;
        let d = self.observer.estimate();
        let (k_lo, k_hi) = self.thrust_factor;
        let c = if a_a.norm_squared() > 1e-12 {
            (d.dot(&a_a) / a_a.norm_squared()).clamp(k_lo - 1.0, k_hi - 1.0)
        } else {
            0.0
        };
        (d - a_a * c).norm() > self.additive_bound_mps2 + error_bound
    }

    /// Advances the period estimate with a nominal command's stamp, and the state-age estimate
    /// with its state's, and widens the margin and the enforced sphere when either is longer
    /// than configured. An age is taken only when both stamps are on one clock as far as can
    /// be told (the state not after its command, and not older than the observer's gap).
    fn track_timing(&mut self, state_stamp_ns: u64, stamp_ns: u64) {
        if let Some(age_ns) = stamp_ns.checked_sub(state_stamp_ns) {
            let age = age_ns as f64 * 1e-9;
            if age <= self.config.robust.observer_max_gap_s {
                self.delay_peak_s =
                    age.max(self.delay_peak_s * (1.0 - PERIOD_DECAY) + age * PERIOD_DECAY);
            }
        }
        if let Some(last) = self.last_nominal_stamp_ns
            && stamp_ns > last
        {
            let dt = (stamp_ns - last) as f64 * 1e-9;
            if dt <= self.config.robust.observer_max_gap_s {
                self.period_peak_s =
                    dt.max(self.period_peak_s * (1.0 - PERIOD_DECAY) + dt * PERIOD_DECAY);
            }
        }
        if self
            .last_nominal_stamp_ns
            .is_none_or(|last| stamp_ns > last)
        {
            self.last_nominal_stamp_ns = Some(stamp_ns);
        }
        let b = &self.config.barrier;
        let period = b.sample_period_s.max(self.period_peak_s);
        let delay = b.state_delay_s.max(self.delay_peak_s);
        let margin_of = |predicted| {
            let speed = if predicted {
                self.gains.envelope_speed_mps
            } else {
                self.gains.unpredicted_speed_mps
            };
            tether_margin(
                &self.config,
                speed,
                self.input_set.thrust_max_mps2,
                self.gains.braking_accel_mps2,
                period,
                b.inner_loop_lag_s + delay,
                predicted,
            )
            .min(0.5 * b.l_max_m)
        };
        let (margin, lag_margin) = (margin_of(b.predict_delay), margin_of(false));
        let sphere = |margin: f64| {
            TetherBarrier::new(
                b.l_max_m - margin,
                self.gains.braking_accel_mps2,
                self.gains.curve_smoothing_mps,
                self.gains.recovery_rate_per_s,
            )
        };
        if margin != self.margin_m {
            self.margin_m = margin;
            self.tether = sphere(margin);
        }
        if lag_margin != self.lag_margin_m {
            self.lag_margin_m = lag_margin;
            self.tether_lag = sphere(lag_margin);
        }
    }

    /// Records a command applied from `at_ns`: for the observer, and for the prediction.
    fn applied(&mut self, u: &Vector3<f64>, at_ns: u64) {
        self.observer.set_applied_at(u, at_ns);
        self.history.record(u, at_ns);
    }

    /// Restarts the disturbance observer (a restarted state stream): its estimate is forgotten
    /// and its error bound is back at the initial error.
    pub fn reset_observer(&mut self) {
        self.observer.reset();
    }

    /// Records a command the daemon published without [`SafetyFilter::filter`] (a fallback
    /// for a refused nominal, a watchdog), applied from `at_ns` on the state stamps' clock, so
    /// that the observer knows what was applied and since when.
    pub fn note_applied(&mut self, cmd: &FilteredCommand, at_ns: u64) {
        self.applied(&Vector3::from(cmd.accel_mps2), at_ns);
    }

    /// Solves `problem` with Clarabel only (no fast path); for cross-checks and benchmarks.
    pub fn solve_clarabel(&mut self, problem: &QpProblem) -> QpOutcome {
        self.qp.solve(problem, &self.weights, &self.cones)
    }

    /// Filters one nominal command against one state. Never panics, never returns a
    /// non-finite number, never returns the nominal command without checking it.
    pub fn filter(&mut self, state: &VehicleState, nominal: &NominalCommand) -> FilteredCommand {
        let start = Instant::now();
        let mut out = self.filter_untimed(state, nominal);
        out.solve_ns = start.elapsed().as_nanos().min(u64::MAX as u128) as u64;
        out
    }

    fn filter_untimed(
        &mut self,
        state: &VehicleState,
        nominal: &NominalCommand,
    ) -> FilteredCommand {
        self.carried = None;
        if let Err(reason) = check_state(state, &self.config.envelope) {
            self.observer.reset();
            return self.fallback(state, nominal, reason);
        }
        let unusable = check_nominal(nominal, &self.config.envelope)
            .err()
            .or_else(|| {
                (self.winch.is_some() && state.measured_tether_rate().is_none())
                    .then_some(FallbackReason::DrumRateMissing)
            });
        if let Some(reason) = unusable {
            // The state is valid (not yet seen by the observer): the fallback applies from it.
            let out = self.fallback(state, nominal, reason);
            self.applied(&Vector3::from(out.accel_mps2), state.stamp_ns);
            return out;
        }
        self.track_timing(state.stamp_ns, nominal.stamp_ns);
        self.drum.observe(state.stamp_ns, state.tether_length_m);
        let drift = self.drift(state);
        let step = self.observer.update(state, &drift);
        if step == ObserverStep::Reset {
            // A restarted stream or a gap: what was flown before it is not this stream's.
            self.history.clear();
            self.check.clear();
        }
        if self.config.barrier.predict_delay && step == ObserverStep::Updated {
            let b = &self.config.barrier;
            self.check.observe(
                &self.history,
                state.stamp_ns,
                &Vector3::from(state.velocity_mps),
                &(drift + self.observer.estimate()),
                self.observer.error_bound(),
                b.inner_loop_lag_s,
                b.inner_loop_lag_s + self.config.robust.observer_max_gap_s,
                &self.config.robust,
            );
        }
        let views = self.views(state, nominal.stamp_ns, &drift);
        if self.config.barrier.predict_delay {
            if views.predicted {
                self.predicted_ticks += 1;
            } else {
                self.unpredicted_ticks += 1;
            }
        }
        let (problem, info) = self.problem_with_info(state, &views, &drift, nominal);
        let mut flags = self.flags(&info);
        if step == ObserverStep::OutOfOrder {
            flags |= command_flags::OBSERVER_TRANSIENT;
        }
        let exit = self.envelope_exit(&views);
        if exit.norm() > 0.0 {
            return self.brake_along(
                state,
                nominal,
                exit,
                FallbackReason::OutsideEnvelope,
                flags,
                0,
            );
        }
        let mut solved = self.solve(&problem);
        let mut problem = problem;
        // The slack floor is the first to give way: a slack tether is a snag's risk, not a
        // tether past its reach, its load or its drum.
        if let Some(w) = self.winch
            && self.unanswered(&solved)
            && problem.rows[w.row0 + drum_row::INWARD] != LinearRow::SLACK
        {
            problem.rows[w.row0 + drum_row::INWARD] = LinearRow::SLACK;
            flags |= command_flags::SLACK_DROPPED;
            solved = self.resolve(&problem, solved, 1 << (w.row0 + drum_row::INWARD));
        }
        // The speed row keeps the vehicle where the other rows are proven feasible; it never
        // makes them infeasible. Where all rows together have no solution, it is dropped, and
        // the answer is flagged.
        // The tangential row and, beside a drum Leash commands, the follow row are speed rows
        // too, and go with it.
        if self.unanswered(&solved) {
            let follow = self.winch.map(|w| w.row0 + drum_row::FOLLOW);
            let mut dropped = 0u64;
            for k in [ROW_SPEED, ROW_TANGENT].into_iter().chain(follow) {
                if problem.rows[k] != LinearRow::SLACK {
                    dropped |= 1 << k;
                }
                problem.rows[k] = LinearRow::SLACK;
            }
            if dropped != 0 {
                flags |= command_flags::SPEED_RELAXED;
                solved = self.resolve(&problem, solved, dropped);
            }
        }
        // The tension row next: the sphere and the ground are the guarantee every
        // configuration has, and where the tension row's worst case and theirs pull apart (the
        // rows are robust each to its own worst disturbance and mass) the tension row takes
        // the estimate as measured instead. Without this, such a tick was the maximum brake,
        // whose weights swing between the rows from one tick to the next (−8.8 then +9.8 m/s²
        // vertically at a take-off beside the winch); dropping the row instead let a tether
        // on a 1 m/s drum reach 68 N of a 30 N working load (BARRIER.md, "The tether's
        // tension").
        if self.unanswered(&solved)
            && let Some(mut row) = self.tension_row(state, &views, &drift)
        {
            row.bound -= row.normal.dot(&self.observer.estimate());
            problem.rows[ROW_TENSION] = row;
            flags |= command_flags::TENSION_RELAXED;
            solved = self.resolve(&problem, solved, 1 << ROW_TENSION);
            // Where even the estimate's row pulls apart from the sphere's and the ground's
            // (the first ticks after a reset beside the winch), it is made soft: loosened near
            // the least that lets them be met. The maximum brake there weighed rows that are
            // each within reach alone by their bounds' thousandths, and swung between full
            // thrust up and nearly full down from one tick to the next.
            if self.unanswered(&solved)
                && let Some((u, loosened)) = self.soft_row(&problem, ROW_TENSION)
            {
                problem.rows[ROW_TENSION].bound += loosened;
                solved = Ok((CommandStatus::Modified, u, 0.0, 0));
            }
        }
        let (mut status, u, a_w, iterations) = match solved {
            Ok(answer) => answer,
            Err((reason, iterations)) => {
                // The rows on the drum alone do not depend on the vehicle's: a drum Leash
                // commands keeps to them through the vehicle's brake (its target brought
                // within them), and the brake sees the drum so.
                let Some(w) = self.winch else {
                    return self.max_brake(state, nominal, &problem, reason, flags, iterations);
                };
                let a_w = problem.drum.map_or(0.0, |d| {
                    let (lo, hi) = d.interval_mps2;
                    d.nominal_mps2.clamp(lo, hi.max(lo))
                });
                let sliced = problem.slice(a_w);
                let mut out = self.max_brake(state, nominal, &sliced, reason, flags, iterations);
                let (tension, rate) = drum_reading(state);
                out.winch_torque_nm = w.model.torque_nm(a_w, tension, rate);
                if !out.winch_torque_nm.is_finite() {
                    out.winch_torque_nm = self.fallback_torque_nm(state);
                }
                return out;
            }
        };
        let mut out = self.annotate(state, nominal);
        out.reason = FallbackReason::None as u8;
        out.flags = flags;
        out.accel_mps2 = [u.x, u.y, u.z];
        out.yaw_rad = nominal.yaw_rad;
        out.winch_torque_nm = nominal.winch_torque_nm;
        if let Some(w) = &self.winch {
            // The nominal torque's own acceleration passes as sent; any other (a limit, or the
            // slack's recovery target) is a modified answer.
            let (tension, rate) = drum_reading(state);
            let sent = w.model.accel_mps2(nominal.winch_torque_nm, tension, rate);
            if (a_w - sent).abs() > 1e-9 * (1.0 + sent.abs()) {
                out.winch_torque_nm = w.model.torque_nm(a_w, tension, rate);
                status = CommandStatus::Modified;
            }
        }
        out.status = status as u8;
        out.active_constraints = problem.active_set(&u, a_w, &self.cones);
        out.iterations = iterations;
        if !is_finite_command(&out) {
            // Inputs are validated and annotations zeroed when not finite; kept as a last guard.
            let zero = Vector3::zeros();
            return self.brake_along(
                state,
                nominal,
                zero,
                FallbackReason::SolverFailure,
                flags,
                0,
            );
        }
        self.applied(&u, nominal.stamp_ns);
        out
    }

    /// Whether a solve gave no answer that a relaxed problem could give: the rows have no
    /// common point, or the solver stopped short of one (its iterations, or a numerical
    /// failure: Clarabel can stall on a feasible problem whose rows nearly conflict), but not
    /// the wall-time limit, which another solve would only overrun further.
    #[allow(clippy::type_complexity)]
    fn unanswered(
        &self,
        solved: &Result<(CommandStatus, Vector3<f64>, f64, u32), (FallbackReason, u32)>,
    ) -> bool {
        match solved {
            Err((FallbackReason::Infeasible, _)) => true,
            Err((FallbackReason::SolverFailure, _)) => !self.qp.timed_out(),
            _ => false,
        }
    }

    /// The answer once the rows in `changed` (bit `i`: row `i`) are dropped or loosened: the
    /// `previous` one where the dual path's certificate of infeasibility uses none of them (it
    /// still holds, so solving again would find the same), else a new solve.
    #[allow(clippy::type_complexity)]
    fn resolve(
        &mut self,
        problem: &QpProblem,
        previous: Result<(CommandStatus, Vector3<f64>, f64, u32), (FallbackReason, u32)>,
        changed: u64,
    ) -> Result<(CommandStatus, Vector3<f64>, f64, u32), (FallbackReason, u32)> {
        let still = matches!(previous, Err((FallbackReason::Infeasible, _)))
            && self.conflict.is_some_and(|rows| rows & changed == 0);
        if still { previous } else { self.solve(problem) }
    }

    /// The QP's answer: the nominal if it satisfies every row, else the closed forms' or the
    /// dual path's (`dual.rs`, certified), else Clarabel's, and never a non-finite one; with a
    /// drum, its acceleration too (0 without).
    ///
    /// With a drum the exact path solves the problem in `u` with the drum's acceleration fixed
    /// at its nominal, brought within the rows on the drum alone; where no row on both the
    /// vehicle and the drum binds at that answer, it is the QP's (its conditions of optimality
    /// hold with those rows' multipliers zero), else the dual path or Clarabel solves for both.
    #[allow(clippy::type_complexity)]
    fn solve(
        &mut self,
        problem: &QpProblem,
    ) -> Result<(CommandStatus, Vector3<f64>, f64, u32), (FallbackReason, u32)> {
        self.conflict = None;
        let solved = match self.solve_fast(problem) {
            Some(Ok(answer)) => Ok(answer),
            Some(Err(conflict)) => {
                self.conflict = conflict;
                Err((FallbackReason::Infeasible, 0))
            }
            None => match self.qp.solve(problem, &self.weights, &self.cones) {
                QpOutcome::Solved {
                    u,
                    drum_mps2,
                    iterations,
                } => Ok((CommandStatus::Modified, u, drum_mps2, iterations)),
                QpOutcome::Infeasible { iterations } => {
                    Err((FallbackReason::Infeasible, iterations))
                }
                QpOutcome::Failed { iterations } => {
                    Err((FallbackReason::SolverFailure, iterations))
                }
            },
        };
        // A non-finite answer is a solver failure like any other.
        solved.and_then(|(status, u, a_w, iterations)| {
            if u.iter().all(|x| x.is_finite()) && a_w.is_finite() {
                Ok((status, u, a_w, iterations))
            } else {
                Err((FallbackReason::SolverFailure, iterations))
            }
        })
    }

    /// What the nominal and, with `solver.fast-path`, the closed forms and the dual path
    /// certify: an answer, or no common point (with the rows of the dual path's certificate
    /// where it found it), or `None` where none of them does and Clarabel decides.
    #[allow(clippy::type_complexity)]
    fn solve_fast(
        &self,
        problem: &QpProblem,
    ) -> Option<Result<(CommandStatus, Vector3<f64>, f64, u32), Option<u64>>> {
        let fast = self.config.solver.fast_path;
        let u_nom = problem.nominal;
        // Without a drum the problem is its own slice: no copy, no scan of the rows.
        let sliced;
        let (a_nom, a_fixed, fixed) = match problem.drum {
            None => (0.0, 0.0, problem),
            Some(d) => {
                let (lo, hi) = d.interval_mps2;
                if lo > hi {
                    return Some(Err(None));
                }
                let a_fixed = d.nominal_mps2.clamp(lo, hi);
                sliced = problem.slice(a_fixed);
                (d.nominal_mps2, a_fixed, &sliced)
            }
        };
        // The closed forms answer the slice; where a row on the drum too binds at that answer,
        // it is not the QP's.
        let closed = |u: &Vector3<f64>| !problem.coupled_row_active(u, a_fixed);
        let (w, c) = (&self.weights, &self.cones);
        if a_fixed == a_nom && fixed.max_violation(&u_nom, c) <= 0.0 {
            Some(Ok((CommandStatus::Passthrough, u_nom, a_nom, 0)))
        } else if let Some(u) = fast
            .then(|| solve_rows_only(fixed, w, c))
            .flatten()
            .filter(closed)
        {
            Some(Ok((CommandStatus::Modified, u, a_fixed, 0)))
        } else if let Some(answer) = fast.then(|| solve_dual(problem, w, c)).flatten() {
            Some(match answer {
                DualAnswer::Solved { u, drum_mps2 } => {
                    Ok((CommandStatus::Modified, u, drum_mps2, 0))
                }
                DualAnswer::Infeasible { rows } => Err(Some(rows)),
            })
        } else {
            fast.then(|| solve_rows_with_cones(fixed, w, c))
                .flatten()
                .filter(closed)
                .map(|u| Ok((CommandStatus::Modified, u, a_fixed, 0)))
        }
    }

    /// With the vehicle's rows alone (no drum variable), row `k` made soft: the answer of
    /// `min ½‖u − u_nom‖² + ½·ρ·s²` over the input set and every other row, with row `k`
    /// loosened by `s ≥ 0` (`nᵀu − s ≤ b`), `ρ` = [`SOFT_ROW_WEIGHT`] times the vehicle's
    /// weight. The loosening is a fourth variable as a drum's acceleration is, so the dual path
    /// answers it and certifies its answer; the answer and the loosening move continuously
    /// with the data, near the least loosening that lets the other rows be met. `None` where
    /// the dual path certifies no answer (the other rows have no common point, or it gives
    /// up: this problem has no Clarabel workspace).
    fn soft_row(&self, problem: &QpProblem, k: usize) -> Option<(Vector3<f64>, f64)> {
        let row = problem.rows[k];
        // Beyond this loosening every input meets the row.
        let reach = self.cones.support(&row.normal) - row.bound;
        if problem.drum.is_some()
            || row.normal == Vector3::zeros()
            || !reach.is_finite()
            || reach <= 0.0
        {
            return None;
        }
        let mut soft = *problem;
        soft.winch[k] = -1.0;
        soft.drum = Some(DrumVar {
            row0: problem.n_linear,
            nominal_mps2: 0.0,
            weight: SOFT_ROW_WEIGHT * self.weights.x,
            interval_mps2: (0.0, reach),
        });
        match solve_dual(&soft, &self.weights, &self.cones)? {
            DualAnswer::Solved { u, drum_mps2 } if u.iter().all(|x| x.is_finite()) => {
                Some((u, drum_mps2))
            }
            _ => None,
        }
    }

    fn flags(&self, info: &RobustInfo) -> u16 {
        let mut flags = info.drum_flags;
        if info.bound_exceeded {
            flags |= command_flags::BOUND_EXCEEDED;
        }
        if self.observer.transient_error() > 0.05 {
            flags |= command_flags::OBSERVER_TRANSIENT;
        }
        let b = &self.config.barrier;
        if self.period_peak_s > b.sample_period_s * 1.05
            || self.delay_peak_s > b.state_delay_s * 1.05 + DELAY_FLAG_SLACK_S
        {
            flags |= command_flags::PERIOD_WIDENED;
        }
        flags
    }

    /// How far the state is past each barrier's braking curve, as a push against the barrier
    /// gradients (zero inside the envelope). The curve margin must be short by more than the
    /// declared velocity noise (plus 0.05 m/s), so that noise at rest never trips it.
    fn envelope_exit(&self, views: &Views) -> Vector3<f64> {
        let (p, v) = views.tether;
        let (pg, vg) = views.ground;
        let slack = self.config.robust.velocity_noise_mps + 0.05;
        let r = p.norm().max(crate::barrier::ROW_SCALE_FLOOR_M);
        let tether_short = -self.tether_for(views).curve_margin(&p, &v) / (2.0 * r) - slack;
        let ground_short = -self.ground.curve_margin(&pg, &vg) - slack;
        let mut push = Vector3::zeros();
        // A tick without a prediction is in its envelope only up to the speed its lag margin
        // covers.
        let v_now = views.motion;
        let too_fast = v_now.norm() - self.gains.unpredicted_speed_mps - slack;
        if !views.predicted && self.config.barrier.predict_delay && too_fast > 0.0 {
            push -= v_now.normalize() * too_fast;
        }
        if tether_short > 0.0 {
            push -= p / r * tether_short;
        }
        if ground_short > 0.0 {
            push += Vector3::z() * ground_short;
        }
        push
    }

    /// The answer when no command satisfies every row: the command of the input set that goes
    /// furthest against the barrier gradient of the rows that cannot be met (the best the vehicle
    /// can do to get back), flagged. Rows are weighted by how far beyond reach they are.
    fn max_brake(
        &mut self,
        state: &VehicleState,
        nominal: &NominalCommand,
        problem: &QpProblem,
        reason: FallbackReason,
        flags: u16,
        iterations: u32,
    ) -> FilteredCommand {
        let mut push = Vector3::zeros();
        for (i, row) in problem.rows[..problem.n_linear].iter().enumerate() {
            let scale = row.normal.norm();
            if i == ROW_MIN_THRUST || scale <= 0.0 {
                continue;
            }
            let n = row.normal / scale;
            // How far the best single-row effort still misses this row, m/s² (≥ 0: out of reach).
            let reach = -self.input_set.support(&-n) * scale - row.bound;
            let need = -row.bound / scale;
            let w = reach.max(0.0) + 1e-3 * need.max(0.0);
            push -= n * w;
        }
        self.brake_along(state, nominal, push, reason, flags, iterations)
    }

    /// The flagged maximum-authority command along `push`; the plain fallback if `push` is zero.
    fn brake_along(
        &mut self,
        state: &VehicleState,
        nominal: &NominalCommand,
        push: Vector3<f64>,
        reason: FallbackReason,
        flags: u16,
        iterations: u32,
    ) -> FilteredCommand {
        if push.norm() <= 1e-12 {
            let mut fb = self.fallback(state, nominal, reason);
            fb.flags = flags;
            fb.iterations = iterations;
            self.applied(&Vector3::from(fb.accel_mps2), nominal.stamp_ns);
            return fb;
        }
        let u = self.input_set.furthest_along(&push);
        let mut out = self.annotate(state, nominal);
        out.status = CommandStatus::Fallback as u8;
        out.reason = reason as u8;
        out.flags = flags | command_flags::MAX_BRAKE;
        out.accel_mps2 = [u.x, u.y, u.z];
        out.yaw_rad = nominal.yaw_rad;
        out.winch_torque_nm = self.fallback_torque_nm(state);
        out.active_constraints = 0;
        out.iterations = iterations;
        if !is_finite_command(&out) {
            return self.fallback(state, nominal, reason);
        }
        self.applied(&u, nominal.stamp_ns);
        out
    }

    /// The flagged fallback: the most-braking command inside the guaranteed input ball (so inside
    /// the thrust and tilt cones), holding the current yaw, with the winch torque released to 0
    /// (a drum Leash commands holds its speed instead: [`SafetyFilter::fallback_torque_nm`]).
    /// Uses the state only where it is finite; without a finite velocity it holds.
    ///
    /// It brakes (or holds) in the world, not in the model: the modelled drift and the
    /// observer's disturbance estimate are cancelled first, so that the tether's pull, a heavier
    /// vehicle, a wind or a tension bias does not carry the vehicle away while the filter cannot
    /// answer (under `u = 0`, a 10 % heavier vehicle sinks at 1 m/s²). The estimate is the last
    /// validated state's; the disturbance changes at most at the declared rate since. Where the
    /// state is not finite, the drift is left out. The sum is scaled back into the ball if it
    /// leaves it.
    pub fn fallback(
        &self,
        state: &VehicleState,
        nominal: &NominalCommand,
        reason: FallbackReason,
    ) -> FilteredCommand {
        let mut out = self.annotate(state, nominal);
        let v = Vector3::from(state.velocity_mps);
        let speed = v.norm();
        let brake = if speed.is_finite() && speed > 1e-9 {
            let mag = self.gains.hover_ball_mps2 * (speed / FALLBACK_FULL_BRAKE_SPEED_MPS).min(1.0);
            -v * (mag / speed)
        } else {
            Vector3::zeros()
        };
        // What the vehicle would do under u = 0: the modelled drift (tether pull and weight,
        // drag; no drag without a finite velocity) and the learned rest.
        let still = VehicleState {
            velocity_mps: if speed.is_finite() {
                state.velocity_mps
            } else {
                [0.0; 3]
            },
            ..*state
        };
        let drift = Some(self.drift(&still))
            .filter(|f| f.iter().all(|x| x.is_finite()))
            .unwrap_or_else(Vector3::zeros);
        let mut u = brake - drift - self.observer.estimate();
        if !u.norm().is_finite() {
            u = brake;
        }
        let ball = self.gains.hover_ball_mps2;
        if u.norm() > ball {
            u *= ball / u.norm();
        }
        out.status = CommandStatus::Fallback as u8;
        out.reason = reason as u8;
        out.accel_mps2 = [u.x, u.y, u.z];
        let yaw = state.attitude_rad[2];
        out.yaw_rad = if yaw.is_finite() && yaw.abs() <= self.config.envelope.max_abs_yaw_rad {
            yaw
        } else {
            0.0
        };
        out.winch_torque_nm = self.fallback_torque_nm(state);
        out.active_constraints = 0;
        out.iterations = 0;
        out
    }

    /// The winch torque of a fallback: 0 for a winch Leash does not command (its torque is its
    /// own controller's to give; Leash releases it), and for one Leash commands the torque that
    /// holds the drum's speed (a release would let the tension spin it up to its governor),
    /// within its limit; 0 where the state does not carry a usable drum reading.
    pub fn fallback_torque_nm(&self, state: &VehicleState) -> f64 {
        let Some(w) = &self.winch else {
            return 0.0;
        };
        let (tension, rate) = drum_reading(state);
        let limit = w.model.torque_limit_nm;
        let hold = w.model.torque_nm(0.0, tension, rate);
        if hold.is_finite() && state.measured_tether_rate().is_some() {
            hold.clamp(-limit, limit)
        } else {
            0.0
        }
    }

    /// The fallback for a tick without a usable state (stale, missing, or the watchdog's): a
    /// brake against the last usable state's velocity carried forward to `now_ns`, never a
    /// hold that keeps the vehicle moving at it.
    ///
    /// The carried velocity starts as `last`'s and changes by what each of these fallbacks'
    /// brakes was expected to do (`u + f + d̂`) over the time to the next, so it decays to zero
    /// as the vehicle stops. Without a last state, with a non-finite velocity, or more than
    /// [`CARRY_LIMIT_S`] after it, this is the velocity-less hold of [`Self::fallback`].
    pub fn fallback_stale(
        &mut self,
        last: Option<&VehicleState>,
        nominal: &NominalCommand,
        reason: FallbackReason,
        now_ns: u64,
    ) -> FilteredCommand {
        let Some(last) = last else {
            self.carried = None;
            return self.fallback(&VehicleState::default(), nominal, reason);
        };
        let v0 = Vector3::from(last.velocity_mps);
        let age_s = now_ns.saturating_sub(last.stamp_ns) as f64 * 1e-9;
        if !(v0.iter().all(|x| x.is_finite()) && age_s <= CARRY_LIMIT_S) {
            self.carried = None;
            let hold = VehicleState {
                velocity_mps: [f64::NAN; 3],
                ..*last
            };
            return self.fallback(&hold, nominal, reason);
        }
        let v = match self.carried {
            Some(c) if c.from_state_ns == last.stamp_ns && now_ns >= c.at_ns => {
                let dt = (now_ns - c.at_ns) as f64 * 1e-9;
                let v = c.v + c.net * dt;
                // A brake stops the vehicle; it does not reverse it.
                if v.dot(&c.v) <= 0.0 {
                    Vector3::zeros()
                } else {
                    v
                }
            }
            _ => v0,
        };
        let carried_state = VehicleState {
            velocity_mps: [v.x, v.y, v.z],
            ..*last
        };
        let out = self.fallback(&carried_state, nominal, reason);
        let u = Vector3::from(out.accel_mps2);
        let net = u + self.drift(&carried_state) + self.observer.estimate();
        self.carried = Some(Carried {
            from_state_ns: last.stamp_ns,
            at_ns: now_ns,
            v,
            net: if net.iter().all(|x| x.is_finite()) {
                net
            } else {
                Vector3::zeros()
            },
        });
        out
    }

    /// Echoes the inputs' sequence numbers and stamps and fills the barrier values (0 where the
    /// state is not finite).
    fn annotate(&self, state: &VehicleState, nominal: &NominalCommand) -> FilteredCommand {
        let p = Vector3::from(state.position_m);
        let v = Vector3::from(state.velocity_mps);
        let finite_or_zero = |x: f64| if x.is_finite() { x } else { 0.0 };
        FilteredCommand {
            state_seq: state.seq,
            state_stamp_ns: state.stamp_ns,
            nominal_seq: nominal.seq,
            nominal_stamp_ns: nominal.stamp_ns,
            tether_barrier_m2: finite_or_zero(self.tether.value(&p)),
            ground_barrier_m: finite_or_zero(self.ground.value(&p)),
            tether_curve_m2ps: finite_or_zero(self.tether.curve_margin(&p, &v)),
            disturbance_mps2: self.observer.estimate().into(),
            observer_error_mps2: self.observer.error_bound(),
            command_period_s: self.period_peak_s,
            ..FilteredCommand::default()
        }
    }
}

/// The drum's reading in a state: the tension and the payout speed (0 where the state does not
/// carry it; a drum Leash commands refuses such a state first).
fn drum_reading(state: &VehicleState) -> (f64, f64) {
    (
        state.tether_tension_n.max(0.0),
        state.measured_tether_rate().unwrap_or(0.0),
    )
}

fn is_finite_command(c: &FilteredCommand) -> bool {
    c.accel_mps2.iter().all(|x| x.is_finite())
        && c.yaw_rad.is_finite()
        && c.winch_torque_nm.is_finite()
        && c.tether_barrier_m2.is_finite()
        && c.ground_barrier_m.is_finite()
        && c.tether_curve_m2ps.is_finite()
}
