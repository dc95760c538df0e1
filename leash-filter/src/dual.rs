//! The dual path of the QP: a certified answer without Clarabel for any small active set, cones
//! and the drum's variable included, or a certificate that the rows and cones have no common
//! point.
//!
//! With isotropic weights the QP is a projection. Scaling the drum's acceleration by
//! `k = √(w_drum / w)` makes it one in `z = (u, k·a_w)`: minimise `½‖z − z₀‖²` over
//! `z ∈ C = S × [k·lo, k·hi]` (`S` the input set, `[lo, hi]` the drum's interval) and the rows
//! `mᵢᵀz ≤ bᵢ`, `mᵢ = (nᵢ, cᵢ/k)`. Dualising the rows alone,
//! `z(λ) = P_C(z₀ − Σ λᵢ·mᵢ)` with `P_C` in closed form.
//!
//! **What an answer rests on.** Whatever found them, multipliers `λ ≥ 0` with `z = z(λ)`,
//! every row met (`gᵢ = mᵢᵀz − bᵢ ≤ tol`) and every row with `λᵢ > 0` binding (`|gᵢ| ≤ tol`)
//! make `z` the minimiser: `z` minimises `½‖z − z₀‖² + λᵀ(Mz − b)` over `C` (that is what the
//! projection computes), and for every feasible `z'` that Lagrangian is at most the objective,
//! so `z` costs at most `Σ λᵢ·|gᵢ|` more than the optimum. **Infeasibility** rests on a Farkas
//! certificate: `λ ≥ 0` with `min_{z∈C} λᵀ(Mz − b) > 0`, computed with the support function of
//! `C` in closed form. The search for `λ` (Newton's method on the active rows' equations,
//! with the projection's Jacobian) only proposes; the checks decide, and anything unchecked
//! goes to Clarabel.

use crate::qp::{InputCones, MAX_LINEAR_ROWS, QpProblem, TiltRegime};
use nalgebra::{Cholesky, Matrix3, Matrix4, U4, Vector3, Vector4};

/// An answer is accepted when no row is violated and no active row is off binding by more
/// than this, m/s² (as the exact path's [`crate::exact::EXACT_TOL`]).
pub const DUAL_TOL: f64 = 1e-9;

/// Newton's steps before the path gives the problem to Clarabel.
const STEPS: usize = 50;

/// Share of the identity added to a singular Jacobian.
const REGULARISE: f64 = 1e-2;

/// Halvings of a step before it is taken as it is.
const BACKTRACKS: usize = 30;

/// A row joins the active ones before they converge when it is violated by more than this
/// many times their largest residual.
const EAGER: f64 = 10.0;

/// The rows of a certificate are bits of a `u64`.
const _: () = assert!(MAX_LINEAR_ROWS <= 64);

/// Most rows active at once: the dimension of `z`.
const MAX_ACTIVE: usize = 4;

/// What the dual path concludes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DualAnswer {
    /// The certified minimiser.
    Solved {
        /// The vehicle's acceleration, m/s².
        u: Vector3<f64>,
        /// The drum's acceleration, m/s² (0 without a drum).
        drum_mps2: f64,
    },
    /// A Farkas certificate shows the rows and cones have no common point.
    Infeasible {
        /// Bit `i` set for each row the certificate uses (`λᵢ > 0`): with any other row
        /// dropped or changed, the certificate still holds.
        rows: u64,
    },
}

/// The problem lifted to `z = (u, k·a_w)`.
struct Lifted<'a> {
    cones: &'a InputCones,
    m: [Vector4<f64>; MAX_LINEAR_ROWS],
    b: [f64; MAX_LINEAR_ROWS],
    n: usize,
    z0: Vector4<f64>,
    s_lo: f64,
    s_hi: f64,
    k: f64,
}

