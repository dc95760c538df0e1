//! `SafetyFilter`: validation, barrier rows, the QP, and the fallback, with no I/O and no
//! allocation after construction.

use crate::barrier::{GroundBarrier, KeepOutBarrier, LinearRow, TetherBarrier, drift_accel};
use crate::config::{ConfigError, FilterConfig, MAX_KEEP_OUT_ZONES};
use crate::exact::solve_exact;
use crate::gains::BarrierGains;
use crate::qp::{
    ClarabelQp, InputCones, MAX_LINEAR_ROWS, QpOutcome, QpProblem, ROW_GROUND, ROW_KEEP_OUT_0,
    ROW_MIN_THRUST, ROW_TETHER,
};
use crate::validate::{check_nominal, check_state};
use client_sdk::{CommandStatus, FallbackReason, FilteredCommand, NominalCommand, VehicleState};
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

/// The CBF-QP tether safety filter of one vehicle.
#[derive(Debug)]
pub struct SafetyFilter {
    config: FilterConfig,
    gains: BarrierGains,
    tether: TetherBarrier,
    ground: GroundBarrier,
    keep_out: [Option<KeepOutBarrier>; MAX_KEEP_OUT_ZONES],
    n_linear: usize,
    cones: InputCones,
    weights: Vector3<f64>,
    qp: ClarabelQp,
}

impl SafetyFilter {
    /// Validates `config` and builds the solver workspace. All allocation happens here.
    pub fn new(config: FilterConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let gains = BarrierGains::derive(&config)?;
        let g = config.vehicle.gravity_mps2;
        let cones = InputCones {
            gravity_mps2: g,
            thrust_max_mps2: config.limits.thrust_to_weight * g,
            tan_tilt: config.limits.max_tilt_deg.to_radians().tan(),
        };
        let mut keep_out = [None; MAX_KEEP_OUT_ZONES];
        for (slot, zone) in keep_out.iter_mut().zip(&config.keep_out) {
            *slot = Some(KeepOutBarrier {
                center_m: Vector3::from(zone.center_m),
                radius_m: zone.radius_m + gains.margin_m,
                gain_per_s: gains.tether_gain_per_s,
            });
        }
        let n_linear = ROW_KEEP_OUT_0 + config.keep_out.len();
        let weights = Vector3::from(config.solver.weights);
        let qp = ClarabelQp::new(
            n_linear,
            &weights,
            &cones,
            config.solver.max_iter,
            config.solver.time_limit_us as f64 * 1e-6,
        )
        .map_err(|e| ConfigError::Parse(format!("solver setup failed: {e}")))?;
        Ok(Self {
            tether: TetherBarrier {
                l_eff_m: gains.l_eff_m,
                gain_per_s: gains.tether_gain_per_s,
            },
            ground: GroundBarrier {
                z_min_m: config.barrier.ground_z_min_m,
                gain_per_s: gains.ground_gain_per_s,
            },
            config,
            gains,
            keep_out,
            n_linear,
            cones,
            weights,
            qp,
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

    /// Builds the QP of a validated state and nominal command.
    pub fn problem(&self, state: &VehicleState, nominal: &NominalCommand) -> QpProblem {
        let p = Vector3::from(state.position_m);
        let v = Vector3::from(state.velocity_mps);
        let drift = drift_accel(
            &p,
            &v,
            state.tether_tension_n,
            self.config.vehicle.mass_kg,
            &self.config.vehicle.drag_coeff_nspm,
        );
        let mut rows = [LinearRow::SLACK; MAX_LINEAR_ROWS];
        rows[ROW_TETHER] = self.tether.row(&p, &v, &drift);
        rows[ROW_GROUND] = self.ground.row(&p, &v, &drift);
        let g = self.config.vehicle.gravity_mps2;
        rows[ROW_MIN_THRUST] = LinearRow {
            normal: -Vector3::z(),
            bound: g * (1.0 - self.config.limits.min_thrust_to_weight),
        };
        for (i, zone) in self.keep_out.iter().flatten().enumerate() {
            rows[ROW_KEEP_OUT_0 + i] = zone.row(&p, &v, &drift);
        }
        QpProblem {
            nominal: Vector3::from(nominal.accel_mps2),
            rows,
            n_linear: self.n_linear,
        }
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
        if let Err(reason) = check_state(state, &self.config.envelope) {
            return self.fallback(state, nominal, reason);
        }
        if let Err(reason) = check_nominal(nominal, &self.config.envelope) {
            return self.fallback(state, nominal, reason);
        }
        let problem = self.problem(state, nominal);
        let u_nom = problem.nominal;
        let (status, u, iterations) = if problem.max_violation(&u_nom, &self.cones) <= 0.0 {
            (CommandStatus::Passthrough, u_nom, 0)
        } else if let Some(u) = self
            .config
            .solver
            .fast_path
            .then(|| solve_exact(&problem, &self.weights, &self.cones))
            .flatten()
        {
            (CommandStatus::Modified, u, 0)
        } else {
            match self.qp.solve(&problem, &self.weights, &self.cones) {
                QpOutcome::Solved { u, iterations } => (CommandStatus::Modified, u, iterations),
                QpOutcome::Infeasible { iterations } => {
                    let mut fb = self.fallback(state, nominal, FallbackReason::Infeasible);
                    fb.iterations = iterations;
                    return fb;
                }
                QpOutcome::Failed { iterations } => {
                    let mut fb = self.fallback(state, nominal, FallbackReason::SolverFailure);
                    fb.iterations = iterations;
                    return fb;
                }
            }
        };
        let mut out = self.annotate(state, nominal);
        out.status = status as u8;
        out.reason = FallbackReason::None as u8;
        out.accel_mps2 = [u.x, u.y, u.z];
        out.yaw_rad = nominal.yaw_rad;
        out.winch_torque_nm = nominal.winch_torque_nm;
        out.active_constraints = problem.active_set(&u, &self.cones);
        out.iterations = iterations;
        if !is_finite_command(&out) {
            return self.fallback(state, nominal, FallbackReason::SolverFailure);
        }
        out
    }

    /// The flagged fallback: the most-braking command inside the guaranteed input ball (so inside
    /// the thrust and tilt cones), holding the current yaw, with the winch torque released to 0.
    /// Uses the state only where it is finite.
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
        out.status = CommandStatus::Fallback as u8;
        out.reason = reason as u8;
        out.accel_mps2 = [brake.x, brake.y, brake.z];
        let yaw = state.attitude_rad[2];
        out.yaw_rad = if yaw.is_finite() && yaw.abs() <= self.config.envelope.max_abs_yaw_rad {
            yaw
        } else {
            0.0
        };
        out.winch_torque_nm = 0.0;
        out.active_constraints = 0;
        out.iterations = 0;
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
            tether_psi1_m2ps: finite_or_zero(self.tether.psi1(&p, &v)),
            ..FilteredCommand::default()
        }
    }
}

fn is_finite_command(c: &FilteredCommand) -> bool {
    c.accel_mps2.iter().all(|x| x.is_finite())
        && c.yaw_rad.is_finite()
        && c.winch_torque_nm.is_finite()
        && c.tether_barrier_m2.is_finite()
        && c.ground_barrier_m.is_finite()
        && c.tether_psi1_m2ps.is_finite()
}
