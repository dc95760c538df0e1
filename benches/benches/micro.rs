//! Criterion micro-benchmarks of the filter's parts and of one plant step, on envelope inputs
//! (random states of the operating envelope, nominal commands up to 30 m/s²).
//!
//! `cargo bench -p benches --bench micro`

use client_sdk::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use leash_filter::envelope::{Rng, envelope_state, nominal_command};
use leash_filter::exact::solve_exact;
use leash_filter::qp::{ClarabelQp, QpProblem};
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;
use plant_sim::plant::{PlantInput, PlantParams, PlantState};
use std::hint::black_box;

fn inputs(filter: &SafetyFilter, n: usize) -> Vec<(VehicleState, NominalCommand)> {
    let mut rng = Rng::new(77);
    (0..n)
        .map(|_| (envelope_state(filter, &mut rng), nominal_command(&mut rng)))
        .collect()
}

/// The problems whose nominal command violates a constraint (the ones a solver sees).
fn modified_problems(
    filter: &SafetyFilter,
    inputs: &[(VehicleState, NominalCommand)],
) -> Vec<QpProblem> {
    inputs
        .iter()
        .map(|(s, n)| filter.problem(s, n))
        .filter(|p| p.max_violation(&p.nominal, filter.cones()) > 0.0)
        .collect()
}

fn benches(c: &mut Criterion) {
    let mut filter = SafetyFilter::new(FilterConfig::default()).unwrap();
    let inputs = inputs(&filter, 1024);
    let problems = modified_problems(&filter, &inputs);
    let (weights, cones) = (filter.weights(), *filter.cones());
    let cfg = filter.config().clone();

    let mut i = 0;
    c.bench_function("assemble constraints (SafetyFilter::problem)", |b| {
        b.iter(|| {
            i = (i + 1) % inputs.len();
            black_box(filter.problem(&inputs[i].0, &inputs[i].1))
        })
    });
    let mut i = 0;
    c.bench_function("clarabel solve, reused workspace", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(filter.solve_clarabel(&problems[i]))
        })
    });
    let mut i = 0;
    c.bench_function("clarabel solve, new solver every tick", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            let mut qp = ClarabelQp::new(
                problems[i].n_linear,
                &weights,
                &cones,
                cfg.solver.max_iter,
                1.0,
                None,
            )
            .unwrap();
            black_box(qp.solve(&problems[i], &weights, &cones))
        })
    });
    let mut i = 0;
    c.bench_function("exact fast path (solve_exact)", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(solve_exact(&problems[i], &weights, &cones))
        })
    });
    let mut i = 0;
    c.bench_function("SafetyFilter::filter end to end", |b| {
        b.iter(|| {
            i = (i + 1) % inputs.len();
            black_box(filter.filter(&inputs[i].0, &inputs[i].1))
        })
    });
    let plant = PlantParams::default();
    let state = PlantState {
        p: Vector3::new(5.0, 3.0, 6.0),
        v: Vector3::new(1.0, 0.5, 0.0),
        tether_length_m: 6.5,
        ..PlantState::default()
    };
    let input = PlantInput {
        thrust_n: 30.0,
        torque_nm: Vector3::new(0.01, -0.02, 0.0),
        winch_force_n: 0.1,
    };
    c.bench_function("plant step (RK4, 6-DOF + tether + winch)", |b| {
        b.iter(|| {
            black_box(plant.step(
                black_box(&state),
                &input,
                &Vector3::new(1.0, 0.0, 0.0),
                0.001,
            ))
        })
    });
}

criterion_group!(micro, benches);
criterion_main!(micro);
