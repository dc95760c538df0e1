//! The CBF-QP `min ½‖u − u_nom‖²_W` over linear barrier rows and the thrust and tilt cones,
//! solved by a Clarabel workspace built once with a fixed sparsity pattern, plus an exact
//! closed-form path for the case where no cone is active.

use crate::barrier::LinearRow;
use crate::config::MAX_KEEP_OUT_ZONES;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultInfo, DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus,
    SupportedConeT,
};
use leash_contract::constraint_bit;
use nalgebra::Vector3;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Index of the tether row among the linear rows.
pub const ROW_TETHER: usize = 0;
/// Index of the ground row.
pub const ROW_GROUND: usize = 1;
/// Index of the minimum-thrust row.
pub const ROW_MIN_THRUST: usize = 2;
/// Index of the speed row.
pub const ROW_SPEED: usize = 3;
/// Index of the tether's tension row (slack without `tether.working-load-n`).
pub const ROW_TENSION: usize = 4;
/// Index of the tangential row beside a strained tether: the vehicle's tangential speed within
/// the centripetal budget of the tension row, wherever that row is on
/// ([`crate::barrier::tangential_speed_row`]; slack without `tether.working-load-n`).
pub const ROW_TANGENT: usize = 5;
/// Index of the first keep-out row.
pub const ROW_KEEP_OUT_0: usize = 6;
/// Rows of a drum Leash commands (`tether.commands-winch`), after the keep-out rows.
pub const DRUM_ROWS: usize = 8;
/// Offsets of the drum rows from [`DrumVar::row0`]. All but [`drum_row::INWARD`] and
/// [`drum_row::FOLLOW`] (on the vehicle) are on the drum alone.
pub mod drum_row {
    /// The slack floor `T ≥ T_min` (slack without `tether.slack-floor-n`, or below the floor).
    pub const SLACK: usize = 0;
    /// The tension band's top `T ≤ T_max`.
    pub const TENSION: usize = 1;
    /// The payout speed `ℓ̇ ≤ v_max`.
    pub const PAYOUT_OUT: usize = 2;
    /// The reel-in speed `ℓ̇ ≥ −v_max`.
    pub const PAYOUT_IN: usize = 3;
    /// The torque `τ ≤ τ_max`.
    pub const TORQUE_HI: usize = 4;
    /// The torque `τ ≥ −τ_max`.
    pub const TORQUE_LO: usize = 5;
    /// On the vehicle: its inward speed within what the drum reels in, while the tether is
    /// kept taut (slack without `tether.slack-floor-n`).
    pub const INWARD: usize = 6;
    /// On the vehicle: its radial acceleration within what keeps the band's top in the drum's
    /// reach ([`crate::barrier::DrumTension::follow_radial_max_mps2`]).
    pub const FOLLOW: usize = 7;
}
/// The bound an unused row is given in Clarabel's problem, m/s²: `nᵀu ≤ 100` is never met
/// (the thrust cone keeps `‖u‖ ≤ g + thrust_max`, 29.4 m/s² on the defaults), and on the
/// scale of the problem's other data, which Clarabel's equilibration prefers (at 1000 one of
/// `tests/dual_path.rs`'s answers stopped 9e-7 outside a row).
const UNUSED_ROW_BOUND_MPS2: f64 = 100.0;

/// The normal an unused row `r` is given in Clarabel's problem: a vertex of the icosahedron,
/// a different one for each of twelve rows in a row. Two unused rows with one normal are the
/// same row twice, and with two (the tension row and the tangential row unused on the
/// defaults) Clarabel ran out of iterations projecting a nominal onto the tilt cone
/// (`tests/properties.rs`, a case kept in its regressions).
fn unused_row_normal(r: usize) -> Vector3<f64> {
    const PHI: f64 = 1.618_033_988_749_895;
    let (a, b) = (
        if r & 1 == 0 { 1.0 } else { -1.0 },
        if r & 2 == 0 { PHI } else { -PHI },
    );
    let v = match (r / 4) % 3 {
        0 => Vector3::new(0.0, a, b),
        1 => Vector3::new(a, b, 0.0),
        _ => Vector3::new(b, 0.0, a),
    };
    v.normalize()
}

