//! `leash-bench`: Leash's latency through a real `filter-daemon` under load, next to what a user
//! would pick instead, measured in the same run on the same inputs.
//!
//! `cargo build --release -p filter-daemon -p benches && ./target/release/leash-bench all --out bench-out`

mod alloc_count;
mod clients;
mod load;
mod raw;
mod report;
mod roundtrip;
mod soak;
mod udp;
mod workload;

use clap::{Parser, Subcommand};
use hdrhistogram::Histogram;
use leash_filter::config::KeepOutZone;
use leash_filter::contract::{NominalCommand, VehicleState};
use leash_filter::{FilterConfig, SafetyFilter};
use report::Row;
use roundtrip::Setup;
use std::path::PathBuf;
use std::time::Instant;
use workload::Mode;

#[global_allocator]
static GLOBAL: leash_testkit::CountingAlloc = leash_testkit::CountingAlloc;

#[derive(Parser, Debug)]
#[command(name = "leash-bench", about = "Leash latency benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// One configuration through a real filter-daemon, plus the in-process baseline.
    Roundtrip(roundtrip::Args),
    /// The in-process rows of `all` alone (a recorded flight, envelope samples, a commanded
    /// drum's envelope; each without and with load), printed.
    InProcess {
        /// Measured ticks per row.
        #[arg(long, default_value_t = 100_000)]
        ticks: usize,
    },
    /// Every configuration and peer; writes report.md, report.json, a plot and an interval log.
    All(AllArgs),
    /// Real-time closed loop of daemon and simulator on 2 cores under load; writes soak.json,
    /// exits non-zero on a violation, a non-finite command, RSS growth or a leaked descriptor.
    Soak(soak::Args),
    /// The floor alone: raw iceoryx2 round trips against a `raw-echo` child.
    Raw {
        /// Busy-poll or event.
        #[arg(long, value_enum, default_value_t = raw::RawMode::Spin)]
        mode: raw::RawMode,
        /// Fixed rate, Hz (0: free-running).
        #[arg(long, default_value_t = 0.0)]
        rate_hz: f64,
        /// Measured round trips.
        #[arg(long, default_value_t = 100_000)]
        ticks: usize,
    },
    /// The raw iceoryx2 echo peer of the floor rows (started by `all`).
    RawEcho {
        /// Service tag.
        #[arg(long)]
        tag: String,
        /// Busy-poll or event.
        #[arg(long, value_enum)]
        mode: raw::RawMode,
    },
    /// The UDP loopback sidecar peer (started by `all`).
    UdpServe {
        /// Address to bind.
        #[arg(long, default_value = "127.0.0.1:24242")]
        addr: String,
    },
}

#[derive(clap::Args, Debug)]
struct AllArgs {
    /// Output directory.
    #[arg(long, default_value = "bench-out")]
    out: PathBuf,
    /// Few ticks per configuration: a smoke check in under 2 minutes.
    #[arg(long)]
    quick: bool,
    /// Run the daemon without --rt.
    #[arg(long)]
    no_rt: bool,
    /// The filter-daemon binary; default: next to this binary.
    #[arg(long)]
    daemon: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    filter_daemon::logging::init("warn");
    match Cli::parse().command {
        Command::Roundtrip(args) => roundtrip::run(&args),
        Command::UdpServe { addr } => udp::serve(&addr),
        Command::RawEcho { tag, mode } => raw::echo(&tag, mode),
        Command::Raw {
            mode,
            rate_hz,
            ticks,
        } => {
            let (row, _) = raw::measure(mode, rate_hz, ticks, false)?;
            println!("{}", report::markdown(&[row]));
            Ok(())
        }
        Command::All(args) => all(&args),
        Command::InProcess { ticks } => {
            let flight = workload::flight_inputs()?;
            let envelope = workload::envelope_inputs(4096);
            let rows: Vec<Row> = in_process_rows(&flight, &envelope, ticks)
                .into_iter()
                .map(|(r, _)| r)
                .collect();
            println!("{}", report::markdown(&rows));
            Ok(())
        }
        Command::Soak(args) => {
            let report = soak::run_soak(&args)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            if !report.failures.is_empty() {
                anyhow::bail!("soak failed: {}", report.failures.join("; "));
            }
            Ok(())
        }
    }
}

