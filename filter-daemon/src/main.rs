//! `filter-daemon`: the Leash safety-filter sidecar.

use anyhow::Context;
use clap::{Parser, Subcommand};
use client_sdk::{Diagnostics, FallbackReason, ServiceNames, VehicleId};
use filter_daemon::daemon::realtime::{self, RealtimeOptions};
use filter_daemon::daemon::{Daemon, DaemonClock, DaemonConfig, LoopMode, RunOptions};
use filter_daemon::{ConfigError, SafetyFilter};
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Exit code for a refused configuration.
const EXIT_BAD_CONFIG: u8 = 2;

#[derive(Parser, Debug)]
#[command(
    name = "filter-daemon",
    version,
    about = "Leash: CBF-QP tether safety filter sidecar over iceoryx2"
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
        /// Configuration file (TOML); built-in defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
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
    /// Validate a configuration file: exit 0 with a summary, or 2 naming the bad key.
    CheckConfig {
        /// The file to check.
        path: PathBuf,
    },
    /// Print a running daemon's counters and latency percentiles for one vehicle.
    Stats {
        /// Vehicle id.
        #[arg(long)]
        vehicle: String,
        /// How long to wait for a diagnostics sample, ms.
        #[arg(long, default_value_t = 7000)]
        timeout_ms: u64,
    },
    /// Run recorded ticks from CSV through the same filter, offline.
    Replay {
        /// Input CSV (header row; extra columns pass through).
        #[arg(long)]
        input: PathBuf,
        /// Output CSV.
        #[arg(long)]
        output: PathBuf,
        /// Configuration file; built-in defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn load_config(path: Option<&Path>) -> Result<DaemonConfig, ConfigError> {
    match path {
        Some(p) => DaemonConfig::from_file(p),
        None => Ok(DaemonConfig::default()),
    }
}

fn bad_config(e: &ConfigError) -> ExitCode {
    eprintln!("filter-daemon: {e}");
    ExitCode::from(EXIT_BAD_CONFIG)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    // iceoryx2 logs to the console by itself; keep it to errors unless asked (IOX2_LOG_LEVEL).
    set_log_level_from_env_or(LogLevel::Error);
    let cli = Cli::parse();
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
            let mut cfg = match load_config(config.as_deref()) {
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
            vehicle,
            timeout_ms,
        } => stats(&vehicle, Duration::from_millis(timeout_ms)),
        Command::Replay {
            input,
            output,
            config,
        } => {
            let cfg = match load_config(config.as_deref()) {
                Ok(c) => c,
                Err(e) => return bad_config(&e),
            };
            replay(cfg, &input, &output)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("filter-daemon: {e:#}");
            ExitCode::FAILURE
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

fn stats(vehicle: &str, timeout: Duration) -> anyhow::Result<()> {
    let id = VehicleId::new(vehicle)?;
    let names = ServiceNames::for_vehicle(&id);
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let name = ServiceName::new(&names.diagnostics).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let service = node
        .service_builder(&name)
        .publish_subscribe::<Diagnostics>()
        .open()
        .map_err(|e| anyhow::anyhow!("no daemon serves vehicle {id} ({e:?})"))?;
    let sub = service
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let start = Instant::now();
    loop {
        let mut last = None;
        while let Some(sample) = sub.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            last = Some(*sample);
        }
        if let Some(d) = last {
            print_diagnostics(&id, &d);
            return Ok(());
        }
        if start.elapsed() >= timeout {
            anyhow::bail!("no diagnostics from vehicle {id} within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn print_diagnostics(id: &VehicleId, d: &Diagnostics) {
    let us = |ns: u64| ns as f64 / 1000.0;
    let state = if d.daemon_state == client_sdk::DaemonState::Stopping as u8 {
        "stopping"
    } else {
        "running"
    };
    println!(
        "vehicle {id}: {state}, up {:.1} s",
        d.uptime_ns as f64 * 1e-9
    );
    println!(
        "  ticks {}  passthrough {}  modified {}  fallback {}  deadline misses {}  rejected {}",
        d.ticks, d.passthrough, d.modified, d.fallback, d.deadline_misses, d.rejected_samples
    );
    for r in FallbackReason::ALL.iter().skip(1) {
        let n = d.fallback_by_reason[*r as usize];
        if n > 0 {
            println!("    fallback {:<24} {n}", r.as_str());
        }
    }
    let [dx, dy, dz] = d.disturbance_mps2;
    println!(
        "  beyond declared bounds {}  maximum brake {}  command period {:.2} ms  margin {:.3} m",
        d.bound_exceeded,
        d.max_brake,
        d.command_period_s * 1e3,
        d.margin_m
    );
    println!("  disturbance estimate  ({dx:+.3}, {dy:+.3}, {dz:+.3}) m/s²");
    println!("  latency (µs)   count      p50      p99    p99.9      max");
    for (name, s) in [
        ("solve", d.solve),
        ("tick", d.tick),
        ("end-to-end", d.end_to_end),
    ] {
        println!(
            "  {name:<12} {:>7} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
            s.count,
            us(s.p50_ns),
            us(s.p99_ns),
            us(s.p999_ns),
            us(s.max_ns)
        );
    }
}

fn replay(mut cfg: DaemonConfig, input: &Path, output: &Path) -> anyhow::Result<()> {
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
    Ok(())
}