/// The fraction of the step to the cones' boundary Clarabel takes, 0.95 rather than its
/// default 0.99: at 0.99, projections of a nominal far outside onto the tilt cone fell into a
/// cycle of three steps whose gap never closed (`κ/τ` stuck near 2, out of iterations even at
/// 200; `tests/properties.rs`, cases kept in its regressions, 3 runs in 20 of that test
/// failing), and at 0.95 they solve in under ten.
const MAX_STEP_FRACTION: f64 = 0.95;
/// Most linear rows.
pub const MAX_LINEAR_ROWS: usize = ROW_KEEP_OUT_0 + MAX_KEEP_OUT_ZONES + DRUM_ROWS;

/// The drum's variable of a QP for a drum Leash commands: its acceleration `a_w = ℓ̈`, m/s²
/// (positive paying out faster). Row `i` reads `nᵢᵀu + cᵢ·a_w ≤ bᵢ` with `cᵢ` =
/// [`QpProblem::winch`]`[i]`, and the objective adds `½·weight·(a_w − nominal)²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrumVar {
    /// Index of the first drum row ([`drum_row`]).
    pub row0: usize,
    /// The nominal winch torque as a drum acceleration, m/s².
    pub nominal_mps2: f64,
    /// Weight of its deviation against the vehicle's (dimensionless, > 0).
    pub weight: f64,
    /// The accelerations the rows on the drum alone allow, m/s² (lo ≤ hi: those rows are
    /// resolved in priority when they are built).
    pub interval_mps2: (f64, f64),
}

/// A constraint counts as active (binding) when its slack is below this, m/s².
pub const ACTIVE_TOL: f64 = 1e-6;
/// A solver answer is accepted when no constraint is violated by more than this, m/s².
pub const VERIFY_TOL: f64 = 1e-6;

/// How far Clarabel's answer may lie outside the input set and still be taken, projected
/// into it, m/s² (ten times [`VERIFY_TOL`]).
const CONE_POLISH_TOL: f64 = 1e-5;

/// Thrust and tilt limits as cones on the thrust acceleration `a = u + g·e3`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputCones {
    /// g, m/s².
    pub gravity_mps2: f64,
    /// ‖a‖ ≤ this, m/s².
    pub thrust_max_mps2: f64,
    /// ‖(a_x, a_y)‖ ≤ tan(tilt)·a_z.
    pub tan_tilt: f64,
}

impl InputCones {
    /// Violation of the thrust cone (positive: violated), m/s².
    pub fn thrust_residual(&self, u: &Vector3<f64>) -> f64 {
        Vector3::new(u.x, u.y, u.z + self.gravity_mps2).norm() - self.thrust_max_mps2
    }

    /// Violation of the tilt cone as a distance (positive: violated), m/s².
    pub fn tilt_residual(&self, u: &Vector3<f64>) -> f64 {
        let (cos, _) = self.tilt_cos_sin();
        (u.xy().norm() - self.tan_tilt * (u.z + self.gravity_mps2)) * cos
    }

    /// The cosine and sine of the tilt limit.
    pub(crate) fn tilt_cos_sin(&self) -> (f64, f64) {
        let cos = 1.0 / (1.0 + self.tan_tilt * self.tan_tilt).sqrt();
        (cos, self.tan_tilt * cos)
    }

