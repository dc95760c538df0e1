//! The exact path of the QP: answers without Clarabel where the active set is small.
//!
//! Every answer rests on one argument: the minimiser of a relaxation (the QP with some
//! constraints dropped) that satisfies every constraint of the full QP is the full QP's
//! minimiser. Two relaxations are tried:
//! - the cones dropped, one or two rows active: weighted projections onto half-spaces;
//! - with isotropic weights, all rows but one dropped, the cones kept: `u(λ) = P_S(u_nom − λ·n)`
//!   where `P_S` is the closed-form projection onto the input set and `λ ≥ 0` the row's
//!   multiplier, found by a bracketed root search on the monotone `nᵀu(λ) − b`.
//!
//! Anything else (two rows and a cone active, non-isotropic weights with a cone active) goes to
//! Clarabel. The tests compare every exact answer with Clarabel's and with an independent solver.

use crate::barrier::LinearRow;
use crate::qp::{InputCones, QpProblem};
use nalgebra::{Matrix2, Vector2, Vector3};

/// An exact answer is accepted when no constraint is violated by more than this, m/s²
/// (rounding of the closed forms; Clarabel's answers are held to `VERIFY_TOL`).
pub const EXACT_TOL: f64 = 1e-9;

/// Root-search steps for the row multiplier; each is one closed-form projection (~20 ns).
const ROOT_STEPS: usize = 100;

/// Exact minimiser of the QP if a small active set explains it, else `None`.
pub fn solve_exact(
    problem: &QpProblem,
    weights: &Vector3<f64>,
    cones: &InputCones,
) -> Option<Vector3<f64>> {
    if let Some(u) = solve_rows_only(problem, weights, cones) {
        return Some(u);
    }
    let isotropic = weights.x == weights.y && weights.y == weights.z;
    if isotropic {
        solve_one_row_with_cones(problem, cones)
    } else {
        None
    }
}

/// Relaxation: the input set kept, at most one row active.
fn solve_one_row_with_cones(problem: &QpProblem, cones: &InputCones) -> Option<Vector3<f64>> {
    let u0 = problem.nominal;
    let rows = &problem.rows[..problem.n_linear];
    let feasible = |u: &Vector3<f64>| problem.max_violation(u, cones) <= EXACT_TOL;
    let at_set = cones.project(&u0);
    if feasible(&at_set) {
        return Some(at_set);
    }
    for row in rows {
        if row.residual(&at_set) <= 0.0 {
            continue;
        }
        if let Some(u) = root_on_row(row, &u0, cones).filter(|u| feasible(u)) {
            return Some(u);
        }
    }
    None
}

/// Minimiser of ½‖u − u0‖² over the input set and the half-space `row`, with the row active:
/// `u(λ) = P_S(u0 − λ·n)`, `φ(λ) = nᵀu(λ) − b` is non-increasing; find its root with a bracket
/// and return the point on the feasible side of it.
fn root_on_row(row: &LinearRow, u0: &Vector3<f64>, cones: &InputCones) -> Option<Vector3<f64>> {
    let n2 = row.normal.norm_squared();
    if n2 < 1e-18 {
        return None;
    }
    let at = |lambda: f64| cones.project(&(u0 - row.normal * lambda));
    let phi = |u: &Vector3<f64>| row.residual(u);
    let (mut lo, mut phi_lo) = (0.0, phi(&at(0.0)));
    let mut hi = phi_lo.max(1e-6) / n2;
    let mut u_hi = at(hi);
    let mut phi_hi = phi(&u_hi);
    let mut grow = 0;
    while phi_hi > 0.0 {
        // The row cannot be met inside the input set this way: leave it to Clarabel.
        grow += 1;
        if grow > 60 {
            return None;
        }
        lo = hi;
        phi_lo = phi_hi;
        hi *= 2.0;
        u_hi = at(hi);
        phi_hi = phi(&u_hi);
    }
    // Illinois regula falsi on [lo, hi] with φ(lo) > 0 ≥ φ(hi).
    let mut side = 0i8;
    for _ in 0..ROOT_STEPS {
        if hi - lo <= 1e-15 * hi.max(1.0) || phi_hi > -1e-13 {
            break;
        }
        let mid = (lo * phi_hi - hi * phi_lo) / (phi_hi - phi_lo);
        let mid = if mid.is_finite() && mid > lo && mid < hi {
            mid
        } else {
            0.5 * (lo + hi)
        };
        let u_mid = at(mid);
        let phi_mid = phi(&u_mid);
        if phi_mid > 0.0 {
            lo = mid;
            phi_lo = phi_mid;
            if side == 1 {
                phi_hi *= 0.5;
            }
            side = 1;
        } else {
            hi = mid;
            u_hi = u_mid;
            phi_hi = phi_mid;
            if side == -1 {
                phi_lo *= 0.5;
            }
            side = -1;
        }
    }
    Some(u_hi)
}

/// The relaxation that drops the cones and keeps one or two rows active (weighted projections).
fn solve_rows_only(
    problem: &QpProblem,
    weights: &Vector3<f64>,
    cones: &InputCones,
) -> Option<Vector3<f64>> {
    let winv = weights.map(|w| 1.0 / w);
    let u0 = problem.nominal;
    let rows = &problem.rows[..problem.n_linear];
    let feasible = |u: &Vector3<f64>| problem.max_violation(u, cones) <= EXACT_TOL;
    // Candidate rows: violated at the nominal. More than two means the active set is large.
    let mut cand = [0usize; 2];
    let mut n_cand = 0;
    for (i, r) in rows.iter().enumerate() {
        if r.residual(&u0) > 0.0 {
            if n_cand == cand.len() {
                return None;
            }
            cand[n_cand] = i;
            n_cand += 1;
        }
    }
    if n_cand == 0 {
        return None;
    }
    // One active row: weighted projection onto the half-space.
    let project = |r: &LinearRow| {
        let wa = r.normal.component_mul(&winv);
        let denom = r.normal.dot(&wa);
        (denom > 1e-12).then(|| u0 - wa * (r.residual(&u0) / denom))
    };
    for &i in &cand[..n_cand] {
        if let Some(u) = project(&rows[i]).filter(|u| feasible(u)) {
            return Some(u);
        }
    }
    // Two active rows: the candidates, or one candidate with the row its projection violates.
    let pair_with = |i: usize, j: usize| -> Option<Vector3<f64>> {
        let (a, b) = (&rows[i], &rows[j]);
        let wa = a.normal.component_mul(&winv);
        let wb = b.normal.component_mul(&winv);
        let g = Matrix2::new(
            a.normal.dot(&wa),
            a.normal.dot(&wb),
            b.normal.dot(&wa),
            b.normal.dot(&wb),
        );
        let rhs = Vector2::new(a.residual(&u0), b.residual(&u0));
        let det = g.determinant();
        if det.abs() < 1e-12 * (1.0 + g.norm_squared()) {
            return None;
        }
        let lambda = g.try_inverse()? * rhs;
        if lambda.x < 0.0 || lambda.y < 0.0 {
            return None;
        }
        let u = u0 - wa * lambda.x - wb * lambda.y;
        feasible(&u).then_some(u)
    };
    if n_cand == 2 {
        return pair_with(cand[0], cand[1]);
    }
    let i = cand[0];
    let ui = project(&rows[i])?;
    for (j, r) in rows.iter().enumerate() {
        if j != i && r.residual(&ui) > 0.0 {
            let u = pair_with(i, j);
            if u.is_some() {
                return u;
            }
        }
    }
    None
}
