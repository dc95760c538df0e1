//! The soak test: filter-daemon and the simulated vehicle closing the loop in real time at
//! 1 kHz on the 2 cores, with background load, cycling the shipped scenarios.
//!
//! Exit status non-zero on any tether violation, any non-finite command, daemon RSS growth over
//! 1 MiB, or a leaked file descriptor. Writes `soak.json`.

use crate::load::Load;
use crate::roundtrip::cpu_seconds;
use anyhow::bail;
use client_sdk::prelude::*;
use filter_daemon::process::{DaemonLaunch, daemon_binary};
use plant_sim::scenario::Scenario;
use plant_sim::sim::{FilterLink, run};
use serde::Serialize;
use std::path::PathBuf;

use std::time::{Duration, Instant};

/// Arguments of `soak`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Total duration, s (default 10 minutes; 3600 for the documented 1-hour soak).
    #[arg(long, default_value_t = 600.0)]
    pub duration_s: f64,
    /// Output directory for soak.json.
    #[arg(long, default_value = "soak-out")]
    pub out: PathBuf,
    /// Scenario directory; default: the shipped scenarios (see `plant_sim::data`).
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// No background load.
    #[arg(long)]
    pub no_load: bool,
    /// Daemon with --rt.
    #[arg(long)]
    pub rt: bool,
    /// The filter-daemon binary; default: next to this binary.
    #[arg(long)]
    pub daemon: Option<PathBuf>,
}

/// What a soak recorded.
#[derive(Debug, Serialize, Default)]
pub struct SoakReport {
    /// Wall time, s.
    pub duration_s: f64,
    /// Scenario runs completed (or cut at the end).
    pub scenario_runs: u64,
    /// Physics ticks, each one round trip.
    pub ticks: u64,
    /// Ticks whose round trip exceeded the 1 ms period.
    pub misses_period: u64,
    /// Daemon ticks over its configured budget (from its diagnostics).
    pub misses_budget: u64,
    /// Round-trip p99 over all runs (the worst run's), µs.
    pub latency_p99_us: f64,
    /// Largest round trip, µs.
    pub latency_max_us: f64,
    /// Largest ‖p‖ − L_max over all runs, m (negative: inside).
    pub max_radius_minus_l_max_m: f64,
    /// Ticks with ‖p‖ > L_max.
    pub violation_ticks: u64,
    /// Ticks with z < 0.
    pub ground_violation_ticks: u64,
    /// Daemons: one per distinct filter configuration of the scenarios (summed in RSS, CPU,
    /// descriptors and budget misses).
    pub daemons: usize,
    /// Non-finite filtered commands.
    pub nonfinite_commands: u64,
    /// Fallback commands.
    pub fallbacks: u64,
    /// Daemon RSS after warm-up, KiB.
    pub rss_start_kib: u64,
    /// Daemon RSS at the end, KiB.
    pub rss_end_kib: u64,
    /// Daemon open descriptors after warm-up.
    pub fds_start: u64,
    /// Daemon open descriptors at the end.
    pub fds_end: u64,
    /// Daemon CPU, % of one core.
    pub daemon_cpu_percent: f64,
    /// Why the soak failed, empty if it passed.
    pub failures: Vec<String>,
}

fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// The daemon's open descriptors: the least of ten counts 20 ms apart. The housekeeper thread
/// opens descriptors for a moment (the iceoryx2 node directory it walks, sd_notify's socket),
/// and one count can catch one of those; a leaked descriptor is in every count.
fn fds(pid: u32) -> u64 {
    (0..10)
        .map(|i| {
            if i > 0 {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            std::fs::read_dir(format!("/proc/{pid}/fd"))
                .map(|d| d.count() as u64)
                .unwrap_or(0)
        })
        .min()
        .unwrap_or(0)
}

/// Runs the soak. Returns the report; the caller exits non-zero if it lists failures.
pub fn run_soak(args: &Args) -> anyhow::Result<SoakReport> {
    std::fs::create_dir_all(&args.out)?;
    let (scenario_dir, files) = plant_sim::data::scenario_files(args.scenarios.as_deref())?;
    let scenarios: Vec<Scenario> = files
        .iter()
        .map(|f| Scenario::from_file(f))
        .collect::<Result<_, _>>()?;
    if scenarios.is_empty() {
        bail!("no scenarios in {}", scenario_dir.display());
    }
    // One daemon per distinct filter configuration the scenarios imply (their L_max, model,
    // period and [filter] keys), so that every scenario flies against the filter it asks for.
    let mut configs: Vec<filter_daemon::FilterConfig> = Vec::new();
    let mut daemon_of = Vec::with_capacity(scenarios.len());
    for sc in &scenarios {
        let cfg = sc.filter_config();
        let i = configs.iter().position(|c| *c == cfg).unwrap_or_else(|| {
            configs.push(cfg);
            configs.len() - 1
        });
        daemon_of.push(i);
    }
    let binary = daemon_binary(args.daemon.as_deref())?;
    let mut daemons = Vec::new();
    let mut links = Vec::new();
    let mut vehicles = Vec::new();
    for (i, filter) in configs.iter().enumerate() {
        let vehicle = format!("soak{}-{i}", std::process::id());
        let mut cfg = filter_daemon::daemon::DaemonConfig::default();
        cfg.daemon.vehicles = vec![vehicle.clone()];
        cfg.filter = filter.clone();
        let mut launch =
            DaemonLaunch::new(&binary, cfg, args.out.join(format!("soak-daemon-{i}.toml")))
                .log(args.out.join(format!("soak-daemon-{i}.log")))
                .ready_within(Duration::from_secs(15));
        if args.rt {
            launch = launch.arg("--rt");
        }
        daemons.push(launch.spawn()?);
        let client = Client::builder()
            .vehicle(&vehicle)
            .deadline(Duration::from_millis(20))
            .create()?;
        if !client.wait_connected(Duration::from_secs(15)) {
            bail!("filter-daemon did not come up");
        }
        links.push(FilterLink::Daemon {
            client: Box::new(client),
            realtime: true,
        });
        vehicles.push(vehicle);
    }
    let pids: Vec<u32> = daemons.iter().map(|d| d.pid()).collect();
    let sum = |f: &dyn Fn(u32) -> u64| pids.iter().map(|p| f(*p)).sum::<u64>();
    let _load = (!args.no_load).then(|| Load::start(2));
    // With --rt the simulated autopilot is real-time too, one step below the daemon; it sleeps
    // between ticks. Set after the load threads exist so that they keep normal priority.
    let _rt = args.rt.then(|| {
        let guard = filter_daemon::daemon::realtime::apply(
            &filter_daemon::daemon::realtime::RealtimeOptions {
                rt: true,
                no_fifo: false,
                priority: 70,
                cpu: None,
            },
        );
        for r in &guard.refused {
            eprintln!("soak: real-time set-up refused for the simulator: {r}");
        }
        guard
    });
    let mut report = SoakReport {
        max_radius_minus_l_max_m: f64::NEG_INFINITY,
        ..SoakReport::default()
    };
    let started = Instant::now();
    let cpu_now = || -> f64 { pids.iter().map(|p| cpu_seconds(*p).unwrap_or(0.0)).sum() };
    let cpu0 = cpu_now();
    let mut warm = false;
    let mut k = 0;
    while started.elapsed().as_secs_f64() < args.duration_s {
        let which = k % scenarios.len();
        let mut sc = scenarios[which].clone();
        let left = args.duration_s - started.elapsed().as_secs_f64();
        // The first run is a 5 s warm-up, after which RSS and descriptors are taken.
        let cap = if warm { left } else { 5.0f64.min(left) };
        if warm {
            k += 1;
        }
        sc.duration_s = sc.duration_s.min(cap.max(0.01));
        let (s, _) = run(&sc, &mut links[daemon_of[which]], 0)?;
        if !warm {
            // One short run on every daemon: the workspaces, histograms and ports exist by now.
            for (i, link) in links.iter_mut().enumerate().skip(1) {
                let first = daemon_of
                    .iter()
                    .position(|d| *d == i)
                    .expect("a scenario per daemon");
                let mut w = scenarios[first].clone();
                w.duration_s = w.duration_s.min(1.0);
                run(&w, link, 0)?;
            }
            report.rss_start_kib = sum(&rss_kib);
            report.fds_start = sum(&fds);
            warm = true;
        }
        report.scenario_runs += 1;
        report.ticks += s.ticks;
        report.misses_period += s.late_ticks;
        report.latency_p99_us = report.latency_p99_us.max(s.latency_us.p99);
        report.latency_max_us = report.latency_max_us.max(s.latency_us.max);
        report.max_radius_minus_l_max_m = report
            .max_radius_minus_l_max_m
            .max(s.max_radius_m - s.l_max_m);
        report.violation_ticks += s.violation_ticks;
        report.ground_violation_ticks += s.ground_violation_ticks;
        report.nonfinite_commands += s.nonfinite_commands;
        report.fallbacks += s.fallback_ticks;
        eprintln!(
            "soak: {:>6.0} s  {:<18} max ‖p‖ − L_max {:+.3} m, p99 {:.1} µs, late {}",
            started.elapsed().as_secs_f64(),
            s.name,
            s.max_radius_m - s.l_max_m,
            s.latency_us.p99,
            s.late_ticks
        );
    }
    report.duration_s = started.elapsed().as_secs_f64();
    report.daemon_cpu_percent = 100.0 * (cpu_now() - cpu0) / report.duration_s;
    report.rss_end_kib = sum(&rss_kib);
    report.fds_end = sum(&fds);
    report.daemons = pids.len();
    report.misses_budget = vehicles.iter().map(|v| read_budget_misses(v)).sum();
    drop(links);
    if report.violation_ticks > 0 {
        report
            .failures
            .push(format!("{} ticks with ‖p‖ > L_max", report.violation_ticks));
    }
    if report.ground_violation_ticks > 0 {
        report.failures.push(format!(
            "{} ticks with z < 0",
            report.ground_violation_ticks
        ));
    }
    if report.nonfinite_commands > 0 {
        report
            .failures
            .push(format!("{} non-finite commands", report.nonfinite_commands));
    }
    if report.rss_end_kib > report.rss_start_kib + 1024 {
        report.failures.push(format!(
            "daemon RSS grew from {} to {} KiB",
            report.rss_start_kib, report.rss_end_kib
        ));
    }
    if report.fds_end > report.fds_start {
        report.failures.push(format!(
            "daemon descriptors grew from {} to {}",
            report.fds_start, report.fds_end
        ));
    }
    std::fs::write(
        args.out.join("soak.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    Ok(report)
}

/// The daemon's own deadline-miss count, from its diagnostics topic.
fn read_budget_misses(vehicle: &str) -> u64 {
    use iceoryx2::prelude::*;
    let Ok(node) = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    else {
        return 0;
    };
    let Ok(id) = VehicleId::new(vehicle) else {
        return 0;
    };
    let Ok(services) = client_sdk::transport::VehicleServices::open_or_create(&node, &id) else {
        return 0;
    };
    let Ok(sub) = services.diagnostics.subscriber_builder().create() else {
        return 0;
    };
    let start = Instant::now();
    let mut last = None;
    // A diagnostics sample arrives every summary period (5 s); history delivers the last one.
    while start.elapsed() < Duration::from_secs(6) {
        while let Ok(Some(s)) = sub.receive() {
            last = Some(s.deadline_misses);
        }
        if last.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    last.unwrap_or(0)
}
