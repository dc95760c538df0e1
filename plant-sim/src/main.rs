//! `plant-sim`: runs scenarios of the tethered UAV through Leash and writes telemetry, plots and
//! a summary. `plant-sim demo` is Leash's main job on a machine without a drone.

use anyhow::bail;
use clap::{Parser, Subcommand, ValueEnum};
use client_sdk::prelude::*;
use filter_daemon::SafetyFilter;
use plant_sim::daemon_process::{daemon_binary, start_for_scenario, start_on_wall_clock};
use plant_sim::output;
use plant_sim::scenario::Scenario;
use plant_sim::sim::{
    FilterLink, RunSummary, Sample, TickSample, default_tick_every, run_recorded,
};
use std::path::{Path, PathBuf};

use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "plant-sim",
    version,
    about = "The paper's tethered UAV closing the loop through Leash"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Mode {
    /// Each physics tick is one round trip through filter-daemon; deterministic, faster than real time.
    Lockstep,
    /// Through filter-daemon, paced at the physics step in wall-clock time.
    Realtime,
    /// The filter library called directly.
    InProcess,
    /// No filter: shows what happens without Leash.
    Off,
}

/// The daemon a run talks to (`run` in lockstep or realtime mode, `mavlink`).
#[derive(clap::Args, Debug)]
struct DaemonArgs {
    /// Start a filter-daemon with the scenario's filter as a child process for this run, its
    /// config and log in --out (`run`: lockstep and realtime modes; `mavlink`: on the daemon's
    /// own clock, for the MAVLink bridge).
    #[arg(long)]
    spawn_daemon: bool,
    /// Vehicle id served by the daemon.
    #[arg(long, default_value = "sim")]
    vehicle: String,
    /// The filter-daemon binary; default: next to this binary, built on demand under cargo.
    #[arg(long)]
    daemon: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run one scenario.
    Run {
        /// Scenario file (TOML, see plant-sim/SCENARIOS.md).
        #[arg(long)]
        scenario: PathBuf,
        /// How to reach the filter.
        #[arg(long, value_enum, default_value_t = Mode::Lockstep)]
        mode: Mode,
        /// Output directory.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        #[command(flatten)]
        link: DaemonArgs,
        /// Control ticks per telemetry row; default: about 100 rows per simulated second.
        /// 1 keeps every tick, and `filter-daemon replay --check` then reproduces the run.
        #[arg(long)]
        telemetry_every: Option<usize>,
    },
    /// Fly a grid of disturbances, errors, periods and targets (and, with its `[tether]` axes,
    /// the drum's and the tether's limits) in process, in parallel; write sweep.json, sweep.md
    /// and heat maps. Exits non-zero if a cell inside the declared bounds left the sphere, hit
    /// the ground, or had the tension above the working load or the payout above the drum's
    /// limit, or if a cell did not run.
    Sweep {
        /// Grid file (TOML, see plant-sim/SCENARIOS.md); default: the shipped
        /// `sweeps/default.toml` (found as described in plant-sim/SCENARIOS.md).
        #[arg(long)]
        grid: Option<PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "out/sweep")]
        out: PathBuf,
        /// Worker threads; default: the available cores.
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// List the shipped scenarios and where they were found.
    Scenarios {
        /// Scenario directory; default: the shipped scenarios.
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// The scenario's vehicle behind a MAVLink link over UDP, as PX4 SITL would be: heartbeats,
    /// LOCAL_POSITION_NED (or ODOMETRY), ATTITUDE and the tether station's NAMED_VALUE_FLOATs
    /// out; offboard setpoints, commands and parameters in (plant-sim/src/sitl.rs lists what is
    /// emulated). Flies in real time for --duration-s and prints (and writes) the ground truth.
    Mavlink {
        /// Scenario file: the vehicle, its disturbances and L_max (its reference is not used).
        #[arg(long)]
        scenario: PathBuf,
        /// Where the vehicle receives MAVLink (PX4 SITL: 14580).
        #[arg(long, default_value = "127.0.0.1:14580")]
        listen: std::net::SocketAddr,
        /// Where it sends until someone talks to it, then to the last sender (PX4 SITL: 14540).
        #[arg(long, default_value = "127.0.0.1:14540")]
        remote: std::net::SocketAddr,
        /// Rate of the state and tether messages, Hz.
        #[arg(long, default_value_t = 50.0)]
        telemetry_hz: f64,
        /// Send ODOMETRY instead of LOCAL_POSITION_NED.
        #[arg(long)]
        odometry: bool,
        #[command(flatten)]
        winch: leash_mavlink::convert::WinchArg,
        /// Wall-clock time to fly, s.
        #[arg(long, default_value_t = 60.0)]
        duration_s: f64,
        /// Write the ground-truth summary here (JSON).
        #[arg(long)]
        summary: Option<PathBuf>,
        #[command(flatten)]
        link: DaemonArgs,
        /// Directory for the spawned daemon's config and log.
        #[arg(long, default_value = "out/mavlink")]
        out: PathBuf,
    },
    /// Run every shipped scenario through a spawned filter-daemon and write everything to --out.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Scenario directory; default: the shipped scenarios.
        #[arg(long)]
        scenarios: Option<PathBuf>,
        /// The filter-daemon binary; default: next to this binary, built on demand under cargo.
        #[arg(long)]
        daemon: Option<PathBuf>,
    },
}

