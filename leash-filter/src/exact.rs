//! The exact path of the QP: answers without Clarabel where the active set is small.
//!
//! Every answer rests on one argument: the minimiser of a relaxation (the QP with some
//! constraints dropped) that satisfies every constraint of the full QP is the full QP's
//! minimiser. Two relaxations are tried:
//! - the cones dropped, one or two rows active: weighted projections onto half-spaces;
//! - with isotropic weights, the cones kept and one or two rows active:
//!   `u(λ) = P_S(u_nom − Σ λ_i·n_i)` where `P_S` is the closed-form projection onto the input
//!   set and `λ_i ≥ 0` the rows' multipliers, found by bracketed root searches on the monotone
//!   `n_iᵀu(λ) − b_i` (nested for two rows).
//!
//! Anything else (three rows active, non-isotropic weights with a cone active) goes to Clarabel. The tests compare every exact answer with Clarabel's and with an independent solver.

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
    solve_rows_only(problem, weights, cones)
        .or_else(|| solve_rows_with_cones(problem, weights, cones))
}

/// Most rows tried as active in one relaxation search; more means a large active set.
const MAX_CANDIDATES: usize = 6;

/// Relaxation: the input set kept, one or two rows active (isotropic weights only, else
/// `None`).
pub fn solve_rows_with_cones(
    problem: &QpProblem,
    weights: &Vector3<f64>,
    cones: &InputCones,
) -> Option<Vector3<f64>> {
    if !(weights.x == weights.y && weights.y == weights.z) {
        return None;
    }
    let u0 = problem.nominal;
    let rows = &problem.rows[..problem.n_linear];
    let feasible = |u: &Vector3<f64>| problem.max_violation(u, cones) <= EXACT_TOL;
    let at_set = cones.project(&u0);
    if feasible(&at_set) {
        return Some(at_set);
    }
    let mut cand = [0usize; MAX_CANDIDATES];
    let mut n_cand = 0;
    for (i, row) in rows.iter().enumerate() {
        if row.residual(&at_set) > 0.0 {
            if n_cand == MAX_CANDIDATES {
                return None;
            }
            cand[n_cand] = i;
            n_cand += 1;
        }
    }
    let mut single = [None; MAX_CANDIDATES];
    for (k, &i) in cand[..n_cand].iter().enumerate() {
        single[k] = root_on_row(&rows[i], &u0, cones).map(|(_, u)| u);
        if let Some(u) = single[k].filter(|u| feasible(u)) {
            return Some(u);
        }
    }
    for (k, &i) in cand[..n_cand].iter().enumerate() {
        let Some(ui) = single[k] else { continue };
        for (j, row_j) in rows.iter().enumerate() {
            if j == i || row_j.residual(&ui) <= 0.0 {
                continue;
            }
            if let Some(u) = root_on_pair(&rows[i], row_j, &u0, cones).filter(|u| feasible(u)) {
                return Some(u);
            }
        }
    }
    None
}

/// A root of a non-increasing `f` with `f(0) > 0`, by bracket doubling and Illinois regula
/// falsi. Returns the bracket end on the feasible side (`f ≤ 0`) and its payload, or `None` if
/// no bracket is found.
fn bracketed_root<T: Copy>(mut f: impl FnMut(f64) -> (f64, T), scale: f64) -> Option<(f64, T)> {
    let (mut lo, (mut f_lo, _)) = (0.0, f(0.0));
    let mut hi = f_lo.max(1e-6) * scale;
    let (mut f_hi, mut p_hi) = f(hi);
    let mut grow = 0;
    while f_hi > 0.0 {
        grow += 1;
        if grow > 60 {
            return None;
        }
        lo = hi;
        f_lo = f_hi;
        hi *= 2.0;
        (f_hi, p_hi) = f(hi);
    }
    let mut side = 0i8;
    for _ in 0..ROOT_STEPS {
        if hi - lo <= 1e-15 * hi.max(1.0) || f_hi > -1e-13 {
            break;
        }
        let mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo);
        let mid = if mid.is_finite() && mid > lo && mid < hi {
            mid
        } else {
            0.5 * (lo + hi)
        };
        let (f_mid, p_mid) = f(mid);
        if f_mid > 0.0 {
            lo = mid;
            f_lo = f_mid;
            if side == 1 {
                f_hi *= 0.5;
            }
            side = 1;
        } else {
            hi = mid;
            f_hi = f_mid;
            p_hi = p_mid;
            if side == -1 {
                f_lo *= 0.5;
            }
            side = -1;
        }
    }
    Some((hi, p_hi))
}

/// Minimiser of ½‖u − base‖² over the input set and the half-space `row`:
/// `u(λ) = P_S(base − λ·n)`, with `λ = 0` if that already satisfies the row, else the root of
/// the non-increasing `nᵀu(λ) − b`. Returns `(λ, u)` with `u` on the feasible side.
fn root_on_row(
    row: &LinearRow,
    base: &Vector3<f64>,
    cones: &InputCones,
) -> Option<(f64, Vector3<f64>)> {
    let at0 = cones.project(base);
    if row.residual(&at0) <= 0.0 {
        return Some((0.0, at0));
    }
    let n2 = row.normal.norm_squared();
    if n2 < 1e-18 {
        return None;
    }
    bracketed_root(
        |lambda| {
            let u = cones.project(&(base - row.normal * lambda));
            (row.residual(&u), u)
        },
        1.0 / n2,
    )
}

/// Minimiser over the input set and two half-spaces with `b` active: the outer multiplier
/// `λ_b` is the root of the non-increasing `n_bᵀu − b_b`, and row `a` is solved for each `λ_b`
/// (maximising the concave dual over `λ_a` keeps the outer function monotone).
fn root_on_pair(
    a: &LinearRow,
    b: &LinearRow,
    u0: &Vector3<f64>,
    cones: &InputCones,
) -> Option<Vector3<f64>> {
    let n2 = b.normal.norm_squared();
    if n2 < 1e-18 {
        return None;
    }
    let mut inner_failed = false;
    let found = bracketed_root(
        |lambda_b| match root_on_row(a, &(u0 - b.normal * lambda_b), cones) {
            Some((_, u)) => (b.residual(&u), u),
            None => {
                inner_failed = true;
                (-1.0, Vector3::zeros())
            }
        },
        1.0 / n2,
    );
    if inner_failed {
        None
    } else {
        found.map(|(_, u)| u)
    }
}

/// The relaxation that drops the cones and keeps one or two rows active (weighted projections).
pub fn solve_rows_only(
    problem: &QpProblem,
    weights: &Vector3<f64>,
    cones: &InputCones,
) -> Option<Vector3<f64>> {
    let winv = weights.map(|w| 1.0 / w);
    let u0 = problem.nominal;
    let rows = &problem.rows[..problem.n_linear];
    let feasible = |u: &Vector3<f64>| problem.max_violation(u, cones) <= EXACT_TOL;
    // Candidate rows: violated at the nominal.
    let mut cand = [0usize; MAX_CANDIDATES];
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
    for &i in &cand[..n_cand] {
        let Some(ui) = project(&rows[i]) else {
            continue;
        };
        for (j, r) in rows.iter().enumerate() {
            if j != i && r.residual(&ui) > 0.0 {
                let u = pair_with(i, j);
                if u.is_some() {
                    return u;
                }
            }
        }
    }
    None
}
