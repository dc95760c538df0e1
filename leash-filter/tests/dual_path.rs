//! The dual path against Clarabel on the problems the filter builds: every answer it certifies
//! is Clarabel's (no costlier, and as close as Clarabel's own tolerance explains), every
//! infeasibility it certifies Clarabel finds too, and it answers most of what the closed forms
//! of the exact path leave to Clarabel.

use leash_filter::dual::{DualAnswer, solve_dual};
use leash_filter::envelope::{
    Rng, commanded_drum, commanded_envelope_state, envelope_state, envelope_tension_at,
    nominal_command, tension_envelope_state,
};
use leash_filter::exact::solve_exact;
use leash_filter::prelude::*;
use leash_filter::qp::{QpOutcome, QpProblem};
use nalgebra::Vector3;

/// Cost of `(u, a_w)` in the problem's objective (unit vehicle weights).
fn cost(p: &QpProblem, u: &Vector3<f64>, a_w: f64) -> f64 {
    let drum = p
        .drum
        .map_or(0.0, |d| 0.5 * d.weight * (a_w - d.nominal_mps2).powi(2));
    0.5 * (u - p.nominal).norm_squared() + drum
}

#[derive(Default, Debug)]
struct Tally {
    problems: usize,
    /// Problems the nominal does not satisfy, or whose drum is coupled.
    not_trivial: usize,
    /// Of those, left to Clarabel by the exact path.
    left_by_exact: usize,
    /// Of those, answered by the dual path.
    dual_answered: usize,
    /// Problems the dual path certified infeasible (and Clarabel found so).
    dual_infeasible: usize,
    /// Dual answers where Clarabel stopped without one.
    clarabel_failed: usize,
    /// Problems the dual path left to Clarabel, by Clarabel's answer.
    missed_infeasible: usize,
    missed_solved: usize,
}

fn compare(
    config: FilterConfig,
    seed: u64,
    n: usize,
    state_of: impl Fn(&SafetyFilter, &mut Rng) -> VehicleState,
) -> Tally {
    let mut config = config;
    config.solver.time_limit_us = 1_000_000;
    let mut f = SafetyFilter::new(config).unwrap();
    let mut rng = Rng::new(seed);
    let mut t = Tally::default();
    for k in 0..n {
        let state = state_of(&f, &mut rng);
        let mut nominal = nominal_command(&mut rng);
        nominal.winch_torque_nm = ((k % 11) as f64 - 5.0) * 1.2;
        // The filter's own problem, and the problems of its relaxation stages: the speed row
        // dropped (the row sets every stage reaches).
        let full = f.problem(&state, &nominal);
        let mut relaxed = full;
        relaxed.rows[leash_filter::qp::ROW_SPEED] = leash_filter::barrier::LinearRow::SLACK;
        for p in [full, relaxed] {
            t.problems += 1;
            let weights = f.weights();
            let a_fixed = p.drum.map_or(0.0, |d| {
                let (lo, hi) = d.interval_mps2;
                d.nominal_mps2.clamp(lo, hi.max(lo))
            });
            let slice = p.slice(a_fixed);
            let trivial = p.drum.is_none_or(|d| d.nominal_mps2 == a_fixed)
                && slice.max_violation(&p.nominal, f.cones()) <= 0.0;
            if trivial {
                continue;
            }
            t.not_trivial += 1;
            let exact = solve_exact(&slice, &weights, f.cones())
                .filter(|u| !p.coupled_row_active(u, a_fixed));
            let dual = solve_dual(&p, &weights, f.cones());
            let clarabel = f.solve_clarabel(&p);
            if exact.is_none() {
                t.left_by_exact += 1;
                t.dual_answered += usize::from(dual.is_some());
            }
            match (dual, clarabel) {
                (None, QpOutcome::Infeasible { .. }) => t.missed_infeasible += 1,
                (None, QpOutcome::Solved { .. }) => t.missed_solved += 1,
                (None, _) => {}
                (Some(DualAnswer::Infeasible { rows }), QpOutcome::Infeasible { .. }) => {
                    t.dual_infeasible += 1;
                    // The rows the certificate names are infeasible by themselves.
                    let mut only = p;
                    for i in (0..p.n_linear).filter(|i| rows & (1 << i) == 0) {
                        only.rows[i] = leash_filter::barrier::LinearRow::SLACK;
                        only.winch[i] = 0.0;
                    }
                    let alone = f.solve_clarabel(&only);
                    assert!(
                        matches!(alone, QpOutcome::Infeasible { .. }),
                        "rows {rows:b} alone: {alone:?}\n{p:?}"
                    );
                }
                (Some(DualAnswer::Infeasible { .. }), other) => {
                    panic!("dual certified infeasible, Clarabel: {other:?}\n{p:?}")
                }
                (Some(DualAnswer::Solved { u, drum_mps2 }), clar) => {
                    // The answer is feasible by the filter's own check.
                    assert!(
                        p.slice(drum_mps2).max_violation(&u, f.cones()) <= 1e-9,
                        "dual answer infeasible\n{p:?}"
                    );
                    let (uc, ac) = match clar {
                        QpOutcome::Solved { u, drum_mps2, .. } => (u, drum_mps2),
                        // Clarabel stopped without a verified answer where the dual path has a
                        // certified one (checked feasible above).
                        QpOutcome::Failed { .. } => {
                            t.clarabel_failed += 1;
                            continue;
                        }
                        QpOutcome::Infeasible { .. } => {
                            panic!("a feasible dual answer where Clarabel says infeasible\n{p:?}")
                        }
                    };
                    let (cd, cc) = (cost(&p, &u, drum_mps2), cost(&p, &uc, ac));
                    // Clarabel's answer may cross its rows by its tolerance (up to
                    // `VERIFY_TOL`), and is then cheaper by about that much times the cost's
                    // slope, twice over where it crosses two rows at an angle.
                    let crossed = p.slice(ac).max_violation(&uc, f.cones()).max(0.0);
                    let drum_slope = p.drum.map_or(0.0, |d| d.weight * (ac - d.nominal_mps2));
                    let slope = (uc - p.nominal).norm().hypot(drum_slope);
                    assert!(
                        cd <= cc + 1e-7 * (1.0 + cc) + 2.0 * slope * crossed,
                        "dual cost {cd} above Clarabel's {cc} (Clarabel's violation {crossed})\n{p:?}"
                    );
                    // The cost is strongly convex (unit weights on u): the two answers lie
                    // apart by no more than Clarabel's excess cost explains, or its tolerance.
                    let explained = (2.0 * (cc - cd).max(0.0)).sqrt() + 1e-6;
                    assert!(
                        (u - uc).norm() <= explained.max(1e-3),
                        "dual {u} vs Clarabel {uc}\n{p:?}"
                    );
                }
            }
        }
    }
    t
}