fn link_for(mode: Mode, scenario: &Scenario, vehicle: &str) -> anyhow::Result<FilterLink> {
    Ok(match mode {
        Mode::InProcess => {
            FilterLink::InProcess(Box::new(SafetyFilter::new(scenario.filter_config())?))
        }
        Mode::Off => FilterLink::Off,
        Mode::Lockstep | Mode::Realtime => FilterLink::Daemon {
            client: Box::new(
                Client::builder()
                    .vehicle(vehicle)
                    .deadline(Duration::from_millis(50))
                    .create()?,
            ),
            realtime: mode == Mode::Realtime,
        },
    })
}

struct Outcome {
    summary: RunSummary,
    samples: Vec<Sample>,
    ticks: Vec<TickSample>,
    latencies: Vec<f64>,
}

fn run_one(
    scenario: &Scenario,
    mode: Mode,
    vehicle: &str,
    tick_every: Option<usize>,
) -> anyhow::Result<Outcome> {
    let mut link = link_for(mode, scenario, vehicle)?;
    let every = tick_every.unwrap_or_else(|| default_tick_every(scenario));
    let (summary, samples, ticks) = run_recorded(scenario, &mut link, 10, every)?;
    let latencies = samples.iter().map(|s| s.latency_us).collect();
    Ok(Outcome {
        summary,
        samples,
        ticks,
        latencies,
    })
}

fn write_outputs(
    dir: &Path,
    runs: &[RunSummary],
    off: &[RunSummary],
    lat: &[(String, Vec<f64>)],
) -> anyhow::Result<String> {
    output::write_summary_json(&dir.join("summary.json"), runs)?;
    let json_off = serde_json::json!({ "scenarios": runs, "filter_off": off });
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&json_off)?,
    )?;
    output::latency_plot(&dir.join("latency.svg"), lat)?;
    let mut md = output::markdown_table(runs);
    if !off.is_empty() {
        md.push_str("\nThe same scenarios with the filter off:\n\n");
        md.push_str(&output::markdown_table(off));
    }
    std::fs::write(dir.join("summary.md"), &md)?;
    Ok(md)
}

/// Set by SIGINT or SIGTERM: `plant-sim mavlink` then ends its flight and writes its summary.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn request_stop(_: libc::c_int) {
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
}

fn install_stop_handler() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, request_stop as *const () as libc::sighandler_t);
        }
    }
}

