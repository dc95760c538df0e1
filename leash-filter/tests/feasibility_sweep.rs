//! Feasibility over the documented envelope: the QP must never be infeasible there.

mod common;
use common::{Rng, commanded_envelope_state, envelope_state, nominal_command};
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
    let (mut modified, mut bad, mut relaxed) = (0, 0, 0);
    let mut first_bad = None;
    for _ in 0..states {
        let (state, nominal) = sample(&filter, &mut rng);
        let out = filter.filter(&state, &nominal);
        relaxed +=
            usize::from(out.flags & leash_filter::contract::command_flags::SPEED_RELAXED != 0);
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
    eprintln!("{relaxed} of {states} envelope states dropped the speed row");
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
/// states inside every row's set with the tension up to the floor and a little over it, the
/// nominal torque anywhere within the drum's limit: no answer without a solution. (Up to the
/// working load the QP has none on a few states in ten thousand, where the tether pulls the
/// vehicle down harder than its thrust holds it: the example
/// `tension_feasibility -- 20000 commanded` prints them; BARRIER.md, "A drum Leash commands".)
#[test]
fn a_commanded_drum_is_feasible_on_its_envelope() {
    let cfg = leash_filter::envelope::commanded_drum(FilterConfig::default());
    let (modified, _) = sweep_with(cfg, 0xd7a3, 20_000, |filter, rng| {
        let state = commanded_envelope_state(filter, rng, 8.5);
        let mut nominal = nominal_command(rng);
        nominal.winch_torque_nm = rng.range(-5.0, 5.0);
        (state, nominal)
    });
    assert!(modified > 5000, "only {modified} modified ticks");
}
