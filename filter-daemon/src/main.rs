//! `filter-daemon`: the Leash safety-filter sidecar.

use anyhow::Context;
use clap::{Parser, Subcommand};
use filter_daemon::daemon::realtime::{self, RealtimeOptions};
use filter_daemon::daemon::{Daemon, DaemonClock, DaemonConfig, LoopMode, RunOptions};
use filter_daemon::record::{RecordLimits, record};
use filter_daemon::stats::{DiagnosticsReader, VehicleStats, discover_vehicles};
use filter_daemon::{ConfigError, SafetyFilter};
use iceoryx2::prelude::*;
use leash_contract::VehicleId;
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Exit codes (sysexits.h), also listed by `--help`.
mod exit {
    /// A failure while running (IPC, I/O, a replay that differs under `--check`).
    pub const FAILURE: u8 = 1;
    /// EX_USAGE: the command line is wrong.
    pub const USAGE: u8 = 64;
    /// EX_CONFIG: the configuration file is refused; the message names the key. The systemd
    /// unit does not restart on it (`RestartPreventExitStatus=78`).
    pub const CONFIG: u8 = 78;
}

const EXIT_CODES_HELP: &str = "\
Exit codes:
  0   success (`run`: a clean stop on SIGINT or SIGTERM)
  1   failure while running (IPC, I/O; `replay --check`: the replay differs from the recording)
  64  usage error (EX_USAGE): unknown option, missing argument
  78  configuration refused (EX_CONFIG): the message names the key; systemd does not restart";