fn main() -> anyhow::Result<()> {
    filter_daemon::logging::init("warn");
    match Cli::parse().command {
        Cmd::Run {
            scenario,
            mode,
            out,
            link:
                DaemonArgs {
                    spawn_daemon,
                    vehicle,
                    daemon,
                },
            telemetry_every,
        } => {
            let sc = Scenario::from_file(&scenario)?;
            std::fs::create_dir_all(&out)?;
            let child = if spawn_daemon && matches!(mode, Mode::Lockstep | Mode::Realtime) {
                Some(start_for_scenario(
                    &daemon_binary(daemon.as_deref())?,
                    &sc,
                    &vehicle,
                    &out,
                )?)
            } else {
                None
            };
            let o = run_one(&sc, mode, &vehicle, telemetry_every)?;
            if let Some(c) = child {
                c.stop()?;
            }
            output::write_telemetry(&out.join(format!("{}.csv", sc.name)), &o.ticks)?;
            output::scenario_plots(&out, &o.summary, &o.samples, None)?;
            let md = write_outputs(
                &out,
                std::slice::from_ref(&o.summary),
                &[],
                &[(sc.name.clone(), o.latencies)],
            )?;
            println!("{md}");
            let s = &o.summary;
            if (s.violation_ticks > 0 || s.ground_violation_ticks > 0) && mode != Mode::Off {
                bail!(
                    "{}: ‖p‖ exceeded L_max on {} ticks, z < 0 on {} ticks",
                    sc.name,
                    s.violation_ticks,
                    s.ground_violation_ticks
                );
            }
        }
        Cmd::Mavlink {
            scenario,
            listen,
            remote,
            telemetry_hz,
            odometry,
            winch,
            duration_s,
            summary,
            link:
                DaemonArgs {
                    spawn_daemon,
                    vehicle,
                    daemon,
                },
            out,
        } => {
            let sc = Scenario::from_file(&scenario)?;
            if !(telemetry_hz.is_finite() && (1.0..=1000.0).contains(&telemetry_hz)) {
                bail!("--telemetry-hz {telemetry_hz} must be in [1, 1000]");
            }
            if !(duration_s.is_finite() && duration_s > 0.0) {
                bail!("--duration-s {duration_s} must be > 0");
            }
            let child = if spawn_daemon {
                std::fs::create_dir_all(&out)?;
                let binary = daemon_binary(daemon.as_deref())?;
                Some(start_on_wall_clock(
                    &binary,
                    &sc,
                    &vehicle,
                    &out,
                    1.0 / telemetry_hz,
                )?)
            } else {
                None
            };
            let cfg = plant_sim::sitl::SitlConfig {
                listen,
                remote,
                telemetry_hz,
                odometry,
                winch_ned: winch.frames().winch_ned,
                duration_s,
            };
            eprintln!(
                "plant-sim: {} behind MAVLink on {listen}, sending to {remote}, for {duration_s} s",
                sc.name
            );
            install_stop_handler();
            let result = plant_sim::sitl::run(&sc, &cfg, &STOP);
            if let Some(c) = child {
                c.stop()?;
            }
            let s = result?;
            let json = serde_json::to_string_pretty(&s)?;
            if let Some(path) = summary {
                std::fs::write(&path, &json)?;
            }
            println!("{json}");
        }
        Cmd::Scenarios { dir } => {
            let (dir, files) = plant_sim::data::scenario_files(dir.as_deref())?;
            println!("scenarios in {}:", dir.display());
            for f in files {
                let sc = Scenario::from_file(&f)?;
                println!(
                    "  {:<20} {:>5.0} s  {}",
                    sc.name, sc.duration_s, sc.description
                );
            }
        }
        Cmd::Sweep { grid, out, jobs } => {
            let grid = match grid {
                Some(g) => g,
                None => plant_sim::data::data_file("sweeps", "default.toml")?,
            };
            let g = plant_sim::sweep::Grid::from_file(&grid)?;
            let jobs =
                jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let cells = plant_sim::sweep::run_grid(&g, jobs, true);
            let md = plant_sim::sweep_report::write_report(&g, &cells, &out)?;
            println!("{md}");
            println!("sweep.json, sweep.md and heat maps in {}", out.display());
            let bad = cells.iter().filter(|c| {
                (c.inside_bounds
                    && (c.violation_ticks > 0
                        || c.ground_violation_ticks > 0
                        || c.tension_over_ticks > 0
                        || c.payout_over_ticks > 0
                        || c.slack_floor_n.is_some()
                            && (c.taut_at_s.is_none() || c.slack_ticks > 0)))
                    || c.error.is_some()
            });
            let n = bad.count();
            if n > 0 {
                bail!("{n} cells inside the declared bounds failed (or did not run)");
            }
        }
        Cmd::Demo {
            out,
            scenarios,
            daemon,
        } => {
            let binary = daemon_binary(daemon.as_deref())?;
            let (_, files) = plant_sim::data::scenario_files(scenarios.as_deref())?;
            std::fs::create_dir_all(&out)?;
            let (mut runs, mut offs, mut lat) = (Vec::new(), Vec::new(), Vec::new());
            for file in &files {
                let sc = Scenario::from_file(file)?;
                let vehicle = format!("demo-{}", sc.name);
                eprintln!("plant-sim: {} through filter-daemon ...", sc.name);
                let child = start_for_scenario(&binary, &sc, &vehicle, &out)?;
                let on = run_one(&sc, Mode::Lockstep, &vehicle, None)?;
                child.stop()?;
                let off = run_one(&sc, Mode::Off, &vehicle, Some(0))?;
                output::write_telemetry(&out.join(format!("{}.csv", sc.name)), &on.ticks)?;
                output::scenario_plots(&out, &on.summary, &on.samples, Some(&off.samples))?;
                lat.push((sc.name.clone(), on.latencies));
                runs.push(on.summary);
                offs.push(off.summary);
            }
            let md = write_outputs(&out, &runs, &offs, &lat)?;
            println!("{md}");
            println!("telemetry, plots and summary.json in {}", out.display());
            let violated: Vec<_> = runs
                .iter()
                .filter(|r| r.violation_ticks > 0 || r.ground_violation_ticks > 0)
                .map(|r| r.name.as_str())
                .collect();
            if !violated.is_empty() {
                bail!("‖p‖ exceeded L_max or z went below 0 in {violated:?}");
            }
        }
    }
    Ok(())
}
