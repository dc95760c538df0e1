//! How often the QP has no solution with the tether's tension row (`[tether] working-load-n`),
//! over envelope states of ticks without a prediction, half of them on a taut tether, all
//! inside the row's safe set (`h ≥ 0` as the filter sees it), split by the tangential row's
//! set. Where it has none, the tension row takes the disturbance estimate as measured
//! (`TENSION_RELAXED`) and the rest stay robust; this counts those ticks, and those without a
//! solution even then, with the rows each one's Farkas certificate names. The tether is taut up
//! to the envelope tension, up to what the envelope admits at the vehicle's position (the pull
//! down the tether within the envelope tension, `envelope::envelope_tension_at`; `inf` in the
//! table), and up to the working load whatever the pull (BARRIER.md, "The tether's tension").
//!
//! With `commanded`, the same for a drum Leash commands (`tether.commands-winch`, a 1 m/s
//! drum, 5 N·m, an 8 N floor): states inside every row's set (the tension row's against the
//! drum's sustained speed, the band's ends, the follow and tangential rows, the inward speed),
//! the drum at a speed within its limit, taut or slack; taut up to 8.5 N, up to the pull's
//! rule (`inf`), up to the band's top the filter holds (`NaN`: the floor's band where the
//! tether is steep), and up to the working load. It counts the answers without a solution and
//! the rows that gave way.
//!
//! `cargo run --release -p leash-filter --example tension_feasibility -- [states] [commanded]`

use leash_filter::envelope::{
    Rng, commanded_band_state, commanded_drum, commanded_envelope_state,
    commanded_pull_envelope_state, envelope_tension_at, inside_tangent_set, nominal_command,
    tension_envelope_state,
};
use leash_filter::prelude::*;

/// Where a state lies, for the tally.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Part {
    /// Inside the tangential row's set, `‖v⊥‖² ≤ a_c·r`: the envelope the filter keeps.
    InsideTangent,
    /// Past it (the filter brings the vehicle back at the speed row's rate): the tangential
    /// speed the tension row's braking leaves no authority to turn on a taut, held tether.
    OutsideTangent,
}

fn sample(filter: &SafetyFilter, rng: &mut Rng, taut_to_n: f64) -> (VehicleState, Part) {
    // Infinite: up to what the envelope admits at the vehicle's position.
    let s = tension_envelope_state(filter, rng, |p| {
        if taut_to_n.is_finite() {
            taut_to_n
        } else {
            envelope_tension_at(filter, p)
        }
    });
    let part = if inside_tangent_set(filter, &s) {
        Part::InsideTangent
    } else {
        Part::OutsideTangent
    };
    (s, part)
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
        "| taut up to [N] | part | states | tension row relaxed | no solution even then | tension or tangential row bound | lowest altitude of those relaxed [m] |"
    );
    println!("|---|---|---|---|---|---|---|");
    // Infinite: up to the envelope's tension at the vehicle's position, its pull down the
    // tether within the envelope tension.
    for taut_to in [g.envelope_tension_n, f64::INFINITY, 30.0] {
        let mut rng = Rng::new(0x7e45);
        // (states, the tension row relaxed, without a solution, binding, lowest z of those
        // relaxed) per part.
        let mut tally = [(0usize, 0usize, 0usize, 0usize, f64::INFINITY); 2];
        let mut conflicts = std::collections::BTreeMap::new();
        for _ in 0..states {
            let (state, part) = sample(&filter, &mut rng, taut_to);
            let nominal = nominal_command(&mut rng);
            let out = filter.filter(&state, &nominal);
            let t = &mut tally[part as usize];
            t.0 += 1;
            t.3 += usize::from(out.active_constraints & constraint_bit::TENSION != 0);
            if out.flags & command_flags::TENSION_RELAXED != 0 {
                t.1 += 1;
                t.4 = t.4.min(state.position_m[2]);
            }
            if matches!(FilterOutcome::of(&out), FilterOutcome::Fallback(_)) {
                t.2 += 1;
                *conflicts
                    .entry((part, conflict(&filter, &state, &nominal)))
                    .or_insert(0) += 1;
            }
        }
        for (part, t) in [Part::InsideTangent, Part::OutsideTangent]
            .iter()
            .zip(tally)
        {
            println!(
                "| {taut_to:.2} | {part:?} | {} | {} | {} | {} | {:.2} |",
                t.0, t.1, t.2, t.3, t.4
            );
        }
        for ((part, rows), n) in conflicts {
            println!("  {n} {part:?} without a solution: {rows}");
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
    // Infinite: up to what the envelope admits at the vehicle's position (slack where that is
    // under the floor); NaN: up to the band's top the filter holds there.
    for taut_to in [g.envelope_tension_n.max(8.5), f64::INFINITY, f64::NAN, 30.0] {
        let mut rng = Rng::new(0xd7a3);
        let (mut none, mut speed, mut relaxed, mut dropped) = (0, 0, 0, 0);
        let mut lowest = f64::INFINITY;
        let mut first = None;
        let mut conflicts = std::collections::BTreeMap::new();
        for _ in 0..states {
            let state = if taut_to.is_nan() {
                commanded_band_state(&filter, &mut rng)
            } else if taut_to.is_finite() {
                commanded_envelope_state(&filter, &mut rng, taut_to)
            } else {
                commanded_pull_envelope_state(&filter, &mut rng)
            };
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
    use leash_filter::qp::{ROW_SPEED, ROW_TANGENT, drum_row};
    let mut p = filter.problem(state, nominal);
    let row0 = p.drum.map_or(usize::MAX, |d| d.row0);
    for k in [
        ROW_SPEED,
        ROW_TANGENT,
        row0 + drum_row::FOLLOW,
        row0 + drum_row::INWARD,
    ] {
        p.rows[k] = LinearRow::SLACK;
    }
    let names = [
        "tether",
        "ground",
        "min thrust",
        "speed",
        "tension",
        "tangent",
    ];
    let drum = [
        "slack",
        "band top",
        "payout out",
        "payout in",
        "torque hi",
        "torque lo",
        "inward",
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