impl Lifted<'_> {
    fn project(&self, y: &Vector4<f64>) -> Vector4<f64> {
        let u = self.cones.project(&y.xyz());
        Vector4::new(u.x, u.y, u.z, y.w.clamp(self.s_lo, self.s_hi))
    }

    /// The projection's Jacobian at `y` (one-sided at a kink).
    fn jacobian(&self, y: &Vector4<f64>) -> Matrix4<f64> {
        let ju = self.cones.projection_jacobian(&y.xyz());
        let js = if y.w > self.s_lo && y.w < self.s_hi {
            1.0
        } else {
            0.0
        };
        let mut j = Matrix4::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&ju);
        j[(3, 3)] = js;
        j
    }

    fn residual(&self, i: usize, z: &Vector4<f64>) -> f64 {
        self.m[i].dot(z) - self.b[i]
    }

    /// `z(λ)` for `λ` nonzero on `w` only, with the point it projects.
    fn point(&self, lambda: &[f64; MAX_LINEAR_ROWS], w: &[usize]) -> (Vector4<f64>, Vector4<f64>) {
        let mut y = self.z0;
        for &i in w {
            y -= self.m[i] * lambda[i];
        }
        (y, self.project(&y))
    }

    /// The dual function at `λ` (nonzero on `w` only, `z = z(λ)`): the Lagrangian at `z`.
    fn dual_value(&self, lambda: &[f64; MAX_LINEAR_ROWS], w: &[usize], z: &Vector4<f64>) -> f64 {
        let mut d = 0.5 * (z - self.z0).norm_squared();
        for &i in w {
            d += lambda[i] * self.residual(i, z);
        }
        d
    }

    /// `min_{z∈C} yᵀz`.
    fn min_over_set(&self, y: &Vector4<f64>) -> f64 {
        let s = (self.s_lo * y.w).min(self.s_hi * y.w);
        -self.cones.support(&-y.xyz()) + s
    }

    /// The infeasibility `λ ≥ 0` certifies, if it does: no `z ∈ C` meets every row.
    fn farkas(&self, lambda: &[f64; MAX_LINEAR_ROWS]) -> Option<DualAnswer> {
        let mut y = Vector4::zeros();
        let (mut lb, mut scale, mut rows) = (0.0, 0.0, 0u64);
        for (i, &l) in lambda.iter().enumerate().take(self.n) {
            if !l.is_finite() || l < 0.0 {
                return None;
            }
            if l > 0.0 {
                rows |= 1 << i;
            }
            y += self.m[i] * l;
            lb += l * self.b[i];
            scale += l * (1.0 + self.b[i].abs());
        }
        (scale > 0.0 && self.min_over_set(&y) - lb > 1e-9 * scale)
            .then_some(DualAnswer::Infeasible { rows })
    }
}

/// The dual path's answer, or `None` where it cannot certify one (Clarabel decides).
pub fn solve_dual(
    problem: &QpProblem,
    weights: &Vector3<f64>,
    cones: &InputCones,
) -> Option<DualAnswer> {
    if !(weights.x == weights.y && weights.y == weights.z && weights.x > 0.0) {
        return None;
    }
    let (k, s0, s_lo, s_hi) = match problem.drum {
        None => (1.0, 0.0, 0.0, 0.0),
        Some(d) => {
            let k = (d.weight / weights.x).sqrt();
            let (lo, hi) = d.interval_mps2;
            if !(k > 0.0 && k.is_finite() && lo <= hi) {
                return None;
            }
            (k, k * d.nominal_mps2, k * lo, k * hi)
        }
    };
    let u0 = problem.nominal;
    let mut lifted = Lifted {
        cones,
        m: [Vector4::zeros(); MAX_LINEAR_ROWS],
        b: [0.0; MAX_LINEAR_ROWS],
        n: problem.n_linear,
        z0: Vector4::new(u0.x, u0.y, u0.z, s0),
        s_lo,
        s_hi,
        k,
    };
    for i in 0..problem.n_linear {
        let (row, c) = (&problem.rows[i], problem.winch[i]);
        lifted.m[i] = Vector4::new(row.normal.x, row.normal.y, row.normal.z, c / k);
        lifted.b[i] = row.bound;
    }
    // A row that is not finite is met by no comparison: no certificate rests on it.
    let finite = |v: &Vector4<f64>| v.iter().all(|x| x.is_finite());
    if !finite(&lifted.z0)
        || !(0..lifted.n).all(|i| finite(&lifted.m[i]) && lifted.b[i].is_finite())
    {
        return None;
    }
    newton(&lifted).map(|answer| match answer {
        DualAnswer::Solved { u, drum_mps2 } => DualAnswer::Solved {
            u,
            drum_mps2: drum_mps2 / lifted.k,
        },
        infeasible => infeasible,
    })
}