    /// Where the thrust acceleration `x = u + g·e3` lies against the tilt cone, with what its
    /// projection onto the cone needs: [`InputCones::project`] and its Jacobian share it.
    pub(crate) fn tilt_regime(&self, x: &Vector3<f64>) -> TiltRegime {
        let (h, s) = (x.xy().norm(), x.z);
        if h <= self.tan_tilt * s {
            return TiltRegime::Inside;
        }
        let (cos, sin) = self.tilt_cos_sin();
        let along = h * sin + s * cos;
        if along <= 0.0 || h <= 0.0 {
            return TiltRegime::Apex;
        }
        let radial = x.xy() / h;
        TiltRegime::Side {
            generator: Vector3::new(radial.x * sin, radial.y * sin, cos),
            along,
            h,
            sin,
        }
    }

    /// Euclidean projection onto the input set (thrust ball ∩ tilt cone), closed form. Both share
    /// the apex `−g·e3`, so the projection onto their intersection is the projection onto the
    /// cone followed by the projection onto the ball.
    pub fn project(&self, u: &Vector3<f64>) -> Vector3<f64> {
        let apex = Vector3::new(0.0, 0.0, -self.gravity_mps2);
        let x = u - apex;
        let in_cone = match self.tilt_regime(&x) {
            TiltRegime::Inside => x,
            TiltRegime::Side {
                generator, along, ..
            } => generator * along,
            TiltRegime::Apex => Vector3::zeros(),
        };
        let r = in_cone.norm();
        let in_set = if r > self.thrust_max_mps2 {
            in_cone * (self.thrust_max_mps2 / r)
        } else {
            in_cone
        };
        apex + in_set
    }
}

/// Where a thrust acceleration lies against the tilt cone ([`InputCones::tilt_regime`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum TiltRegime {
    /// Inside the cone: the projection is the point itself.
    Inside,
    /// Outside, projected onto the side: `generator · along`.
    Side {
        /// The cone's unit generator in the point's azimuth.
        generator: Vector3<f64>,
        /// The point's component along it.
        along: f64,
        /// The point's horizontal distance from the axis.
        h: f64,
        /// The sine of the tilt limit.
        sin: f64,
    },
    /// Behind the apex: the projection is the apex.
    Apex,
}

/// The rows of one tick. Unused keep-out slots hold [`LinearRow::SLACK`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpProblem {
    /// Weighted target.
    pub nominal: Vector3<f64>,
    /// Linear rows; only the first `n_linear` are used.
    pub rows: [LinearRow; MAX_LINEAR_ROWS],
    /// Rows in use: [`ROW_KEEP_OUT_0`] plus the number of keep-out zones, plus [`DRUM_ROWS`]
    /// with a drum.
    pub n_linear: usize,
    /// Each row's coefficient of the drum's acceleration (all zero without a drum).
    pub winch: [f64; MAX_LINEAR_ROWS],
    /// The drum's variable, for a drum Leash commands.
    pub drum: Option<DrumVar>,
}

impl QpProblem {
    /// The problem in `u` alone with the drum's acceleration fixed at `a_w`: each row's bound
    /// less `cᵢ·a_w`, no drum variable. Without a drum, the problem itself.
    pub fn slice(&self, a_w: f64) -> QpProblem {
        let mut out = *self;
        if self.drum.is_some() {
            for (row, c) in out.rows.iter_mut().zip(&self.winch).take(self.n_linear) {
                row.bound -= c * a_w;
            }
            out.winch = [0.0; MAX_LINEAR_ROWS];
            out.drum = None;
        }
        out
    }

    /// True if some row on both the vehicle and the drum is within [`ACTIVE_TOL`] of binding
    /// at `(u, a_w)`.
    pub fn coupled_row_active(&self, u: &Vector3<f64>, a_w: f64) -> bool {
        self.rows
            .iter()
            .zip(&self.winch)
            .take(self.n_linear)
            .any(|(row, &c)| {
                c != 0.0
                    && row.normal != Vector3::zeros()
                    && row.residual(u) + c * a_w >= -ACTIVE_TOL
            })
    }

