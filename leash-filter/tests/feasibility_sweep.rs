//! Feasibility over the documented envelope: the QP must never be infeasible there.

mod common;
use common::{
    Rng, commanded_envelope_state, commanded_pull_envelope_state, envelope_state,
    envelope_tension_at, inside_tangent_set, nominal_command, tension_envelope_state,
};
use leash_contract::{NominalCommand, VehicleState};
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};

const SWEEP_STATES: usize = 100_000;

fn sweep(config: FilterConfig, seed: u64) -> (usize, usize) {
    sweep_with(config, seed, SWEEP_STATES, |filter, rng| {
        (envelope_state(filter, rng), nominal_command(rng))
    })
}

/// `states` inputs drawn by `sample`, each answered without a fallback.
fn sweep_with(
    mut config: FilterConfig,
    seed: u64,
    states: usize,
    sample: impl Fn(&SafetyFilter, &mut Rng) -> (VehicleState, NominalCommand),
) -> (usize, usize) {
    // Feasibility, not wall time, is under test: a preempted solve on a loaded CI machine must
    // not count as infeasible.
    config.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(config).unwrap();
    let mut rng = Rng::new(seed);
    let (mut modified, mut bad, mut relaxed, mut tension_relaxed) = (0, 0, 0, 0);
    let mut first_bad = None;
    for _ in 0..states {
        let (state, nominal) = sample(&filter, &mut rng);
        let out = filter.filter(&state, &nominal);
        let flags = leash_filter::contract::command_flags::SPEED_RELAXED;
        relaxed += usize::from(out.flags & flags != 0);
        tension_relaxed +=
            usize::from(out.flags & leash_filter::contract::command_flags::TENSION_RELAXED != 0);
        match FilterOutcome::of(&out) {
            FilterOutcome::Passthrough => {}
            FilterOutcome::Modified => modified += 1,
            FilterOutcome::Fallback(reason) => {
                bad += 1;
                first_bad.get_or_insert((state, nominal, reason));
            }
        }
    }
    assert_eq!(
        bad, 0,
        "{bad} of {states} envelope states had no solution; first: {first_bad:?}"
    );
    // Where the speed row gave way, the tether and ground rows were met (BARRIER.md, "The
    // speed row"); how often is reported, not bounded.
    eprintln!(
        "{relaxed} of {states} envelope states dropped the speed row, {tension_relaxed} relaxed \
         the tension row"
    );
    (modified, bad)
}

#[test]
fn default_config_is_feasible_on_100k_envelope_states() {
    let (modified, _) = sweep(FilterConfig::default(), 0x1ea5);
    // The sweep must exercise the constraints, not only pass nominal commands through.
    assert!(
        modified > SWEEP_STATES / 4,
        "only {modified} modified ticks"
    );
}

/// A drum Leash commands (a 1 m/s drum, 5 N·m, a 30 N working load, an 8 N floor), on envelope
/// states inside every row's set, the nominal torque anywhere within the drum's limit: no
/// answer without a solution, with the tether taut
/// - up to what the envelope admits at the vehicle's position, the pull down the tether within
///   the envelope tension (`envelope::commanded_pull_envelope_state`, slack where that is under
///   the floor): the envelope the ground row is proven on;
/// - and up to the floor and a little over it anywhere (8.5 N), as flown below the band's
///   lowest top.
///
/// (Taut up to the band's top the filter holds, 21.3 N where the tether is steep, one state in
/// 20 000 has none, and up to the working load whatever the pull a few in ten thousand: the
/// tether pulls the vehicle down harder than its thrust holds it. The example
/// `tension_feasibility -- 20000 commanded` prints them; BARRIER.md, "The pull on the vehicle".)
#[test]
fn a_commanded_drum_is_feasible_on_its_envelope() {
    let cfg = leash_filter::envelope::commanded_drum(FilterConfig::default());
    for (seed, pull) in [(0xd7a3, true), (0xd7a4, false)] {
        let (modified, _) = sweep_with(cfg.clone(), seed, 20_000, |filter, rng| {
            let state = if pull {
                commanded_pull_envelope_state(filter, rng)
            } else {
                commanded_envelope_state(filter, rng, 8.5)
            };
            let mut nominal = nominal_command(rng);
            nominal.winch_torque_nm = rng.range(-5.0, 5.0);
            (state, nominal)
        });
        assert!(modified > 5000, "only {modified} modified ticks");
    }
}

/// A winch Leash does not command, its tension row on (a 30 N working load): envelope states
/// of ticks without a prediction, half on a taut tether up to what the envelope admits at the
/// vehicle's position, inside the tension row's set and the tangential row's: no answer
/// without a solution. How many needed the tension row relaxed (robust for the estimated
/// disturbance only, after an observer reset) is reported, not bounded.
#[test]
fn an_uncommanded_tension_row_is_feasible_on_its_envelope() {
    let mut cfg = FilterConfig::default();
    cfg.barrier.predict_delay = true;
    cfg.tether.working_load_n = Some(30.0);
    let (modified, _) = sweep_with(cfg, 0x7e45, 20_000, |filter, rng| {
        loop {
            let s = tension_envelope_state(filter, rng, |p| envelope_tension_at(filter, p));
            if inside_tangent_set(filter, &s) {
                return (s, nominal_command(rng));
            }
        }
    });
    assert!(modified > 5000, "only {modified} modified ticks");
}
