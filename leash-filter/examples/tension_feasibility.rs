//! How often the QP has no solution with the tether's tension row (`[tether] working-load-n`),
//! over envelope states of ticks without a prediction, half of them on a taut tether, all
//! inside the row's safe set (`h ≥ 0` as the filter sees it). Where it has none, the tension
//! row takes the disturbance estimate as measured (`TENSION_RELAXED`) and the rest stay robust;
//! this counts those ticks, and those without a solution even then. A measurement, not a proof: the row's feasibility is not
//! proven (BARRIER.md, "The tether's tension", where it ends), and this prints where it fails.
//!
//! With `commanded`, the same for a drum Leash commands (`tether.commands-winch`, a 1 m/s
//! drum, 5 N·m, an 8 N floor): states inside every row's set (the tension row's against the
//! drum's sustained speed, the band's ends, the follow and tangential rows, the inward speed),
//! the drum at a speed within its limit, taut or slack; it counts the answers without a
//! solution and the rows that gave way.
//!
//! `cargo run --release -p leash-filter --example tension_feasibility -- [states] [commanded]`

use leash_filter::envelope::{
    Rng, commanded_drum, commanded_envelope_state, nominal_command, unpredicted_envelope_state,
};
use leash_filter::prelude::*;
use nalgebra::Vector3;

/// Where a state lies, for the tally.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    /// The centripetal demand `‖v⊥‖²/r` within what the authority leaves after the row's
    /// braking and the reading's error, `A − a − ε/m`.
    Turnable,
    /// Past it: a held, taut tether cannot turn the vehicle's tangential speed within the cones.
    TooFastAround,
}

fn sample(filter: &SafetyFilter, rng: &mut Rng, taut_to_n: f64) -> (VehicleState, Part) {
    let g = *filter.gains();
    let cfg = filter.config();
    let tension = *filter.tension_barrier().expect("a working load");
    let budget =
        g.authority_mps2 - tension.braking_mps2 - cfg.robust.tension_error_n / cfg.vehicle.mass_kg;
    loop {
        let mut s = unpredicted_envelope_state(filter, rng);
        let p = Vector3::from(s.position_m);
        let v = Vector3::from(s.velocity_mps);
        let r = p.norm();
        if rng.one_in(2) {
            let t = rng.range(0.0, taut_to_n);
            s.tether_tension_n = t;
            s.tether_length_m = r - t / tension.stiffness_npm;
        }
        let rdot = p.dot(&v) / r;
        if tension.value(filter.stretch_upper_m(&s), rdot) < 0.0 {
            continue;
        }
        let centripetal = (v.norm_squared() - rdot * rdot).max(0.0) / r;
        let part = if centripetal <= budget {
            Part::Turnable
        } else {
            Part::TooFastAround
        };
        return (s, part);
    }
}

fn main() {
    let states: usize = std::env::args()
        .nth(1)
        .map_or(100_000, |a| a.parse().expect("a number of states"));
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000;
    cfg.barrier.predict_delay = true;
    cfg.tether.working_load_n = Some(30.0);
    if std::env::args().nth(2).as_deref() == Some("commanded") {
        return commanded(cfg, states);
    }
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let g = *filter.gains();
    println!(
        "{states} states per row, working load 30 N; A = {:.2} m/s², row braking {:.2} m/s², envelope tension {:.2} N",
        g.authority_mps2,
        filter.tension_barrier().unwrap().braking_mps2,
        g.envelope_tension_n
    );
    println!(
        "| taut up to [N] | part | states | tension row relaxed | no solution even then | tension row bound | lowest altitude of those relaxed [m] |"
    );
    println!("|---|---|---|---|---|---|---|");
    for taut_to in [g.envelope_tension_n, 30.0] {
        let mut rng = Rng::new(0x7e45);
        // (states, the tension row relaxed, without a solution, binding, lowest z of those
        // relaxed) per part.
        let mut tally = [(0usize, 0usize, 0usize, 0usize, f64::INFINITY); 2];
        for _ in 0..states {
            let (state, part) = sample(&filter, &mut rng, taut_to);
            let out = filter.filter(&state, &nominal_command(&mut rng));
            let t = &mut tally[part as usize];
            t.0 += 1;
            t.3 += usize::from(out.active_constraints & constraint_bit::TENSION != 0);
            if out.flags & command_flags::TENSION_RELAXED != 0 {
                t.1 += 1;
                t.4 = t.4.min(state.position_m[2]);
            }
            t.2 += usize::from(matches!(
                FilterOutcome::of(&out),
                FilterOutcome::Fallback(_)
            ));
        }
        for (part, t) in [Part::Turnable, Part::TooFastAround].iter().zip(tally) {
            println!(
                "| {taut_to:.2} | {part:?} | {} | {} | {} | {} | {:.2} |",
                t.0, t.1, t.2, t.3, t.4
            );
        }
    }
}