    /// Largest violation over all rows and cones of `u` (≤ 0: feasible), m/s². With a drum, of
    /// a [`QpProblem::slice`].
    pub fn max_violation(&self, u: &Vector3<f64>, cones: &InputCones) -> f64 {
        debug_assert!(
            self.drum.is_none(),
            "the violation of a drum's problem is its slice's"
        );
        let lin = self.rows[..self.n_linear]
            .iter()
            .map(|r| r.residual(u))
            .fold(f64::NEG_INFINITY, f64::max);
        lin.max(cones.thrust_residual(u))
            .max(cones.tilt_residual(u))
    }

    /// Bitmask of constraints within [`ACTIVE_TOL`] of binding at `u` and the drum's
    /// acceleration `a_w` (0 without a drum).
    pub fn active_set(&self, u: &Vector3<f64>, a_w: f64, cones: &InputCones) -> u64 {
        let mut mask = 0;
        let row0 = self.drum.map_or(usize::MAX, |d| d.row0);
        for (i, row) in self.rows[..self.n_linear].iter().enumerate() {
            if row.residual(u) + self.winch[i] * a_w >= -ACTIVE_TOL {
                mask |= match i {
                    ROW_TETHER => constraint_bit::TETHER,
                    ROW_GROUND => constraint_bit::GROUND,
                    ROW_MIN_THRUST => constraint_bit::MIN_THRUST,
                    ROW_SPEED => constraint_bit::SPEED,
                    ROW_TENSION | ROW_TANGENT => constraint_bit::TENSION,
                    k if k >= row0 => match k - row0 {
                        drum_row::SLACK | drum_row::INWARD => constraint_bit::SLACK,
                        drum_row::TENSION | drum_row::FOLLOW => constraint_bit::TENSION,
                        drum_row::PAYOUT_OUT | drum_row::PAYOUT_IN => constraint_bit::DRUM_SPEED,
                        _ => constraint_bit::DRUM_TORQUE,
                    },
                    k => constraint_bit::KEEP_OUT_0 << (k - ROW_KEEP_OUT_0),
                };
            }
        }
        if cones.thrust_residual(u) >= -ACTIVE_TOL {
            mask |= constraint_bit::THRUST_CONE;
        }
        if cones.tilt_residual(u) >= -ACTIVE_TOL {
            mask |= constraint_bit::TILT_CONE;
        }
        mask
    }
}

/// Result of one QP solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QpOutcome {
    /// A verified optimal `u`, with the interior-point iteration count (0: closed form).
    Solved {
        /// The solution, m/s².
        u: Vector3<f64>,
        /// The drum's acceleration, m/s² (0 without a drum).
        drum_mps2: f64,
        /// Interior-point iterations.
        iterations: u32,
    },
    /// The rows and cones have no common point.
    Infeasible {
        /// Iterations spent.
        iterations: u32,
    },
    /// The solver stopped without a verified answer.
    Failed {
        /// Iterations spent.
        iterations: u32,
    },
}

/// One Clarabel workspace with the fixed pattern: 3 variables (4 with a drum: its
/// acceleration), `n_linear` nonnegative rows, a 4-dimensional thrust cone and a 3-dimensional
/// tilt cone.
pub struct ClarabelQp {
    solver: DefaultSolver<f64>,
    clock: Instant,
    deadline_ns: Arc<AtomicU64>,
    time_limit_ns: u64,
    n_linear: usize,
    q: Vec<f64>,
    b: Vec<f64>,
    a_values: Vec<f64>,
    /// For each column, the index in `a_values` of each linear row's dense entry.
    a_index: [[usize; MAX_LINEAR_ROWS]; 3],
    /// With a drum: its row's index in `a_values` for each row that may carry a coefficient.
    drum_index: Option<[usize; MAX_LINEAR_ROWS]>,
}

impl std::fmt::Debug for ClarabelQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClarabelQp")
            .field("n_linear", &self.n_linear)
            .finish_non_exhaustive()
    }
}