/// Newton's method on the active rows' equations `g_W(λ) = 0`, adding the most violated row
/// when they hold and dropping a row whose multiplier reaches zero. Its answers are checked
/// by [`certified`]; `Solved`'s `drum_mps2` is still `k·a_w`.
fn newton(p: &Lifted) -> Option<DualAnswer> {
    let mut lambda = [0.0; MAX_LINEAR_ROWS];
    let mut w = [0usize; MAX_ACTIVE];
    let mut n_w = 0;
    let mut tested_at = 0.0;
    let (mut y, mut z) = p.point(&lambda, &[]);
    for step in 0..STEPS {
        // Where the rows have no common point the dual grows without bound, along a
        // direction that soon certifies it: tested on the way, not only at the end.
        // It is tested whenever the multipliers have doubled since the last test.
        let size: f64 = w[..n_w].iter().map(|&i| lambda[i]).sum();
        if step >= 2 && size > 2.0 * tested_at {
            if let Some(infeasible) = p.farkas(&lambda) {
                return Some(infeasible);
            }
            tested_at = size;
        }
        let mut off = 0.0f64;
        for &i in &w[..n_w] {
            off = off.max(p.residual(i, &z).abs());
        }
        let mut worst = None;
        let mut worst_g = DUAL_TOL;
        for i in 0..p.n {
            let g = p.residual(i, &z);
            if g > worst_g && !w[..n_w].contains(&i) {
                worst_g = g;
                worst = Some(i);
            }
        }
        if off <= 0.1 * DUAL_TOL {
            match worst {
                None => return certified(p, &lambda, &w[..n_w], &z),
                Some(_) if n_w == MAX_ACTIVE => return p.farkas(&lambda),
                Some(i) => {
                    w[n_w] = i;
                    n_w += 1;
                }
            }
        } else if let Some(i) = worst.filter(|_| worst_g > EAGER * off && n_w < MAX_ACTIVE) {
            // A row violated far more than the active rows are off binding joins them now,
            // rather than after they converge.
            w[n_w] = i;
            n_w += 1;
        }
        // The Newton step: (M_W J M_Wᵀ) Δ = g_W, padded to 4×4 by the identity.
        let j = p.jacobian(&y);
        let mut rhs = Vector4::zeros();
        for a in 0..n_w {
            rhs[a] = p.residual(w[a], &z);
        }
        let system = |j: &Matrix4<f64>| {
            let mut g = Matrix4::identity();
            for a in 0..n_w {
                let jm = j * p.m[w[a]];
                for b in 0..n_w {
                    g[(b, a)] = p.m[w[b]].dot(&jm);
                }
            }
            g
        };
        let mut g = system(&j);
        let mut factor = well_conditioned(&g, n_w);
        if factor.is_none() {
            // Where the projection is flat along a row (a point pushed further out along the
            // ball's radius stays where it is), its one-sided Jacobian cannot move the row:
            // part of the identity's, the Jacobian inside the set, crosses the flat stretch.
            g = system(&(j + (Matrix4::identity() - j) * REGULARISE));
            factor = well_conditioned(&g, n_w);
        }
        let Some(delta) = factor
            .map(|f| f.solve(&rhs))
            .filter(|d| d.iter().all(|x| x.is_finite()))
        else {
            // Rows the projection cannot move apart: a null direction of G with multipliers of
            // one sign, pushed far, is the candidate Farkas certificate.
            let v = null_direction(&g);
            if let Some(infeasible) = farkas_along_null(p, &lambda, &w[..n_w], &v) {
                return Some(infeasible);
            }
            // Otherwise the active rows depend on each other where the point is (more rows
            // than the set leaves directions, as four rows with the drum's variable fixed):
            // along the null direction the point stays and the dual rises with the rows'
            // residuals, until a multiplier reaches zero and its row leaves the active ones.
            let d_now = p.dual_value(&lambda, &w[..n_w], &z);
            let ascent: f64 = (0..n_w).map(|a| v[a] * rhs[a]).sum();
            let sign = if ascent >= 0.0 { 1.0 } else { -1.0 };
            let mut t_max = f64::INFINITY;
            let mut blocking = None;
            for a in 0..n_w {
                let va = sign * v[a];
                if va < 0.0 && lambda[w[a]] / -va < t_max {
                    t_max = lambda[w[a]] / -va;
                    blocking = Some(a);
                }
            }
            let b = blocking?;
            let mut trial = lambda;
            for a in 0..n_w {
                trial[w[a]] = (lambda[w[a]] + t_max * sign * v[a]).max(0.0);
            }
            trial[w[b]] = 0.0;
            let (y_t, z_t) = p.point(&trial, &w[..n_w]);
            if p.dual_value(&trial, &w[..n_w], &z_t) < d_now - 1e-13 * (1.0 + d_now.abs()) {
                return None;
            }
            (lambda, y, z) = (trial, y_t, z_t);
            w[b] = w[n_w - 1];
            n_w -= 1;
            continue;
        };
        let mut t_max = 1.0;
        let mut blocking = None;
        for a in 0..n_w {
            if lambda[w[a]] + delta[a] < 0.0 {
                let ta = lambda[w[a]] / -delta[a];
                if ta < t_max {
                    t_max = ta;
                    blocking = Some(a);
                }
            }
        }
        // Backtracking on the concave dual keeps every step an ascent (Newton's full step
        // alone cycles across the projection's kinks).
        let d_now = p.dual_value(&lambda, &w[..n_w], &z);
        let slope: f64 = (0..n_w).map(|a| rhs[a] * delta[a]).sum();
        // Within rounding of the dual's value (near the answer the ascent is below it).
        let rounding = 1e-13 * (1.0 + d_now.abs());
        let mut t = t_max;
        let mut trial = lambda;
        for _ in 0..BACKTRACKS {
            for a in 0..n_w {
                trial[w[a]] = (lambda[w[a]] + t * delta[a]).max(0.0);
            }
            (y, z) = p.point(&trial, &w[..n_w]);
            if p.dual_value(&trial, &w[..n_w], &z) >= d_now + 1e-4 * t * slope.max(0.0) - rounding {
                break;
            }
            t *= 0.5;
            blocking = None;
        }
        lambda = trial;
        if let Some(a) = blocking {
            lambda[w[a]] = 0.0;
            w[a] = w[n_w - 1];
            n_w -= 1;
        }
    }
    p.farkas(&lambda)
}