/// The in-process rows, each without and with load: the recorded flight, the envelope
/// samples, and the envelope of a drum Leash commands (the tether's rows).
fn in_process_rows(
    flight: &[(VehicleState, NominalCommand)],
    envelope: &[(VehicleState, NominalCommand)],
    ticks: usize,
) -> Vec<(Row, Histogram<u64>)> {
    let default = FilterConfig::default();
    let (commanded, drum_inputs) = workload::commanded_envelope_inputs(4096);
    let mut out = Vec::new();
    for load in [false, true] {
        let suffix = if load { "+load" } else { "" };
        for (name, config, inputs, restamp) in [
            ("in-process", &default, flight, true),
            ("in-process-envelope", &default, envelope, false),
            ("in-process-commanded", &commanded, &drum_inputs[..], false),
        ] {
            let (mut r, h) = roundtrip::measure_in_process(config, inputs, ticks, load, restamp);
            r.name = format!("{name}{suffix}");
            out.push((r, h));
        }
    }
    out
}

/// Solve time against the number of constraints: k extra keep-out spheres far from the inputs,
/// through the same API. Returns (k, filter p50 µs, Clarabel-only p50 µs).
fn keep_out_scaling(ticks: usize) -> anyhow::Result<Vec<(usize, f64, f64)>> {
    let inputs = workload::envelope_inputs(2048);
    let mut out = Vec::new();
    for k in [0usize, 1, 2, 4, 8, 16, 32] {
        let mut p50 = [0.0; 2];
        for (slot, fast) in [true, false].into_iter().enumerate() {
            let mut cfg = FilterConfig::default();
            cfg.solver.fast_path = fast;
            // Spheres on a ring at 30 m: they add rows without changing the answer.
            cfg.keep_out = (0..k)
                .map(|i| {
                    let a = i as f64 / k.max(1) as f64 * std::f64::consts::TAU;
                    KeepOutZone {
                        center_m: [30.0 * a.cos(), 30.0 * a.sin(), 5.0],
                        radius_m: 1.0,
                    }
                })
                .collect();
            cfg.envelope.max_range_m = 100.0;
            let mut filter = SafetyFilter::new(cfg)?;
            let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
            for i in 0..ticks {
                let (s, n) = &inputs[i % inputs.len()];
                let t = Instant::now();
                let o = std::hint::black_box(filter.filter(s, n));
                let ns = t.elapsed().as_nanos() as u64;
                // Clarabel-only: record the ticks that reached the solver.
                if fast || o.iterations > 0 {
                    h.saturating_record(ns.max(1));
                }
            }
            p50[slot] = h.value_at_quantile(0.5) as f64 / 1000.0;
        }
        out.push((k, p50[0], p50[1]));
    }
    Ok(out)
}

fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0, a.1 + p.1));
    let (mx, my) = (sx / n, sy / n);
    let num: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let den: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    num / den
}