fn commanded(cfg: FilterConfig, states: usize) {
    let mut filter = SafetyFilter::new(commanded_drum(cfg)).unwrap();
    let g = *filter.gains();
    println!(
        "{states} states per row, a commanded 1 m/s drum, working load 30 N, floor 8 N; envelope tension {:.2} N",
        g.envelope_tension_n
    );
    println!(
        "| taut up to [N] | states | no solution | speed rows dropped | tension relaxed | slack dropped | lowest altitude without a solution [m] |"
    );
    println!("|---|---|---|---|---|---|---|");
    for taut_to in [g.envelope_tension_n.max(8.5), 30.0] {
        let mut rng = Rng::new(0xd7a3);
        let (mut none, mut speed, mut relaxed, mut dropped) = (0, 0, 0, 0);
        let mut lowest = f64::INFINITY;
        let mut first = None;
        let mut conflicts = std::collections::BTreeMap::new();
        for _ in 0..states {
            let state = commanded_envelope_state(&filter, &mut rng, taut_to);
            let mut nominal = nominal_command(&mut rng);
            nominal.winch_torque_nm = rng.range(-5.0, 5.0);
            let out = filter.filter(&state, &nominal);
            if matches!(FilterOutcome::of(&out), FilterOutcome::Fallback(_)) {
                none += 1;
                lowest = lowest.min(state.position_m[2]);
                first.get_or_insert((state, nominal, out.reason()));
                *conflicts
                    .entry(conflict(&filter, &state, &nominal))
                    .or_insert(0) += 1;
            }
            speed += usize::from(out.flags & command_flags::SPEED_RELAXED != 0);
            relaxed += usize::from(out.flags & command_flags::TENSION_RELAXED != 0);
            dropped += usize::from(out.flags & command_flags::SLACK_DROPPED != 0);
        }
        println!(
            "| {taut_to:.2} | {states} | {none} | {speed} | {relaxed} | {dropped} | {lowest:.2} |"
        );
        if let Some(f) = first {
            println!("first without a solution: {f:?}");
        }
        for (rows, n) in conflicts {
            println!("  {n} without a solution: {rows}");
        }
    }
}

/// The rows that have no common point, by the dual path's certificate for the problem with the
/// rows that give way dropped (the speed, tangential and follow rows, the slack floor).
fn conflict(filter: &SafetyFilter, state: &VehicleState, nominal: &NominalCommand) -> String {
    use leash_filter::barrier::LinearRow;
    use leash_filter::dual::{DualAnswer, solve_dual};
    use leash_filter::qp::{ROW_SPEED, drum_row};
    let mut p = filter.problem(state, nominal);
    let row0 = p.drum.map_or(usize::MAX, |d| d.row0);
    for k in [
        ROW_SPEED,
        row0 + drum_row::TANGENT,
        row0 + drum_row::FOLLOW,
        row0 + drum_row::INWARD,
    ] {
        p.rows[k] = LinearRow::SLACK;
    }
    let names = ["tether", "ground", "min thrust", "speed", "tension"];
    let drum = [
        "slack",
        "band top",
        "payout out",
        "payout in",
        "torque hi",
        "torque lo",
        "inward",
        "tangent",
        "follow",
    ];
    match solve_dual(&p, &filter.weights(), filter.cones()) {
        Some(DualAnswer::Infeasible { rows }) => {
            (0..p.n_linear)
                .filter(|i| rows & (1 << i) != 0)
                .map(|i| match i {
                    i if i < names.len() => names[i].to_string(),
                    i if i >= row0 => drum[i - row0].to_string(),
                    i => format!("keep-out {}", i - names.len()),
                })
                .collect::<Vec<_>>()
                .join(" + ")
                + " (and the cones)"
        }
        Some(DualAnswer::Solved { .. }) => "solvable without the rows that give way".into(),
        None => "no certificate".into(),
    }
}