/// The Cholesky factor of the active rows' matrix (symmetric, positive semidefinite, the
/// identity past `n_w`), unless it is nearly singular relative to its scale.
fn well_conditioned(g: &Matrix4<f64>, n_w: usize) -> Option<Cholesky<f64, U4>> {
    let scale = (0..n_w).map(|a| g[(a, a)]).fold(1.0f64, f64::max);
    g.cholesky().filter(|l| {
        let l = l.l_dirty();
        (0..n_w).all(|a| l[(a, a)] * l[(a, a)] > 1e-10 * scale)
    })
}

/// The eigenvector of `g`'s smallest eigenvalue (`g` symmetric: the active rows' matrix).
fn null_direction(g: &Matrix4<f64>) -> Vector4<f64> {
    let eig = g.symmetric_eigen();
    let (mut k_min, mut e_min) = (0, f64::INFINITY);
    for (k, &e) in eig.eigenvalues.iter().enumerate() {
        if e < e_min {
            (k_min, e_min) = (k, e);
        }
    }
    eig.eigenvectors.column(k_min).into_owned()
}

/// Tries `v` (a null direction of the active rows' matrix), with one sign on the active rows,
/// as the direction of a Farkas certificate, alone and added far to `lambda`.
fn farkas_along_null(
    p: &Lifted,
    lambda: &[f64; MAX_LINEAR_ROWS],
    w: &[usize],
    v: &Vector4<f64>,
) -> Option<DualAnswer> {
    if w.is_empty() {
        return None;
    }
    let sign = if v.iter().take(w.len()).sum::<f64>() >= 0.0 {
        1.0
    } else {
        -1.0
    };
    let big = 1e3 * (1.0 + w.iter().map(|&i| lambda[i]).sum::<f64>());
    let mut alone = [0.0; MAX_LINEAR_ROWS];
    let mut far = *lambda;
    for (a, &i) in w.iter().enumerate() {
        let va = (sign * v[a]).max(0.0);
        alone[i] = va;
        far[i] += big * va;
    }
    p.farkas(&alone).or_else(|| p.farkas(&far))
}

