//! The speed row keeps the vehicle at or below the envelope speed, where the tether and ground
//! rows are proven feasible, and gives way to them where all rows together have no solution.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;

/// Pushes a point mass with a first-order inner loop (time constant `lag_s`) by a constant
/// `push` from near the winch for `duration_s`; returns the highest speed, and how many answers
/// had the speed row active.
fn push(config: FilterConfig, lag_s: f64, push: Vector3<f64>, duration_s: f64) -> (f64, usize) {
    let mut filter = SafetyFilter::new(config).unwrap();
    let (mut p, mut v, mut a) = (
        Vector3::new(0.0, 0.0, 3.0),
        Vector3::zeros(),
        Vector3::zeros(),
    );
    let (mut top, mut speed_active) = (0.0f64, 0);
    for k in 0..(duration_s / DT_S) as usize {
        let stamp_ns = 1_000_000_000 + k as u64 * 1_000_000;
        let state = VehicleState {
            stamp_ns,
            position_m: p.into(),
            velocity_mps: v.into(),
            tether_length_m: p.norm(),
            ..VehicleState::default()
        };
        let nominal = NominalCommand {
            stamp_ns,
            accel_mps2: push.into(),
            ..NominalCommand::default()
        };
        let out = filter.filter(&state, &nominal);
        assert!(
            !matches!(FilterOutcome::of(&out), FilterOutcome::Fallback(_)),
            "{out:?}"
        );
        speed_active += usize::from(out.active_constraints & constraint_bit::SPEED != 0);
        a += (Vector3::from(out.accel_mps2) - a) * (DT_S / lag_s);
        v += a * DT_S;
        p += v * DT_S;
        top = top.max(v.norm());
    }
    (top, speed_active)
}

#[test]
fn a_steady_push_is_held_at_the_envelope_speed_through_the_lag() {
    let mut cfg = FilterConfig::default();
    cfg.barrier.envelope_speed_mps = Some(2.0);
    cfg.solver.time_limit_us = 1_000_000;
    // 3 m/s² outward for 3 s: 9 m/s unfiltered, and the braking curve alone would allow
    // about 5 m/s at 5 m from the winch.
    let (top, active) = push(cfg.clone(), 0.03, Vector3::new(3.0, 0.0, 0.0), 3.0);
    assert!(top <= 2.0 * 1.005, "highest speed {top} m/s");
    assert!(
        top > 1.9,
        "held near the limit, not far below it: {top} m/s"
    );
    assert!(active > 500, "the speed row bound {active} answers");
    // With the lag the row's rate allows for (50 ms), still no overshoot.
    let (top, _) = push(cfg, 0.05, Vector3::new(0.0, 3.0, 0.0), 3.0);
    assert!(top <= 2.0 * 1.005, "highest speed {top} m/s at 50 ms");
}

#[test]
fn where_the_rows_have_no_common_solution_the_speed_row_gives_way_and_says_so() {
    // High on the sphere, descending at the envelope speed right after a reset of the observer:
    // the robust speed row asks for more upward braking than the tether row allows outward.
    let state = VehicleState {
        position_m: [3.4936, 3.0194, 11.4048],
        velocity_mps: [-0.8374, -0.7299, -2.7905],
        tether_length_m: 12.74,
        tether_tension_n: 2.52,
        ..VehicleState::default()
    };
    assert_speed_row_gives_way(FilterConfig::default(), &state, [8.29, 10.34, 12.51]);
}

/// `cfg`'s answer to `state` and the nominal `accel`: modified, flagged `SPEED_RELAXED`, and
/// within the tether and ground rows.
fn assert_speed_row_gives_way(mut cfg: FilterConfig, state: &VehicleState, accel: [f64; 3]) {
    cfg.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let nominal = NominalCommand {
        accel_mps2: accel,
        ..NominalCommand::default()
    };
    let out = filter.filter(state, &nominal);
    assert_eq!(FilterOutcome::of(&out), FilterOutcome::Modified, "{out:?}");
    assert_ne!(out.flags & command_flags::SPEED_RELAXED, 0, "{out:?}");
    // The tether and ground rows still hold.
    let problem = filter.problem(state, &nominal);
    let u = Vector3::from(out.accel_mps2);
    for row in [0, 1] {
        assert!(problem.rows[row].residual(&u) <= 1e-6, "row {row}: {out:?}");
    }
}

#[test]
fn where_the_solver_stalls_the_speed_row_gives_way_and_a_stall_is_never_passed_through() {
    // A case proptest found (properties.rs): Clarabel alone (the fast path off) stopped without
    // an answer on it, even at 500 iterations. The stall came from the unused rows, written to
    // Clarabel as rows of zeros, which upset its equilibration; they go as rows it never meets
    // now (`qp.rs`), and it answers with every row kept, as the dual path does.
    let state = VehicleState {
        position_m: [4.733900320378021, 6.798016947574671, 6.753918258625313],
        velocity_mps: [1.6717963020742352, 1.0604912931154238, -2.2818292232028643],
        tether_length_m: 13.0,
        tether_tension_n: 1.2438073984024487,
        ..VehicleState::default()
    };
    let nominal = NominalCommand {
        accel_mps2: [1.8308918668496854, 3.983667837518909, 4.292815954295138],
        ..NominalCommand::default()
    };
    let answer = |cfg: FilterConfig| {
        let mut filter = SafetyFilter::new(cfg).unwrap();
        let out = filter.filter(&state, &nominal);
        let problem = filter.problem(&state, &nominal);
        (
            out,
            problem.max_violation(&Vector3::from(out.accel_mps2), filter.cones()),
        )
    };
    let mut clarabel_only = FilterConfig::default();
    clarabel_only.solver.fast_path = false;
    clarabel_only.solver.time_limit_us = 1_000_000;
    let (alone, _) = answer(clarabel_only.clone());
    let (default, violation) = answer(FilterConfig::default());
    for out in [&alone, &default] {
        assert_eq!(FilterOutcome::of(out), FilterOutcome::Modified, "{out:?}");
        assert_eq!(out.flags & command_flags::SPEED_RELAXED, 0, "{out:?}");
    }
    assert!(violation <= 1e-9, "{default:?}");
    let apart = (Vector3::from(alone.accel_mps2) - Vector3::from(default.accel_mps2)).norm();
    assert!(
        apart < 1e-3,
        "Clarabel and the dual path {apart} m/s² apart"
    );
    // A stall is no answer, as an infeasible problem is none: held to 5 iterations, Clarabel
    // stops short with the speed row and without it, and the answer is the solver's fallback
    // (the maximum brake), with the speed row's giving way tried and said.
    clarabel_only.solver.max_iter = 5;
    let (stalled, _) = answer(clarabel_only);
    assert_eq!(
        FilterOutcome::of(&stalled),
        FilterOutcome::Fallback(FallbackReason::SolverFailure),
        "{stalled:?}"
    );
    assert_ne!(
        stalled.flags & command_flags::SPEED_RELAXED,
        0,
        "{stalled:?}"
    );
    assert_ne!(stalled.flags & command_flags::MAX_BRAKE, 0, "{stalled:?}");
}
