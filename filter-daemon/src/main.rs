//! `filter-daemon`: the Leash safety-filter sidecar.

use anyhow::Context;
use clap::{Parser, Subcommand};
use filter_daemon::daemon::realtime::{self, RealtimeOptions};
use filter_daemon::daemon::{Daemon, DaemonClock, DaemonConfig, LoopMode, RunOptions};
use filter_daemon::record::{RecordLimits, record};
use filter_daemon::{ConfigError, SafetyFilter};
use leash_contract::VehicleId;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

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
        #[arg(long, value_enum, default_value_t = filter_daemon::stats::StatsFormat::Text)]
        format: filter_daemon::stats::StatsFormat,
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
            filter_daemon::stats::view(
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
        "  envelope               ‖v‖ ≤ {:.2} m/s (proof admits {:.2}), the tension's pull down the tether (T·z/‖p‖) ≤ {:.2} N, tether weight {:.2} N",
        g.envelope_speed_mps, g.max_envelope_speed_mps, g.envelope_tension_n, g.tether_weight_n
    );
    println!(
        "  rest offset            {:.3} m inside L_eff when pushed outward at the steady error bound",
        g.rest_offset_m
    );
    match f.tether.tension_limit_n() {
        Some(limit) => println!(
            "  tether tension         ≤ {limit:.1} N (working load {:.1} N, drum {}), K {:.0} N/m, rate {:.1} 1/s",
            f.tether.working_load_n.unwrap_or(limit),
            f.tether
                .drum_torque_limit_nm
                .map_or("holds any tension".to_owned(), |t| format!(
                    "holds {:.1} N",
                    t / f.tether.drum_radius_m
                )),
            f.tether.stiffness_npm,
            f.tether.rate_per_s
        ),
        None => println!("  tether tension         not guarded (no tether.working-load-n)"),
    }
    if f.tether.commands_winch {
        println!(
            "  commanded drum's top   where its pull down the tether would pass {:.2} N, down to {}",
            g.envelope_tension_n,
            filter
                .lowest_band_top_n()
                .map_or("the pull's".to_owned(), |n| format!(
                    "{n:.1} N (the floor and the band its rows need)"
                ))
        );
    }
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