/// The answer at `z = z(λ)` if the conditions of the module's argument hold.
fn certified(
    p: &Lifted,
    lambda: &[f64; MAX_LINEAR_ROWS],
    w: &[usize],
    z: &Vector4<f64>,
) -> Option<DualAnswer> {
    if !z.iter().all(|x| x.is_finite()) {
        return None;
    }
    for (i, &l) in lambda.iter().enumerate().take(p.n) {
        let g = p.residual(i, z);
        if g.is_nan() || g > DUAL_TOL {
            return None;
        }
        if l.is_nan() || l < 0.0 || (l > 0.0 && (g < -DUAL_TOL || !w.contains(&i))) {
            return None;
        }
    }
    let u = z.xyz();
    if p.cones.thrust_residual(&u) > DUAL_TOL || p.cones.tilt_residual(&u) > DUAL_TOL {
        return None;
    }
    Some(DualAnswer::Solved { u, drum_mps2: z.w })
}

impl InputCones {
    /// Jacobian of [`InputCones::project`] at `u` (one-sided where the projection has a kink):
    /// the identity inside the set; `(R/‖x‖)(I − x̂x̂ᵀ)` on the thrust ball; `ddᵀ + (α·sin/h)
    /// e_θe_θᵀ` on the tilt cone's side (`d` its generator in `x`'s azimuth, `α = dᵀx`, `h` the
    /// horizontal distance from the axis, `e_θ` the horizontal normal to `d`), and the ball's
    /// after it where both bind; zero at the apex.
    pub fn projection_jacobian(&self, u: &Vector3<f64>) -> Matrix3<f64> {
        let x = u + Vector3::z() * self.gravity_mps2;
        let (q, jc) = match self.tilt_regime(&x) {
            TiltRegime::Inside => (x, Matrix3::identity()),
            TiltRegime::Side {
                generator: d,
                along,
                h,
                sin,
            } => {
                let e = Vector3::new(-x.y / h, x.x / h, 0.0);
                (
                    d * along,
                    d * d.transpose() + e * e.transpose() * (along * sin / h),
                )
            }
            TiltRegime::Apex => return Matrix3::zeros(),
        };
        let r = q.norm();
        if r > self.thrust_max_mps2 {
            let qh = q / r;
            (Matrix3::identity() - qh * qh.transpose()) * (self.thrust_max_mps2 / r) * jc
        } else {
            jc
        }
    }

