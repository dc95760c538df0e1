//! Feasibility over the documented envelope: the QP must never be infeasible there.

mod common;
use common::{Rng, envelope_state, nominal_command};
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};

const SWEEP_STATES: usize = 100_000;

fn sweep(mut config: FilterConfig, seed: u64) -> (usize, usize) {
    // Feasibility, not wall time, is under test: a preempted solve on a loaded CI machine must
    // not count as infeasible.
    config.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(config).unwrap();
    let mut rng = Rng::new(seed);
    let (mut modified, mut bad, mut relaxed) = (0, 0, 0);
    let mut first_bad = None;
    for _ in 0..SWEEP_STATES {
        let state = envelope_state(&filter, &mut rng);
        let nominal = nominal_command(&mut rng);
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
        "{bad} of {SWEEP_STATES} envelope states had no solution; first: {first_bad:?}"
    );
    // Where the speed row gave way, the tether and ground rows were met (BARRIER.md, "The
    // speed row"); how often is reported, not bounded.
    eprintln!("{relaxed} of {SWEEP_STATES} envelope states dropped the speed row");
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