#[derive(Parser, Debug)]
#[command(
    name = "filter-daemon",
    version,
    about = "Leash: CBF-QP tether safety filter sidecar over iceoryx2",
    after_help = EXIT_CODES_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ClockArg {
    Monotonic,
    Stamps,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve vehicles until SIGINT or SIGTERM.
    Run {
        /// Configuration file (TOML). Required: the daemon never flies a built-in vehicle by
        /// accident. deploy/config/filter-daemon.toml documents every key.
        #[arg(long)]
        config: PathBuf,
        /// Vehicle id to serve; repeatable. Overrides `daemon.vehicles` of the config.
        #[arg(long = "vehicle")]
        vehicles: Vec<String>,
        /// Write the HdrHistogram interval log (ns) to this file.
        #[arg(long)]
        histogram_log: Option<PathBuf>,
        /// Busy-poll instead of sleeping on events (for a dedicated core).
        #[arg(long)]
        spin: bool,
        /// Real-time mode: mlockall and SCHED_FIFO at --rt-priority. Steps the OS refuses are
        /// reported and skipped.
        #[arg(long)]
        rt: bool,
        /// SCHED_FIFO priority for --rt (1-99).
        #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(i32).range(1..=99))]
        rt_priority: i32,
        /// Pin the daemon to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
        /// The clock state ages are judged by; overrides `daemon.clock`. `stamps`: the nominal
        /// command's own stamp, for simulators and benchmarks that stamp in their own time.
        #[arg(long, value_enum)]
        clock: Option<ClockArg>,
    },
    /// Validate a configuration file: exit 0 with a summary, or 78 naming the bad key.
    CheckConfig {
        /// The file to check.
        path: PathBuf,
    },
    /// Print a running daemon's counters and latency percentiles, per vehicle.
    Stats {
        /// Vehicle id; repeatable. Every vehicle served on this host when absent.
        #[arg(long = "vehicle")]
        vehicles: Vec<String>,
        /// `text` for people, `json` (a list of objects, one per vehicle) for scripts.
        #[arg(long, value_enum, default_value_t = StatsFormat::Text)]
        format: StatsFormat,
        /// A live view: one line per vehicle with rates, status counts, latency and misses,
        /// refreshed every --period-s until interrupted (or --count refreshes).
        #[arg(long)]
        watch: bool,
        /// Refresh period of --watch, s.
        #[arg(long, default_value_t = 1.0)]
        period_s: f64,
        /// Stop --watch after this many refreshes.
        #[arg(long)]
        count: Option<u64>,
        /// How long to wait for a diagnostics sample, ms.
        #[arg(long, default_value_t = 7000)]
        timeout_ms: u64,
    },
    /// Record a vehicle's live state, nominal and filtered traffic in the replay schema.
    Record {
        /// Vehicle id.
        #[arg(long)]
        vehicle: String,
        /// Output CSV.
        #[arg(long)]
        output: PathBuf,
        /// Stop after this many rows (else on SIGINT or SIGTERM).
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
    },
    /// Run recorded ticks from CSV through the same filter, offline.
    Replay {
        /// Input CSV in the tick schema (a recording, plant-sim telemetry, or hand-written with
        /// at least the required columns; extra columns pass through).
        #[arg(long)]
        input: PathBuf,
        /// Output CSV.
        #[arg(long)]
        output: PathBuf,
        /// Configuration file the recording was made with. Required, as for `run`.
        #[arg(long)]
        config: PathBuf,
        /// Exit 1 unless every recorded answer is reproduced bit for bit.
        #[arg(long)]
        check: bool,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum StatsFormat {
    Text,
    Json,
}

fn bad_config(e: &ConfigError) -> ExitCode {
    eprintln!("filter-daemon: {e}");
    ExitCode::from(exit::CONFIG)
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { exit::USAGE } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    filter_daemon::logging::init("info");
    let result = match cli.command {
        Command::Run {
            config,
            vehicles,
            histogram_log,
            spin,
            rt,
            rt_priority,
            cpu,
            clock,
        } => {
            let mut cfg = match DaemonConfig::from_file(&config) {
                Ok(c) => c,
                Err(e) => return bad_config(&e),
            };
            match clock {
                Some(ClockArg::Monotonic) => cfg.daemon.clock = DaemonClock::Monotonic,
                Some(ClockArg::Stamps) => cfg.daemon.clock = DaemonClock::Stamps,
                None => {}
            }
            let opts = RealtimeOptions {
                rt,
                no_fifo: spin,
                priority: rt_priority,
                cpu,
            };
            let guard = realtime::apply(&opts);
            for refused in &guard.refused {
                tracing::warn!("real-time set-up refused, continuing without it: {refused}");
            }
            if rt && guard.refused.is_empty() {
                tracing::info!(
                    priority = rt_priority,
                    "real-time mode: memory locked, SCHED_FIFO, PM QoS 0 µs"
                );
            }
            tracing::info!(
                config = %config.display(),
                l_max_m = cfg.filter.barrier.l_max_m,
                mass_kg = cfg.filter.vehicle.mass_kg,
                "configuration loaded"
            );
            let result = run(cfg, vehicles, histogram_log, spin);
            drop(guard);
            result
        }
        Command::CheckConfig { path } => match DaemonConfig::from_file(&path) {
            Ok(cfg) => {
                print_summary(&path, &cfg);
                Ok(())
            }
            Err(e) => return bad_config(&e),
        },
        Command::Stats {
            vehicles,
            format,
            watch,
            period_s,
            count,
            timeout_ms,
        } => {
            if !(period_s.is_finite() && period_s > 0.0) {
                eprintln!("filter-daemon: --period-s must be a positive number of seconds");
                return ExitCode::from(exit::USAGE);
            }
            stats(
                &vehicles,
                format,
                watch.then_some((Duration::from_secs_f64(period_s), count)),
                Duration::from_millis(timeout_ms),
            )
        }
        Command::Record {
            vehicle,
            output,
            count,
            duration_s,
        } => record_cmd(&vehicle, &output, count, duration_s),
        Command::Replay {
            input,
            output,
            config,
            check,
        } => {
            let cfg = match DaemonConfig::from_file(&config) {
                Ok(c) => c,
                Err(e) => return bad_config(&e),
            };
            replay(cfg, &input, &output, check)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("filter-daemon: {e:#}");
            ExitCode::from(exit::FAILURE)
        }
    }
}

fn run(
    cfg: DaemonConfig,
    vehicles: Vec<String>,
    histogram_log: Option<PathBuf>,
    spin: bool,
) -> anyhow::Result<()> {
    let ids = if vehicles.is_empty() {
        cfg.daemon.vehicles.clone()
    } else {
        vehicles
    };
    let vehicles = ids
        .iter()
        .map(|v| VehicleId::new(v).with_context(|| format!("--vehicle {v:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mode = if spin {
        LoopMode::Spin
    } else {
        LoopMode::Event
    };
    let options = RunOptions {
        vehicles,
        mode,
        histogram_log,
        handle_signals: true,
    };
    let mut daemon = Daemon::new(cfg, &options)?;
    tracing::info!(mode = ?mode, "filter-daemon running");
    daemon.run(mode)
}

fn print_summary(path: &Path, cfg: &DaemonConfig) {
    let filter = match SafetyFilter::new(cfg.filter.clone()) {
        Ok(f) => f,
        Err(e) => {
            println!("{e}");
            return;
        }
    };
    let g = filter.gains();
    let f = &cfg.filter;
    println!("{}: valid", path.display());
    println!(
        "  vehicles               {}",
        cfg.daemon.vehicles.join(", ")
    );
    println!(
        "  tether reach L_max     {:.3} m (enforced {:.3} m, margin {:.3} m)",
        f.barrier.l_max_m, g.l_eff_m, g.margin_m
    );
    if f.barrier.predict_delay {
        println!(
            "  unpredicted ticks      enforced {:.3} m (lag margin {:.3} m), ‖v‖ ≤ {:.2} m/s",
            f.barrier.l_max_m - g.unpredicted_margin_m,
            g.unpredicted_margin_m,
            g.unpredicted_speed_mps
        );
    }
    if f.barrier.predict_delay {
        let r = &f.robust;
        println!(
            "  inner-loop error       {:.2} m/s² steady, + {:.2} per m/s² of command spread over {:.2} s, ≤ {:.2} m/s²",
            r.inner_loop_error_at(Some(0.0)),
            if r.inner_loop_steady_error_mps2.is_some() {
                r.inner_loop_error_per_step
            } else {
                0.0
            },
            r.inner_loop_settle_s,
            r.inner_loop_error_mps2
        );
    }
    println!("  ground z_min           {:.3} m", f.barrier.ground_z_min_m);
    println!(
        "  thrust / weight        {:.2} (min {:.2}), tilt ≤ {:.1}°",
        f.limits.thrust_to_weight, f.limits.min_thrust_to_weight, f.limits.max_tilt_deg
    );
    let r = &f.robust;
    println!(
        "  declared bounds        ‖d‖ ≤ {:.2} m/s², ‖ḋ‖ ≤ {:.2} m/s³, tension ±{:.2} N, mass ±{:.0} %, velocity noise {:.3} m/s",
        r.max_disturbance_mps2,
        r.max_disturbance_rate_mps3,
        r.tension_error_n,
        r.mass_error * 100.0,
        r.velocity_noise_mps
    );
    println!(
        "  authority left         {:.3} m/s² (worst direction), {:.3} m/s² upward; hover ball {:.3}",
        g.authority_mps2, g.ground_authority_mps2, g.hover_ball_mps2
    );
    println!(
        "  braking curve          a_b {:.3} m/s², recovery γ {:.2} 1/s, smoothing {:.2} m/s",
        g.braking_accel_mps2, g.recovery_rate_per_s, g.curve_smoothing_mps
    );
    println!(
        "  observer               λ {:.1} 1/s, error ≤ {:.3} m/s² steady, {:.3} m/s² after a reset",
        r.observer_bandwidth_per_s, g.observer_error_mps2, g.observer_initial_error_mps2
    );
    println!(
        "  envelope               ‖v‖ ≤ {:.2} m/s (proof admits {:.2}), tension ≤ {:.2} N, tether weight {:.2} N",
        g.envelope_speed_mps, g.max_envelope_speed_mps, g.envelope_tension_n, g.tether_weight_n
    );
    println!(
        "  rest offset            {:.3} m inside L_eff when pushed outward at the steady error bound",
        g.rest_offset_m
    );
    println!(
        "  solver                 ≤ {} iterations, ≤ {} µs, fast path {}",
        f.solver.max_iter, f.solver.time_limit_us, f.solver.fast_path
    );
    println!(
        "  state age / watchdog   {} ms / {} ms, fallback {} Hz",
        cfg.daemon.max_state_age_ms, cfg.daemon.watchdog_timeout_ms, cfg.daemon.fallback_rate_hz
    );
    println!("  tick budget            {} µs", cfg.daemon.tick_budget_us);
}

fn stats(
    vehicles: &[String],
    format: StatsFormat,
    watch: Option<(Duration, Option<u64>)>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let discovered = vehicles.is_empty();
    let ids = if discovered {
        let found = discover_vehicles(&node);
        if found.is_empty() {
            anyhow::bail!("no vehicle is served on this host (no leash/*/diagnostics service)");
        }
        found
    } else {
        vehicles
            .iter()
            .map(|v| VehicleId::new(v).with_context(|| format!("--vehicle {v:?}")))
            .collect::<anyhow::Result<_>>()?
    };
    let mut readers = Vec::with_capacity(ids.len());
    for id in &ids {
        match DiagnosticsReader::open(&node, id) {
            Ok(r) => readers.push(r),
            // Discovered, then gone before it could be opened: its daemon has just stopped.
            Err(e) if discovered => eprintln!("filter-daemon: vehicle {id} left out: {e:#}"),
            Err(e) => return Err(e),
        }
    }
    if readers.is_empty() {
        anyhow::bail!("no vehicle is served on this host any more");
    }
    // The first sample of every vehicle, within the timeout (diagnostics keep one in history).
    let start = Instant::now();
    let mut latest: Vec<Option<leash_contract::Diagnostics>> = vec![None; readers.len()];
    while latest.iter().any(Option::is_none) {
        for (slot, r) in latest.iter_mut().zip(&readers) {
            if let Some(d) = r.latest()? {
                *slot = Some(d);
            }
        }
        if latest.iter().any(Option::is_none) && start.elapsed() >= timeout {
            let silent: Vec<&str> = latest
                .iter()
                .zip(&readers)
                .filter(|(d, _)| d.is_none())
                .map(|(_, r)| r.vehicle.as_str())
                .collect();
            // A vehicle asked for by name must answer. One found by discovery may be a
            // daemon that is stopping or has died, leaving its service behind: say so and
            // report the others, unless none answered.
            if !discovered || silent.len() == readers.len() {
                anyhow::bail!(
                    "no diagnostics from vehicle {} within {timeout:?}",
                    silent.join(", ")
                );
            }
            eprintln!(
                "filter-daemon: no diagnostics from vehicle {} within {timeout:?}; left out",
                silent.join(", ")
            );
            let kept: Vec<bool> = latest.iter().map(Option::is_some).collect();
            let mut keep = kept.iter();
            readers.retain(|_| *keep.next().unwrap_or(&false));
            latest.retain(Option::is_some);
        }
        if node.wait(Duration::from_millis(20)).is_err() {
            return Ok(());
        }
    }
    let report = |latest: &[Option<leash_contract::Diagnostics>]| -> Vec<VehicleStats> {
        latest
            .iter()
            .zip(&readers)
            .filter_map(|(d, r)| {
                d.as_ref()
                    .map(|d| VehicleStats::from_diagnostics(&r.vehicle, d))
            })
            .collect()
    };
    let Some((period, count)) = watch else {
        let stats = report(&latest);
        match format {
            StatsFormat::Json => println!("{}", serde_json::to_string_pretty(&stats)?),
            StatsFormat::Text => stats.iter().for_each(|s| print!("{}", s.to_text())),
        }
        return Ok(());
    };
    // --watch: rates between the two newest samples of each vehicle.
    let mut previous: BTreeMap<String, VehicleStats> = BTreeMap::new();
    let mut rates: BTreeMap<String, f64> = BTreeMap::new();
    let terminal = std::io::stdout().is_terminal();
    let mut refreshes = 0u64;
    loop {
        for (slot, r) in latest.iter_mut().zip(&readers) {
            if let Some(d) = r.latest()? {
                *slot = Some(d);
            }
        }
        let stats = report(&latest);
        for s in &stats {
            if let Some(p) = previous.get(&s.vehicle)
                && s.uptime_s > p.uptime_s
            {
                let rate = (s.ticks.saturating_sub(p.ticks)) as f64 / (s.uptime_s - p.uptime_s);
                rates.insert(s.vehicle.clone(), rate);
            }
            if previous
                .get(&s.vehicle)
                .is_none_or(|p| p.uptime_s != s.uptime_s)
            {
                previous.insert(s.vehicle.clone(), s.clone());
            }
        }
        match format {
            StatsFormat::Json => println!("{}", serde_json::to_string(&stats)?),
            StatsFormat::Text => {
                if terminal {
                    print!("\x1b[2J\x1b[H"); // clear the screen, as `top` does
                }
                println!(
                    "{:<16} {:<8} {:>8} {:>8} {:>9} {:>9} {:>8} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8}",
                    "vehicle",
                    "state",
                    "up s",
                    "ticks/s",
                    "passthru",
                    "modified",
                    "fallback",
                    "misses",
                    "rej",
                    "e2e p50",
                    "p99",
                    "p99.9",
                    "max µs"
                );
                for s in &stats {
                    let e2e = s.latency.get("end_to_end");
                    let p = |f: fn(&filter_daemon::stats::Percentiles) -> f64| e2e.map_or(0.0, f);
                    println!(
                        "{:<16} {:<8} {:>8.1} {:>8.1} {:>9} {:>9} {:>8} {:>6} {:>6} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                        s.vehicle,
                        s.state,
                        s.uptime_s,
                        rates.get(&s.vehicle).copied().unwrap_or(0.0),
                        s.passthrough,
                        s.modified,
                        s.fallback,
                        s.deadline_misses,
                        s.rejected_samples,
                        p(|p| p.p50_us),
                        p(|p| p.p99_us),
                        p(|p| p.p999_us),
                        p(|p| p.max_us),
                    );
                }
                if !terminal {
                    println!();
                }
            }
        }
        refreshes += 1;
        if count.is_some_and(|n| refreshes >= n) || node.wait(period).is_err() {
            return Ok(());
        }
    }
}

fn record_cmd(
    vehicle: &str,
    output: &Path,
    count: Option<u64>,
    duration_s: Option<f64>,
) -> anyhow::Result<()> {
    let id = VehicleId::new(vehicle).with_context(|| format!("--vehicle {vehicle:?}"))?;
    let duration = duration_s
        .map(|d| {
            anyhow::ensure!(d.is_finite() && d > 0.0, "--duration-s must be positive");
            Ok(Duration::from_secs_f64(d))
        })
        .transpose()?;
    let file = std::fs::File::create(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let summary = record(
        &id,
        std::io::BufWriter::new(file),
        RecordLimits {
            rows: count,
            duration,
        },
    )?;
    println!(
        "recorded {} ticks of vehicle {id} into {} ({} answers without their inputs and {} watchdog fallbacks left out)",
        summary.rows,
        output.display(),
        summary.unmatched,
        summary.watchdog
    );
    Ok(())
}

fn replay(mut cfg: DaemonConfig, input: &Path, output: &Path, check: bool) -> anyhow::Result<()> {
    // Offline results must not depend on machine load: the wall-time bound is lifted, the
    // iteration bound stays.
    cfg.filter.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(cfg.filter)?;
    let reader =
        std::fs::File::open(input).with_context(|| format!("cannot open {}", input.display()))?;
    let writer = std::fs::File::create(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let summary = filter_daemon::replay::replay(
        &mut filter,
        std::io::BufReader::new(reader),
        std::io::BufWriter::new(writer),
    )?;
    println!(
        "replayed {} rows into {} ({} unparsable, {} fallback)",
        summary.rows,
        output.display(),
        summary.unparsable_rows,
        summary.fallback_rows
    );
    if summary.recorded_rows > 0 {
        println!(
            "recorded answers: {} of {} reproduced bit for bit{}",
            summary.recorded_rows - summary.differing_rows,
            summary.recorded_rows,
            summary
                .first_difference
                .map_or(String::new(), |r| format!(" (first difference in row {r})"))
        );
    }
    if check && (summary.recorded_rows == 0 || summary.differing_rows > 0) {
        anyhow::bail!(
            "--check: {} of {} recorded answers differ",
            summary.differing_rows,
            summary.recorded_rows
        );
    }
    Ok(())
}