    /// Support function of the input set, `max_{u∈S} yᵀu`, closed form: the ball's point along
    /// `y` where `y` lies in the tilt cone, else the nearest generator's point on the ball, or
    /// the apex where `y` points away from every generator.
    pub fn support(&self, y: &Vector3<f64>) -> f64 {
        let apex = -self.gravity_mps2 * y.z;
        let (h, s) = (y.xy().norm(), y.z);
        if h <= self.tan_tilt * s {
            return apex + self.thrust_max_mps2 * y.norm();
        }
        let (cos, sin) = self.tilt_cos_sin();
        apex + self.thrust_max_mps2 * (h * sin + s * cos).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cones() -> InputCones {
        InputCones {
            gravity_mps2: 9.81,
            thrust_max_mps2: 19.62,
            tan_tilt: 35f64.to_radians().tan(),
        }
    }

    #[test]
    fn the_projection_jacobian_matches_finite_differences_in_each_regime() {
        let c = cones();
        // Inside, on the ball, on the cone's side, on both, at the apex.
        for u in [
            Vector3::new(0.5, -0.3, 1.0),
            Vector3::new(1.0, 0.5, 15.0),
            Vector3::new(9.0, 4.0, -3.0),
            Vector3::new(30.0, -20.0, 10.0),
            Vector3::new(0.5, 0.5, -25.0),
        ] {
            let j = c.projection_jacobian(&u);
            for col in 0..3 {
                let mut e = Vector3::zeros();
                e[col] = 1e-6;
                let fd = (c.project(&(u + e)) - c.project(&(u - e))) / 2e-6;
                assert!(
                    (j.column(col) - fd).norm() < 1e-5,
                    "at {u}: column {col} {} against {fd}",
                    j.column(col)
                );
            }
        }
    }

    #[test]
    fn the_support_function_bounds_the_set_and_is_attained() {
        let c = cones();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..2000 {
            let y = Vector3::new(next(), next(), next());
            let sigma = c.support(&y);
            // Every projected point is in the set, so none may go past the support value, and
            // a point far along y projects to where it is attained (up to the sampling).
            let far = c.project(&(y * 1e9));
            assert!(
                (y.dot(&far) - sigma).abs() <= 1e-6 * (1.0 + sigma.abs()),
                "{y}"
            );
            for _ in 0..20 {
                let p = c.project(&(Vector3::new(next(), next(), next()) * 40.0));
                assert!(y.dot(&p) <= sigma + 1e-9, "{y} at {p}");
            }
        }
    }

    fn problem(nominal: Vector3<f64>, rows: &[(Vector3<f64>, f64)]) -> QpProblem {
        use crate::barrier::LinearRow;
        let mut p = QpProblem {
            nominal,
            rows: [LinearRow::SLACK; MAX_LINEAR_ROWS],
            n_linear: rows.len(),
            winch: [0.0; MAX_LINEAR_ROWS],
            drum: None,
        };
        for (k, &(normal, bound)) in rows.iter().enumerate() {
            p.rows[k] = LinearRow { normal, bound };
        }
        p
    }

    #[test]
    fn rows_that_exclude_each_other_are_certified_infeasible() {
        let c = cones();
        let ones = Vector3::repeat(1.0);
        // x ≤ −1 and x ≥ 1: no common point, whatever the cones.
        let p = problem(
            Vector3::new(3.0, 0.0, 0.0),
            &[(Vector3::x(), -1.0), (-Vector3::x(), -1.0)],
        );
        assert_eq!(
            solve_dual(&p, &ones, &c),
            Some(DualAnswer::Infeasible { rows: 0b11 })
        );
        // Only the input set makes this one infeasible: z ≥ 15 m/s² is past the thrust ball's
        // top (19.62 − 9.81 = 9.81).
        let p = problem(Vector3::zeros(), &[(-Vector3::z(), -15.0)]);
        assert_eq!(
            solve_dual(&p, &ones, &c),
            Some(DualAnswer::Infeasible { rows: 0b1 })
        );
        // A hair inside the top is feasible, and the answer is the top.
        let p = problem(Vector3::zeros(), &[(-Vector3::z(), -9.80)]);
        match solve_dual(&p, &ones, &c) {
            Some(DualAnswer::Solved { u, drum_mps2 }) => {
                assert!((u - Vector3::new(0.0, 0.0, 9.80)).norm() < 1e-9, "{u}");
                assert_eq!(drum_mps2, 0.0);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn an_answer_on_a_row_and_the_ball_is_the_projection_there() {
        let c = cones();
        // Far up and out: the answer sits on the ball and on x ≤ 2, and nowhere cheaper.
        let u0 = Vector3::new(30.0, 0.0, 30.0);
        let p = problem(u0, &[(Vector3::x(), 2.0)]);
        let Some(DualAnswer::Solved { u, .. }) = solve_dual(&p, &Vector3::repeat(1.0), &c) else {
            panic!("no answer");
        };
        assert!(
            (u.x - 2.0).abs() < 1e-9 && c.thrust_residual(&u).abs() < 1e-9,
            "{u}"
        );
        // Brute force over the circle where the row and the ball meet.
        let r = (19.62f64.powi(2) - 4.0).sqrt();
        let best = (0..100_000)
            .map(|k| {
                let t = k as f64 / 100_000.0 * std::f64::consts::TAU;
                Vector3::new(2.0, r * t.cos(), r * t.sin() - 9.81)
            })
            .filter(|v| c.tilt_residual(v) <= 0.0)
            .map(|v| (v - u0).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            (u - u0).norm() <= best + 1e-6,
            "{} against {best}",
            (u - u0).norm()
        );
    }

    #[test]
    fn a_row_that_is_not_finite_gets_no_certificate() {
        let c = cones();
        for bad in [f64::NAN, f64::INFINITY] {
            let p = problem(
                Vector3::new(3.0, 0.0, 0.0),
                &[(Vector3::new(bad, 0.0, 0.0), 1.0)],
            );
            assert_eq!(solve_dual(&p, &Vector3::repeat(1.0), &c), None);
            let p = problem(Vector3::new(3.0, 0.0, 0.0), &[(Vector3::x(), bad)]);
            assert_eq!(solve_dual(&p, &Vector3::repeat(1.0), &c), None);
        }
    }
}
