//! Round trips through a real `filter-daemon` process.

use anyhow::{Context, bail};
use client_sdk::prelude::*;
use filter_daemon::envelope::{Rng, envelope_state, nominal_command};
use filter_daemon::{FilterConfig, SafetyFilter};
use hdrhistogram::Histogram;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Loop mode of the daemon and the client.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// WaitSet / event wake-ups on both sides.
    Event,
    /// Busy polling on both sides.
    Spin,
}

/// Command-line arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Measured round trips (after 2000 warm-up ticks).
    #[arg(long, default_value_t = 100_000)]
    pub ticks: usize,
    /// Event or spin.
    #[arg(long, value_enum, default_value_t = Mode::Event)]
    pub mode: Mode,
    /// Fixed tick rate in Hz; 0 runs free.
    #[arg(long, default_value_t = 0.0)]
    pub rate_hz: f64,
    /// The filter-daemon binary; default: next to this binary.
    #[arg(long)]
    pub daemon: Option<PathBuf>,
    /// Pin the client to CPU 0 and the daemon to CPU 1.
    #[arg(long)]
    pub pin: bool,
    /// Daemon configuration file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Start the daemon with `--rt` (mlockall, SCHED_FIFO, PM QoS 0 µs).
    #[arg(long)]
    pub rt: bool,
    /// Inputs: `envelope` (random envelope states, nominal commands up to 30 m/s², most ticks
    /// hit a limit) or `hover` (safe commands that pass through: the transport alone).
    #[arg(long, value_enum, default_value_t = Workload::Envelope)]
    pub workload: Workload,
}

/// Which inputs drive the benchmark.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Workload {
    /// Random envelope states and nominal commands.
    Envelope,
    /// Passthrough commands near hover.
    Hover,
}

/// Percentiles of one run, µs.
#[derive(Debug, Clone, Copy)]
pub struct Percentiles {
    /// Median.
    pub p50_us: f64,
    /// 99th.
    pub p99_us: f64,
    /// 99.9th.
    pub p999_us: f64,
    /// 99.99th.
    pub p9999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Percentiles {
    fn of(h: &Histogram<u64>) -> Self {
        let us = |ns: u64| ns as f64 / 1000.0;
        Self {
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
        }
    }
}

fn daemon_path(arg: &Option<PathBuf>) -> anyhow::Result<PathBuf> {
    if let Some(p) = arg {
        return Ok(p.clone());
    }
    let exe = std::env::current_exe()?;
    let p = exe.with_file_name("filter-daemon");
    if !p.exists() {
        bail!(
            "{} not found; build it with `cargo build --release -p filter-daemon` or pass --daemon",
            p.display()
        );
    }
    Ok(p)
}

fn pin_to(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET and sched_setaffinity only touch it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let _ = self.0.wait();
    }
}

/// Runs the benchmark and prints the table; returns (round trip, in-process) percentiles.
pub fn run(args: &Args) -> anyhow::Result<(Percentiles, Percentiles)> {
    let vehicle = format!("bench{}", std::process::id());
    let mut cmd = Command::new(daemon_path(&args.daemon)?);
    cmd.args(["run", "--vehicle", &vehicle])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if args.mode == Mode::Spin {
        cmd.arg("--spin");
    }
    if args.pin {
        cmd.args(["--cpu", "1"]);
    }
    if args.rt {
        cmd.arg("--rt");
    }
    if let Some(c) = &args.config {
        cmd.arg("--config").arg(c);
    }
    let _daemon = Daemon(cmd.spawn().context("starting filter-daemon")?);
    if args.pin {
        pin_to(0);
    }

    let mut client = Client::builder()
        .vehicle(&vehicle)
        .deadline(Duration::from_millis(50))
        .spin(args.mode == Mode::Spin)
        .create()?;
    let start = Instant::now();
    while !client.daemon_connected() {
        if start.elapsed() > Duration::from_secs(10) {
            bail!("filter-daemon did not come up");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut filter = SafetyFilter::new(FilterConfig::default())?;
    let mut rng = Rng::new(2024);
    let inputs: Vec<_> = (0..4096)
        .map(|_| match args.workload {
            Workload::Envelope => (envelope_state(&filter, &mut rng), nominal_command(&mut rng)),
            Workload::Hover => (
                VehicleState {
                    position_m: [1.0, 2.0, 5.0],
                    ..VehicleState::default()
                },
                NominalCommand {
                    accel_mps2: [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.0],
                    ..NominalCommand::default()
                },
            ),
        })
        .collect();
    let mut round_trip = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut in_process = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let period = (args.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / args.rate_hz));
    let mut next = Instant::now();
    let (mut fallbacks, mut unavailable) = (0u64, 0u64);
    for i in 0..args.ticks + 2000 {
        let (s, n) = &inputs[i % inputs.len()];
        if let Some(p) = period {
            // Sleep to just before the tick, then spin to it: an autopilot sleeps between ticks.
            next += p;
            let early = next.checked_sub(Duration::from_micros(80)).unwrap_or(next);
            std::thread::sleep(early.saturating_duration_since(Instant::now()));
            while Instant::now() < next {
                std::hint::spin_loop();
            }
        }
        let t = Instant::now();
        let answer = client.filter(s, n, Duration::from_millis(50));
        let rt = t.elapsed().as_nanos() as u64;
        let t = Instant::now();
        let local = std::hint::black_box(filter.filter(s, n));
        let ip = t.elapsed().as_nanos() as u64;
        match answer {
            Ok(cmd) => {
                fallbacks += u64::from(cmd.is_fallback() && !local.is_fallback());
            }
            Err(_) => unavailable += 1,
        }
        if i >= 2000 {
            round_trip.saturating_record(rt.max(1));
            in_process.saturating_record(ip.max(1));
        }
    }
    let rt = Percentiles::of(&round_trip);
    let ip = Percentiles::of(&in_process);
    let rate = if args.rate_hz > 0.0 {
        format!("{} Hz", args.rate_hz)
    } else {
        "free".into()
    };
    println!(
        "round trip through filter-daemon, {:?} mode, rate {rate}, {} ticks (µs)",
        args.mode, args.ticks
    );
    println!("| what        |    p50 |    p99 |  p99.9 | p99.99 |     max |");
    println!("|-------------|--------|--------|--------|--------|---------|");
    for (name, p) in [("round trip", rt), ("in-process", ip)] {
        println!(
            "| {name:<11} | {:>6.2} | {:>6.2} | {:>6.2} | {:>6.2} | {:>7.1} |",
            p.p50_us, p.p99_us, p.p999_us, p.p9999_us, p.max_us
        );
    }
    println!("daemon-only fallbacks: {fallbacks}, unanswered: {unavailable}");
    Ok((rt, ip))
}
