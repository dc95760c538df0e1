//! Solve-time distribution of `SafetyFilter::filter` over envelope states, per path, with the
//! Clarabel-only path (fast path off) measured in the same run as the baseline; the cost of
//! the tether's tension row (`[tether] working-load-n`, which needs `barrier.predict-delay`)
//! against the same configuration without it; and of a drum Leash commands
//! (`tether.commands-winch`, a slack floor, the drum's speed in every state).
//!
//! `cargo run --release -p leash-filter --example filter_timing -- [ticks]`

use hdrhistogram::Histogram;
use leash_filter::envelope::{Rng, envelope_state, nominal_command};
use leash_filter::prelude::*;
use std::time::Instant;

/// The configurations measured: the default with the fast path on or off; with the prediction
/// over the delay, with or without the tension row.
#[derive(Clone, Copy)]
enum Setup {
    Default { fast_path: bool },
    Predicted { tension_row: bool },
    Commanded,
}

fn measure(setup: Setup, inputs: &[(VehicleState, NominalCommand)]) -> [Histogram<u64>; 5] {
    let mut cfg = FilterConfig::default();
    match setup {
        Setup::Default { fast_path } => cfg.solver.fast_path = fast_path,
        Setup::Predicted { tension_row } => {
            cfg.barrier.predict_delay = true;
            cfg.tether.working_load_n = tension_row.then_some(30.0);
        }
        Setup::Commanded => cfg = leash_filter::envelope::commanded_drum(cfg),
    }
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let new = || Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    let mut hist = [new(), new(), new(), new(), new()]; // all, passthrough, exact, clarabel, fallback
    for (s, n) in inputs.iter().take(2000) {
        std::hint::black_box(filter.filter(s, n));
    }
    for (s, n) in inputs {
        let t = Instant::now();
        let out = std::hint::black_box(filter.filter(s, n));
        let ns = t.elapsed().as_nanos() as u64;
        let path = match (out.status(), out.iterations) {
            (Some(CommandStatus::Passthrough), _) => 1,
            (Some(CommandStatus::Modified), 0) => 2, // closed forms or the dual path
            (Some(CommandStatus::Modified), _) => 3,
            _ => 4, // a fallback, after every stage the filter tries
        };
        hist[0].saturating_record(ns.max(1));
        hist[path].saturating_record(ns.max(1));
    }
    hist
}

fn row(name: &str, h: &Histogram<u64>) {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    println!(
        "| {name:<28} | {:>7} | {:>7.2} | {:>7.2} | {:>7.2} | {:>8.2} |",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1000.0
    );
}

fn main() {
    let ticks: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100_000);
    let filter = SafetyFilter::new(FilterConfig::default()).unwrap();
    let mut rng = Rng::new(42);
    let inputs: Vec<_> = (0..ticks)
        .map(|_| (envelope_state(&filter, &mut rng), nominal_command(&mut rng)))
        .collect();
    println!("SafetyFilter::filter over {ticks} envelope states (µs)\n");
    println!("| path                         |   ticks |     p50 |     p99 |   p99.9 |      max |");
    println!("|------------------------------|---------|---------|---------|---------|----------|");
    let with = measure(Setup::Default { fast_path: true }, &inputs);
    let without = measure(Setup::Default { fast_path: false }, &inputs);
    let predicted = measure(Setup::Predicted { tension_row: false }, &inputs);
    let tension = measure(Setup::Predicted { tension_row: true }, &inputs);
    // The same states with a drum speed and a nominal torque each, for the commanded drum.
    let drum_inputs: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(k, (s, n))| {
            let mut s = *s;
            s.flags |= state_flags::TETHER_RATE_VALID;
            s.tether_rate_mps = ((k % 21) as f64 - 10.0) * 0.09;
            let mut n = *n;
            n.winch_torque_nm = ((k % 11) as f64 - 5.0) * 1.2;
            (s, n)
        })
        .collect();
    let commanded = measure(Setup::Commanded, &drum_inputs);
    row("all, fast path on", &with[0]);
    row("  passthrough", &with[1]);
    row("  closed form or dual path", &with[2]);
    row("  Clarabel", &with[3]);
    row("  fallback", &with[4]);
    row("all, Clarabel only (baseline)", &without[0]);
    row("predict-delay (baseline)", &predicted[0]);
    row("predict-delay + tension row", &tension[0]);
    row("  passthrough", &tension[1]);
    row("  closed form or dual path", &tension[2]);
    row("  Clarabel", &tension[3]);
    row("  fallback", &tension[4]);
    row("commanded drum", &commanded[0]);
    row("  passthrough", &commanded[1]);
    row("  closed form or dual path", &commanded[2]);
    row("  Clarabel", &commanded[3]);
    row("  fallback", &commanded[4]);
    let ratio =
        without[0].value_at_quantile(0.5) as f64 / with[0].value_at_quantile(0.5).max(1) as f64;
    println!("\nmedian speed-up of the fast path over Clarabel-only, same inputs: {ratio:.2}x");
    // The cost of a configuration over predict-delay alone at a quantile, same inputs.
    let over = |h: &Histogram<u64>, q: f64| {
        h.value_at_quantile(q) as f64 / predicted[0].value_at_quantile(q).max(1) as f64
    };
    for (what, h) in [
        ("the tension row", &tension[0]),
        ("a commanded drum", &commanded[0]),
    ] {
        println!(
            "{what}'s cost over predict-delay alone, same inputs: {:.2}x at the median, {:.2}x at p99",
            over(h, 0.5),
            over(h, 0.99)
        );
    }
}