impl ClarabelQp {
    /// Whether the last solve stopped at the wall-time limit (`solver.time-limit-us`).
    pub fn timed_out(&self) -> bool {
        self.solver.solution.status == SolverStatus::MaxTime
    }

    /// Builds the workspace once. `n_linear` is [`ROW_KEEP_OUT_0`] plus the number of keep-out
    /// zones, plus [`DRUM_ROWS`] with a drum (`drum`: its first row and weight).
    pub fn new(
        n_linear: usize,
        weights: &Vector3<f64>,
        cones: &InputCones,
        max_iter: u32,
        time_limit_s: f64,
        drum: Option<(usize, f64)>,
    ) -> Result<Self, String> {
        assert!((ROW_KEEP_OUT_0..=MAX_LINEAR_ROWS).contains(&n_linear));
        assert!(drum.is_none_or(|(row0, _)| row0 + DRUM_ROWS == n_linear));
        let m = n_linear + 7;
        let thrust0 = n_linear;
        let tilt0 = n_linear + 4;
        // Column-major pattern; every barrier row is dense (structural zeros kept) so that any
        // direction can be written into it each tick without changing the pattern.
        let mut colptr = vec![0usize];
        let mut rowval = Vec::new();
        let mut nzval = Vec::new();
        let mut a_index = [[usize::MAX; MAX_LINEAR_ROWS]; 3];
        for (col, index) in a_index.iter_mut().enumerate() {
            for (row, slot) in index.iter_mut().enumerate().take(n_linear) {
                let dense = row == ROW_TETHER || row >= ROW_SPEED;
                if dense || col == 2 {
                    *slot = nzval.len();
                    rowval.push(row);
                    nzval.push(if col == 2 { -1.0 } else { 0.0 });
                }
            }
            rowval.push(thrust0 + 1 + col);
            nzval.push(-1.0);
            if col == 2 {
                rowval.push(tilt0);
                nzval.push(-cones.tan_tilt);
            } else {
                rowval.push(tilt0 + 1 + col);
                nzval.push(-1.0);
            }
            colptr.push(nzval.len());
        }
        // The drum's column: the drum rows carry its coefficient.
        let drum_index = drum.map(|(row0, _)| {
            let mut index = [usize::MAX; MAX_LINEAR_ROWS];
            for (row, slot) in index.iter_mut().enumerate().take(n_linear).skip(row0) {
                *slot = nzval.len();
                rowval.push(row);
                nzval.push(0.0);
            }
            colptr.push(nzval.len());
            index
        });
        let n = if drum.is_some() { 4 } else { 3 };
        let a = CscMatrix::new(m, n, colptr, rowval, nzval.clone());
        let mut diag: Vec<f64> = weights.iter().copied().collect();
        diag.extend(drum.map(|(_, w)| w));
        let p = CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), diag);
        let g = cones.gravity_mps2;
        let mut b = vec![1.0; m];
        b[ROW_MIN_THRUST] = g;
        b[thrust0..thrust0 + 4].copy_from_slice(&[cones.thrust_max_mps2, 0.0, 0.0, g]);
        b[tilt0..tilt0 + 3].copy_from_slice(&[cones.tan_tilt * g, 0.0, 0.0]);
        let cone_spec = [
            SupportedConeT::NonnegativeConeT(n_linear),
            SupportedConeT::SecondOrderConeT(4),
            SupportedConeT::SecondOrderConeT(3),
        ];
        let settings: DefaultSettings<f64> = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(max_iter)
            .max_step_fraction(MAX_STEP_FRACTION)
            .build()
            .map_err(|e| e.to_string())?;
        let q = vec![0.0; n];
        let mut solver =
            DefaultSolver::new(&p, &q, &a, &b, &cone_spec, settings).map_err(|e| e.to_string())?;
        // Clarabel's own `time_limit` sums timers across solves and fires early on a reused
        // workspace, so the per-solve wall-time bound is a termination callback on our clock.
        let clock = Instant::now();
        let deadline_ns = Arc::new(AtomicU64::new(u64::MAX));
        let deadline = Arc::clone(&deadline_ns);
        solver.set_termination_callback(move |_info: &DefaultInfo<f64>| {
            clock.elapsed().as_nanos() as u64 > deadline.load(Ordering::Relaxed)
        });
        let time_limit_ns = (time_limit_s * 1e9) as u64;
        Ok(Self {
            solver,
            clock,
            deadline_ns,
            time_limit_ns,
            n_linear,
            q,
            b,
            a_values: nzval,
            a_index,
            drum_index,
        })
    }

    /// Writes this tick's data into the workspace and solves. No allocation.
    pub fn solve(
        &mut self,
        problem: &QpProblem,
        weights: &Vector3<f64>,
        cones: &InputCones,
    ) -> QpOutcome {
        debug_assert_eq!(problem.n_linear, self.n_linear);
        debug_assert_eq!(problem.drum.is_some(), self.drum_index.is_some());
        for i in 0..3 {
            self.q[i] = -weights[i] * problem.nominal[i];
        }
        if let Some(d) = problem.drum {
            self.q[3] = -d.weight * d.nominal_mps2;
        }
        for (r, row) in problem.rows[..self.n_linear].iter().enumerate() {
            // A row no `u` can violate (an unused slot, `LinearRow::SLACK`) goes to Clarabel as
            // a row it never meets: a row of zeros upsets its equilibration, and a problem whose
            // nominal command met every row strictly ran out of iterations
            // (`tests/properties.rs`, a case kept in its regressions).
            let unused = row.normal == Vector3::zeros() && problem.winch[r] == 0.0;
            let (normal, bound) = if unused {
                (unused_row_normal(r), UNUSED_ROW_BOUND_MPS2)
            } else {
                (row.normal, row.bound)
            };
            for col in 0..3 {
                let idx = self.a_index[col][r];
                if idx != usize::MAX {
                    self.a_values[idx] = normal[col];
                }
            }
            if let Some(index) = &self.drum_index {
                if index[r] != usize::MAX {
                    self.a_values[index[r]] = problem.winch[r];
                } else {
                    debug_assert_eq!(problem.winch[r], 0.0, "row {r} has no drum entry");
                }
            }
            self.b[r] = bound;
        }
        let updated = self
            .solver
            .update_q(&self.q)
            .and_then(|_| self.solver.update_A(&self.a_values))
            .and_then(|_| self.solver.update_b(&self.b));
        if updated.is_err() {
            return QpOutcome::Failed { iterations: 0 };
        }
        let now_ns = self.clock.elapsed().as_nanos() as u64;
        self.deadline_ns
            .store(now_ns.saturating_add(self.time_limit_ns), Ordering::Relaxed);
        self.solver.solve();
        let iterations = self.solver.info.iterations;
        match self.solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &self.solver.solution.x;
                // Clarabel's residuals are relative to the problem's scale: where the thrust
                // ball binds, its answer was seen 1.4e-6 m/s² outside the ball
                // (`tests/properties.rs`, a case kept in its regressions). The closed-form
                // projection onto the input set moves it by about that, into the set itself;
                // an answer it would move further is not taken, and the rows are checked after.
                let raw = Vector3::new(x[0], x[1], x[2]);
                let u = cones.project(&raw);
                let drum_mps2 = if problem.drum.is_some() { x[3] } else { 0.0 };
                if u.iter().all(|c| c.is_finite())
                    && (u - raw).norm() <= CONE_POLISH_TOL
                    && drum_mps2.is_finite()
                    && problem.slice(drum_mps2).max_violation(&u, cones) <= VERIFY_TOL
                {
                    QpOutcome::Solved {
                        u,
                        drum_mps2,
                        iterations,
                    }
                } else {
                    QpOutcome::Failed { iterations }
                }
            }
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpOutcome::Infeasible { iterations }
            }
            _ => QpOutcome::Failed { iterations },
        }
    }
}
