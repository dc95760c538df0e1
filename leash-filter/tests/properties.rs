//! Property tests over random envelope states and random nominal commands: finiteness,
//! constraint satisfaction, passthrough of safe commands, and optimality against an independent
//! solver (Dykstra's alternating projections, which shares no code with the filter's QP).

use leash_contract::prelude::*;
use leash_filter::barrier::LinearRow;
use leash_filter::exact::solve_exact;
use leash_filter::qp::{QpOutcome, QpProblem, ROW_SPEED};
use leash_filter::validated::Validated;
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};
use nalgebra::Vector3;
use proptest::prelude::*;
use proptest::strategy::ValueTree;

/// A fresh filter per case (its own observer and workspace), from one configuration validated
/// once: deriving the gains takes 7 ms, 8000 times over.
fn filter() -> SafetyFilter {
    static VALIDATED: std::sync::OnceLock<Validated> = std::sync::OnceLock::new();
    let validated = VALIDATED.get_or_init(|| {
        let mut cfg = FilterConfig::default();
        cfg.solver.time_limit_us = 1_000_000; // wall time is not under test here
        Validated::new(cfg).unwrap()
    });
    SafetyFilter::from_validated(validated.clone()).unwrap()
}

/// States of the documented envelope, drawn component-wise and filtered.
fn envelope_state() -> impl Strategy<Value = VehicleState> {
    let f = filter();
    let (gains, tether, ground) = (*f.gains(), *f.tether_barrier(), *f.ground_barrier());
    let l = gains.l_eff_m;
    let vmax = gains.envelope_speed_mps;
    (
        (-l..l, -l..l, ground.z_min_m..l),
        (-vmax..vmax, -vmax..vmax, -vmax..vmax),
        0.0..gains.envelope_tension_n,
        any::<bool>(),
    )
        .prop_map(|((x, y, z), (vx, vy, vz), tension, slack)| VehicleState {
            position_m: [x, y, z],
            velocity_mps: [vx, vy, vz],
            tether_length_m: 13.0,
            tether_tension_n: if slack { 0.0 } else { tension },
            ..VehicleState::default()
        })
        .prop_filter("inside the envelope", move |s| {
            let p = Vector3::from(s.position_m);
            let v = Vector3::from(s.velocity_mps);
            p.norm() <= l
                && v.norm() <= vmax
                && tether.curve_margin(&p, &v) >= 0.0
                && ground.curve_margin(&p, &v) >= 0.0
        })
}

fn nominal_within(a: f64) -> impl Strategy<Value = NominalCommand> {
    (-a..a, -a..a, -a..a).prop_map(|(x, y, z)| NominalCommand {
        accel_mps2: [x, y, z],
        ..NominalCommand::default()
    })
}

/// From gentle to far past the input limits.
fn nominal() -> impl Strategy<Value = NominalCommand> {
    prop_oneof![nominal_within(6.0), nominal_within(30.0)]
}