#[test]
fn the_dual_path_agrees_with_clarabel_on_envelope_problems() {
    let t = compare(FilterConfig::default(), 7, 4000, envelope_state);
    eprintln!("default: {t:?}");
    assert_covers(&t, 50);
}

/// The dual path answers at least 95 % of what the closed forms leave to Clarabel, leaves
/// fewer than 1 % of those with a solution to Clarabel, and misses fewer than 1 % of all the
/// problems the nominal does not satisfy.
fn assert_covers(t: &Tally, at_least_left: usize) {
    assert!(t.left_by_exact > at_least_left, "{t:?}");
    assert!(t.dual_answered * 100 >= t.left_by_exact * 95, "{t:?}");
    assert!(t.missed_solved * 100 < t.left_by_exact, "{t:?}");
    assert!(
        (t.missed_solved + t.missed_infeasible) * 100 < t.not_trivial,
        "{t:?}"
    );
}

#[test]
fn the_dual_path_agrees_with_clarabel_with_a_commanded_drum() {
    let t = compare(
        commanded_drum(FilterConfig::default()),
        11,
        4000,
        |f, rng| commanded_envelope_state(f, rng, 30.0),
    );
    eprintln!("commanded: {t:?}");
    assert_covers(&t, 200);
    // The relaxation stages' problems include infeasible ones, and the path certifies them.
    assert!(t.dual_infeasible > 100, "{t:?}");
}

/// With the tension row of a drum Leash does not command, the tension, tangential, sphere and
/// ground rows can all bind at once, more rows than the vehicle's three directions: the path
/// leaves the dependent one and still answers.
#[test]
fn the_dual_path_agrees_with_clarabel_with_the_tension_row() {
    let mut config = FilterConfig::default();
    config.barrier.predict_delay = true;
    config.tether.working_load_n = Some(30.0);
    let t = compare(config, 13, 4000, |f, rng| {
        tension_envelope_state(f, rng, |p| envelope_tension_at(f, p))
    });
    eprintln!("tension row: {t:?}");
    assert_covers(&t, 50);
}