fn all(args: &AllArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    std::fs::create_dir_all(&args.out)?;
    let daemon = filter_daemon::process::daemon_binary(args.daemon.as_deref())?;
    let inputs = workload::envelope_inputs(4096);
    let flight = workload::flight_inputs()?;
    let (free, fixed) = if args.quick {
        (5_000, 1_000)
    } else {
        (100_000, 20_000)
    };
    let rt = !args.no_rt;
    let mut rows: Vec<Row> = Vec::new();
    let mut hists: Vec<(String, Histogram<u64>)> = Vec::new();
    let mut push = |rows: &mut Vec<Row>, (row, h): (Row, Histogram<u64>)| {
        eprintln!(
            "leash-bench: {:<28} p50 {:>8.2} µs  p99 {:>8.2} µs",
            row.name, row.p50_us, row.p99_us
        );
        hists.push((row.name.clone(), h));
        rows.push(row);
    };
    for (r, h) in in_process_rows(&flight, &inputs, free) {
        push(&mut rows, (r, h));
    }
    let setups = [
        ("event", Mode::Event, 0.0, 1, false),
        ("event+load", Mode::Event, 0.0, 1, true),
        ("hybrid", Mode::Hybrid, 0.0, 1, false),
        ("hybrid+load", Mode::Hybrid, 0.0, 1, true),
        ("spin", Mode::Spin, 0.0, 1, false),
        ("spin+load", Mode::Spin, 0.0, 1, true),
        ("event-4kHz+load", Mode::Event, 4000.0, 1, true),
        ("event-4-vehicles+load", Mode::Event, 0.0, 4, true),
        ("event-16-vehicles+load", Mode::Event, 0.0, 16, true),
        ("spin-16-vehicles+load", Mode::Spin, 0.0, 16, true),
    ];
    for (name, mode, rate_hz, vehicles, load) in setups {
        let ticks = if rate_hz > 0.0 { fixed } else { free };
        let setup = Setup {
            mode,
            rate_hz,
            vehicles,
            load,
            rt,
            ticks,
        };
        let r = roundtrip::measure_daemon(&setup, &flight, &daemon, name)?;
        push(&mut rows, r);
    }
    // The rates autopilots run at, in every wait mode, with and without load. Each row lasts a
    // few seconds of wall-clock time (at least 1000 ticks in a full run, for the p99.9).
    let rates = [50.0, 100.0, 250.0, 500.0, 1000.0];
    for load in [false, true] {
        for rate_hz in rates {
            for mode in [Mode::Event, Mode::Hybrid, Mode::Spin] {
                let seconds: f64 = match (args.quick, rate_hz as u64) {
                    (true, _) => 1.5,
                    (false, 50) => 20.0,
                    (false, 100) => 12.0,
                    (false, 250) => 6.0,
                    (false, _) => 5.0,
                };
                let setup = Setup {
                    mode,
                    rate_hz,
                    vehicles: 1,
                    load,
                    rt,
                    ticks: (seconds * rate_hz) as usize,
                };
                let name = format!(
                    "{}{}{}",
                    mode.as_str(),
                    raw::rate_label(rate_hz),
                    if load { "+load" } else { "" }
                );
                let r = roundtrip::measure_daemon(&setup, &flight, &daemon, &name)?;
                push(&mut rows, r);
            }
        }
    }
    // The floor: raw iceoryx2 round trips with the same payloads, nothing else.
    for (mode, rate_hz, load) in [
        (raw::RawMode::Spin, 0.0, false),
        (raw::RawMode::Event, 0.0, false),
        (raw::RawMode::Spin, 0.0, true),
        (raw::RawMode::Event, 0.0, true),
        (raw::RawMode::Spin, 100.0, false),
        (raw::RawMode::Event, 100.0, false),
        (raw::RawMode::Spin, 1000.0, false),
        (raw::RawMode::Event, 1000.0, false),
    ] {
        let ticks = if rate_hz > 0.0 {
            ((if args.quick { 1.5 } else { 5.0 }) * rate_hz) as usize
        } else {
            free
        };
        push(&mut rows, raw::measure(mode, rate_hz, ticks, load)?);
    }
    // Flood: vehicle A's round trip while vehicle B of the same daemon gets ≥ 20 kHz of commands (25 kHz asked),
    // against A alone (the "event" row above, same daemon settings, no load).
    let (flood_row, flood_hist, flood_rate) =
        roundtrip::measure_flood(&flight, free / 2, 25_000.0, &daemon, rt, false)?;
    eprintln!("leash-bench: flood rate achieved {flood_rate:.0} Hz");
    push(&mut rows, (flood_row, flood_hist));
    // The same with A's client and the flooder on separate CPUs: the daemon's isolation alone.
    let (pinned_row, pinned_hist, pinned_rate) =
        roundtrip::measure_flood(&flight, free / 2, 25_000.0, &daemon, rt, true)?;
    eprintln!("leash-bench: flood rate achieved {pinned_rate:.0} Hz (pinned)");
    push(&mut rows, (pinned_row, pinned_hist));
    for load in [false, true] {
        let (mut r, h) = roundtrip::measure_udp(&flight, free, load)?;
        r.name = format!("udp-loopback{}", if load { "+load" } else { "" });
        push(&mut rows, (r, h));
    }
    // The same hover loop through the Rust, C and Python clients.
    for r in clients::measure(&daemon, if args.quick { 2_000 } else { 20_000 }, rt)? {
        push(&mut rows, r);
    }
    let venv_ready = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("peers/.venv/bin/python")
        .exists();
    if args.quick && !venv_ready {
        eprintln!(
            "leash-bench: --quick skips the Python reference until its venv exists (run `all` once)"
        );
    } else if let Some(py) =
        roundtrip::measure_python(&inputs, if args.quick { 500 } else { 5_000 }, &args.out)?
    {
        eprintln!(
            "leash-bench: {:<28} p50 {:>8.2} µs  p99 {:>8.2} µs",
            py.name, py.p50_us, py.p99_us
        );
        rows.push(py);
    }
    let scaling = keep_out_scaling(if args.quick { 5_000 } else { 50_000 })?;
    let json = serde_json::to_string_pretty(&rows)?;
    std::fs::write(args.out.join("report.json"), json)?;
    report::percentile_plot(&args.out.join("latency-percentiles.svg"), &hists)?;
    report::rate_plot(&args.out.join("rates.svg"), &rows)?;
    report::interval_log(&args.out.join("roundtrip.hlog"), &hists)?;

    let find = |n: &str| rows.iter().find(|r| r.name == n);
    let mut md = String::new();
    md.push_str(&format!(
        "# Leash benchmark report\n\nMachine: {} cores; daemon {}.\n\nInputs:\n\
- the in-process, daemon, flood and UDP rows fly a recorded closed-loop flight ({} ticks of \
the `gusty-boundary` scenario, stamped 1 ms apart in its own time, the daemon judging ages by those \
stamps): the filter's disturbance observer sees physics, as in the air;\n\
- `in-process-envelope` and the keep-out scaling take {} independent operating-envelope states \
with nominal commands up to 30 m/s² (every QP path; the observer at its worst-case error);\n\
- `in-process-commanded` takes 4096 states of a commanded drum's envelope (the tether's rows: a 30 N \
working load, an 8 N floor, a 1 m/s drum of 5 N·m), with a nominal torque each.\n\n",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        if rt { "with --rt" } else { "without --rt" },
        flight.len(),
        inputs.len()
    ));
    md.push_str(&report::markdown(&rows));
    md.push_str("\n## Ratios (p50 and p99, peer / Leash)\n\n");
    let ratio = |a: Option<&Row>, b: Option<&Row>, what: &str| match (a, b) {
        (Some(a), Some(b)) => format!(
            "- {what}: {:.1}× at p50, {:.1}× at p99\n",
            a.p50_us / b.p50_us,
            a.p99_us / b.p99_us
        ),
        _ => format!("- {what}: not measured\n"),
    };
    md.push_str(&ratio(
        find("python-cvxpy"),
        find("in-process"),
        "Python + cvxpy per tick against Leash in-process",
    ));
    md.push_str(&ratio(
        find("python-cvxpy"),
        find("event+load"),
        "Python + cvxpy per tick against Leash through the daemon (event, load)",
    ));
    md.push_str(&ratio(
        find("udp-loopback+load"),
        find("event+load"),
        "UDP loopback sidecar against the iceoryx2 daemon (event, load)",
    ));
    md.push_str(&ratio(
        find("udp-loopback+load"),
        find("spin+load"),
        "UDP loopback sidecar against the iceoryx2 daemon (spin, load)",
    ));
    md.push_str(&ratio(
        find("client-c"),
        find("client-rust"),
        "C client against the Rust client (same hover loop, free-running)",
    ));
    md.push_str(&ratio(
        find("client-python"),
        find("client-rust"),
        "Python client (stock iceoryx2 wheel) against the Rust client (free-running)",
    ));
    md.push_str(&ratio(
        find("client-python-1kHz"),
        find("client-rust-1kHz"),
        "Python client against the Rust client at 1 kHz",
    ));
    md.push_str(&ratio(
        find("event+load"),
        find("in-process+load"),
        "daemon round trip (event, load) against the in-process call",
    ));
    md.push_str(&ratio(
        find("event+flood"),
        find("event"),
        &format!("vehicle A while vehicle B of the same daemon is flooded at {flood_rate:.0} Hz, against A alone (floor: p99 ≤ 2×)"),
    ));
    md.push_str(&ratio(
        find("event+flood-pinned"),
        find("event"),
        &format!("the same, A's client and the flooder pinned to separate CPUs (B at {pinned_rate:.0} Hz): the daemon's isolation alone"),
    ));
    md.push_str("\n## Scaling\n\nSolve time against extra keep-out spheres (rows) through the same API:\n\n| k | filter p50 µs | Clarabel-only p50 µs |\n|---|---|---|\n");
    for (k, f, c) in &scaling {
        md.push_str(&format!("| {k} | {f:.2} | {c:.2} |\n"));
    }
    let s_fast = slope(
        &scaling
            .iter()
            .map(|(k, f, _)| (*k as f64, *f))
            .collect::<Vec<_>>(),
    );
    let s_clar = slope(
        &scaling
            .iter()
            .map(|(k, _, c)| (*k as f64, *c))
            .collect::<Vec<_>>(),
    );
    md.push_str(&format!("\nSlope: {s_fast:.3} µs per row with the exact path, {s_clar:.3} µs per row for Clarabel.\n\n"));
    md.push_str("Round trip against the number of vehicles (event, load): ");
    for n in [
        "event+load",
        "event-4-vehicles+load",
        "event-16-vehicles+load",
    ] {
        if let Some(r) = find(n) {
            md.push_str(&format!(
                "{} → p50 {:.1} / p99 {:.1} µs; ",
                r.vehicles, r.p50_us, r.p99_us
            ));
        }
    }
    md.push_str("\n\n## Fixed rates: event, hybrid, spin\n\n");
    md.push_str(&report::rate_table(&rows));
    md.push_str("\nFigure: `rates.svg` (p99 and daemon CPU against rate, each mode, without and with load).\n");
    md.push_str("\nRound trip against the tick rate (event, load): ");
    for n in ["event+load", "event-1000Hz+load", "event-4kHz+load"] {
        if let Some(r) = find(n) {
            let rate = if r.rate_hz > 0.0 {
                format!("{} Hz", r.rate_hz)
            } else {
                "free".into()
            };
            md.push_str(&format!(
                "{rate} → p50 {:.1} / p99 {:.1} µs; ",
                r.p50_us, r.p99_us
            ));
        }
    }
    md.push_str("\n\n## Floors (with background load)\n\n");
    let floor = |name: &str, what: &str, value: Option<f64>, limit: f64, unit: &str| match value {
        Some(v) => format!(
            "- {what}: {v:.2} {unit} against ≤ {limit} {unit}: {}\n",
            if v <= limit { "met" } else { "MISSED" }
        ),
        None => format!("- {what}: not measured ({name})\n"),
    };
    md.push_str(&floor(
        "in-process+load",
        "in-process filter p99",
        find("in-process+load").map(|r| r.p99_us),
        30.0,
        "µs",
    ));
    md.push_str(&floor(
        "event+load",
        "event-mode round trip p99",
        find("event+load").map(|r| r.p99_us),
        60.0,
        "µs",
    ));
    md.push_str(&floor(
        "spin+load",
        "spin-mode round trip p99",
        find("spin+load").map(|r| r.p99_us),
        40.0,
        "µs",
    ));
    md.push_str(&floor(
        "event-1000Hz+load",
        "daemon CPU at 1 kHz, event mode",
        find("event-1000Hz+load").and_then(|r| r.cpu_percent),
        10.0,
        "% of a core",
    ));
    md.push_str("\n## Floors of the wait modes (without load, same run)\n\n");
    md.push_str(&report::wait_floors(&rows));
    if let (Some(py), Some(ip)) = (find("python-cvxpy"), find("in-process")) {
        let x = py.p50_us / ip.p50_us;
        md.push_str(&format!(
            "- faster per tick than the Python reference (p50): {x:.0}× against ≥ 50×: {}\n",
            if x >= 50.0 { "met" } else { "MISSED" }
        ));
    }
    let filter_allocs = find("in-process").and_then(|r| r.allocs_per_tick);
    let loop_allocs = [Mode::Event, Mode::Hybrid, Mode::Spin]
        .map(|m| (m.as_str(), alloc_count::daemon_tick_allocs(m)));
    let all_zero = filter_allocs == Some(0.0) && loop_allocs.iter().all(|(_, a)| *a == Some(0.0));
    let measured = filter_allocs.is_some() && loop_allocs.iter().all(|(_, a)| a.is_some());
    md.push_str(&format!(
        "- allocations per tick: {} in the filter; in the daemon's serving loop {} against 0: {}\n",
        filter_allocs.map_or("–".into(), |a| format!("{a:.2}")),
        loop_allocs
            .iter()
            .map(|(m, a)| format!("{} ({m})", a.map_or("–".into(), |a| format!("{a:.2}"))))
            .collect::<Vec<_>>()
            .join(", "),
        if all_zero {
            "met"
        } else if measured {
            "MISSED"
        } else {
            "not measured"
        }
    ));
    md.push_str(&format!("\nFigures: `latency-percentiles.svg`; HdrHistogram interval log: `roundtrip.hlog`. Took {:.0} s.\n", started.elapsed().as_secs_f64()));
    std::fs::write(args.out.join("report.md"), &md)?;
    println!("{md}");
    Ok(())
}