/// Euclidean projection of `u` onto the intersection of the rows and cones (W = I), by Dykstra.
fn dykstra(problem: &QpProblem, f: &SafetyFilter) -> Vector3<f64> {
    let c = *f.cones();
    let g = c.gravity_mps2;
    let apex = Vector3::new(0.0, 0.0, -g);
    let n_sets = problem.n_linear + 2;
    let project = |i: usize, x: Vector3<f64>| -> Vector3<f64> {
        if i < problem.n_linear {
            let r = problem.rows[i];
            let n2 = r.normal.norm_squared();
            let excess = r.normal.dot(&x) - r.bound;
            if excess > 0.0 && n2 > 0.0 {
                x - r.normal * (excess / n2)
            } else {
                x
            }
        } else if i == problem.n_linear {
            let d = x - apex;
            if d.norm() > c.thrust_max_mps2 {
                apex + d * (c.thrust_max_mps2 / d.norm())
            } else {
                x
            }
        } else {
            let d = x - apex;
            let (h, s) = (d.xy().norm(), d.z);
            let theta = c.tan_tilt.atan();
            if h <= c.tan_tilt * s {
                x
            } else if c.tan_tilt * h <= -s {
                apex
            } else {
                let along = h * theta.sin() + s * theta.cos();
                let radial = if h > 0.0 {
                    d.xy() / h
                } else {
                    nalgebra::Vector2::zeros()
                };
                apex + Vector3::new(radial.x * theta.sin(), radial.y * theta.sin(), theta.cos())
                    * along
            }
        }
    };
    let mut x = problem.nominal;
    let mut incr = vec![Vector3::zeros(); n_sets];
    for _ in 0..200_000 {
        let prev = x;
        for (i, p) in incr.iter_mut().enumerate() {
            let y = project(i, x + *p);
            *p = x + *p - y;
            x = y;
        }
        if (x - prev).norm() < 1e-13 {
            break;
        }
    }
    x
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, max_global_rejects: 100_000, ..ProptestConfig::default() })]

    #[test]
    fn solved_outputs_are_finite_feasible_and_optimal(state in envelope_state(), nom in nominal()) {
        let mut f = filter();
        let out = f.filter(&state, &nom);
        prop_assert!(out.accel_mps2.iter().all(|x| x.is_finite()));
        let outcome = FilterOutcome::of(&out);
        prop_assert!(matches!(outcome, FilterOutcome::Passthrough | FilterOutcome::Modified), "{outcome:?}");
        let u = Vector3::from(out.accel_mps2);
        let mut problem = f.problem(&state, &nom);
        // The speed row gives way, flagged, only where the full problem has no answer (near
        // the envelope speed on the sphere's top, descending, it and the tether row can
        // conflict; BARRIER.md, "The speed row"): the answer is then the problem's without it.
        if out.flags & command_flags::SPEED_RELAXED != 0 {
            prop_assert!(
                !matches!(f.solve_clarabel(&problem), QpOutcome::Solved { .. }),
                "the speed row relaxed where the full problem has an answer"
            );
            problem.rows[ROW_SPEED] = LinearRow::SLACK;
        }
        prop_assert!(problem.max_violation(&u, f.cones()) <= 1e-6, "violation {}", problem.max_violation(&u, f.cones()));
        // Two independent references: Dykstra's alternating projections, and a fresh
        // interior-point solve. Where the feasible set is a thin sliver (the observer's
        // worst-case transient can leave one near full thrust) Dykstra stalls short of the
        // optimum, or outside the set; the reference is the cheaper of those that are feasible.
        let cost = |x: &Vector3<f64>| 0.5 * (x - problem.nominal).norm_squared();
        let mut candidates = vec![dykstra(&problem, &f)];
        if let QpOutcome::Solved { u, .. } = f.solve_clarabel(&problem) {
            candidates.push(u);
        }
        let reference = candidates
            .into_iter()
            .filter(|x| problem.max_violation(x, f.cones()) <= 1e-6)
            .min_by(|a, b| cost(a).total_cmp(&cost(b)));
        prop_assert!(reference.is_some(), "neither Dykstra nor Clarabel found a feasible point");
        let reference = reference.unwrap();
        // Optimality: no (nearly) feasible point has a lower cost. Dykstra converges slowly where
        // cones meet, so compare costs, which are insensitive to its residual to first order,
        // and distances with a looser bound.
        prop_assert!(cost(&u) <= cost(&reference) + 1e-6 * (1.0 + cost(&reference)),
            "filter cost {} vs Dykstra {}", cost(&u), cost(&reference));
        prop_assert!((u - reference).norm() <= 1e-3, "filter {u} vs Dykstra {reference}");
    }

    #[test]
    fn safe_nominal_commands_pass_unchanged(state in envelope_state(), scale in 0.0..1.0f64) {
        let mut f = filter();
        // Shrink a random command toward hover until it satisfies every constraint.
        let problem = f.problem(&state, &NominalCommand::default());
        let mut u = Vector3::new(3.0, -2.0, 1.5) * scale;
        while problem.max_violation(&u, f.cones()) > 0.0 {
            u *= 0.5;
            if u.norm() < 1e-9 { return Ok(()); }
        }
        let nom = NominalCommand { accel_mps2: u.into(), ..NominalCommand::default() };
        let out = f.filter(&state, &nom);
        prop_assert_eq!(out.status(), Some(CommandStatus::Passthrough));
        prop_assert!((Vector3::from(out.accel_mps2) - u).norm() <= 1e-6);
    }

    #[test]
    fn exact_fast_path_agrees_with_clarabel(state in envelope_state(), nom in nominal()) {
        let mut f = filter();
        let problem = f.problem(&state, &nom);
        if let Some(exact) = solve_exact(&problem, &f.weights(), f.cones()) {
            match f.solve_clarabel(&problem) {
                leash_filter::qp::QpOutcome::Solved { u, .. } => {
                    // Clarabel stops inside the cones by about √gap, so where a cone is weakly
                    // active the two differ by ~1e-4; the exact answer must never cost more.
                    let cost = |x: &Vector3<f64>| 0.5 * (x - problem.nominal).norm_squared();
                    prop_assert!(cost(&exact) <= cost(&u) + 1e-7 * (1.0 + cost(&u)),
                        "exact cost {} above Clarabel's {}", cost(&exact), cost(&u));
                    // The cost is 1-strongly convex (unit weights), so for the optimum x* and any
                    // feasible x, cost(x) − cost(x*) ≥ ½‖x − x*‖²: the two may lie apart by no
                    // more than Clarabel's own excess cost explains (or 1e-3, its tolerance).
                    let explained = (2.0 * (cost(&u) - cost(&exact)).max(0.0)).sqrt() + 1e-6;
                    prop_assert!((u - exact).norm() <= explained.max(1e-3),
                        "exact {exact} vs Clarabel {u}: {} apart, {explained} explained by the costs",
                        (u - exact).norm());
                }
                other => prop_assert!(false, "Clarabel failed where the exact path solved: {other:?}"),
            }
        }
    }

    #[test]
    fn arbitrary_inputs_never_give_non_finite_output(
        bits in proptest::collection::vec(any::<u64>(), 19),
    ) {
        let mut f = filter();
        let x = |i: usize| f64::from_bits(bits[i]);
        let state = VehicleState {
            position_m: [x(0), x(1), x(2)],
            velocity_mps: [x(3), x(4), x(5)],
            attitude_rad: [x(6), x(7), x(8)],
            body_rates_radps: [x(9), x(10), x(11)],
            tether_length_m: x(12),
            tether_tension_n: x(13),
            ..VehicleState::default()
        };
        let nom = NominalCommand { accel_mps2: [x(14), x(15), x(16)], yaw_rad: x(17), winch_torque_nm: x(18), ..NominalCommand::default() };
        let out = f.filter(&state, &nom);
        prop_assert!(out.accel_mps2.iter().chain([&out.yaw_rad, &out.winch_torque_nm, &out.tether_barrier_m2, &out.ground_barrier_m, &out.tether_curve_m2ps]).all(|v| v.is_finite()));
        prop_assert!(out.status().is_some() && out.reason().is_some());
        if !out.is_fallback() {
            let problem = f.problem(&state, &nom);
            prop_assert!(problem.max_violation(&Vector3::from(out.accel_mps2), f.cones()) <= 1e-6);
        }
    }
}

/// The exact path must actually be taken on most modified ticks (cones active or not), or the
/// cross-check above checks little.
#[test]
fn fast_path_is_exercised() {
    let f = filter();
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (states, noms) = (envelope_state(), nominal());
    let (mut exact, mut violated) = (0, 0);
    for _ in 0..2000 {
        let s = states.new_tree(&mut runner).unwrap().current();
        let n = noms.new_tree(&mut runner).unwrap().current();
        let problem = f.problem(&s, &n);
        if problem.max_violation(&problem.nominal, f.cones()) > 0.0 {
            violated += 1;
            exact += solve_exact(&problem, &f.weights(), f.cones()).is_some() as usize;
        }
    }
    assert!(
        violated > 200 && exact > violated / 4,
        "exact {exact} of {violated}"
    );
}
