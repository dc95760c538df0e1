//! Round trips through a real `filter-daemon` process, and the peers measured on the same
//! inputs: the in-process call, a UDP loopback sidecar, and the Python reference.

use crate::load::Load;
use crate::report::Row;
use crate::workload::{Mode, envelope_inputs, flight_inputs, pace};
use anyhow::bail;
use client_sdk::prelude::*;
use filter_daemon::daemon::realtime::{Affinity, pin_thread};
use filter_daemon::daemon::{DaemonClock, DaemonConfig};
use filter_daemon::process::{DaemonLaunch, DaemonProcess, daemon_binary};
use filter_daemon::stats::DiagnosticsReader;
use hdrhistogram::Histogram;
use leash_filter::{FilterConfig, SafetyFilter};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One daemon configuration to measure.
#[derive(Debug, Clone)]
pub struct Setup {
    /// Event or spin.
    pub mode: Mode,
    /// Fixed rate in Hz; 0 runs free.
    pub rate_hz: f64,
    /// Vehicles served by the one daemon.
    pub vehicles: usize,
    /// Background load on.
    pub load: bool,
    /// Daemon with `--rt`.
    pub rt: bool,
    /// Measured ticks.
    pub ticks: usize,
}

/// Command-line arguments of `roundtrip`.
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
    /// Vehicles served by one daemon (ticks go round-robin).
    #[arg(long, default_value_t = 1)]
    pub vehicles: usize,
    /// Background CPU and memory load on the same cores.
    #[arg(long)]
    pub load: bool,
    /// Start the daemon with `--rt` (mlockall, SCHED_FIFO, PM QoS 0 µs).
    #[arg(long)]
    pub rt: bool,
    /// The filter-daemon binary; default: next to this binary.
    #[arg(long)]
    pub daemon: Option<PathBuf>,
}

/// The filter-daemon binary next to this one, or `explicit`.
/// Starts a daemon with the built-in filter serving `vehicles`, judging state age by the
/// inputs' own stamps, with `extra` arguments (`--spin`, `--rt`); returns once it serves.
pub fn launch_daemon(
    daemon: &Path,
    vehicles: &[String],
    extra: &[&str],
) -> anyhow::Result<DaemonProcess> {
    launch_daemon_waiting(daemon, vehicles, extra, Mode::Hybrid)
}

/// [`launch_daemon`] with the daemon's wait mode of `mode`.
pub fn launch_daemon_waiting(
    daemon: &Path,
    vehicles: &[String],
    extra: &[&str],
    mode: Mode,
) -> anyhow::Result<DaemonProcess> {
    let mut cfg = DaemonConfig::default();
    cfg.daemon.vehicles = vehicles.to_vec();
    cfg.daemon.clock = DaemonClock::Stamps;
    cfg.daemon.wait.mode = mode.daemon_wait();
    // Diagnostics every second, so that a row can read the daemon's wait counters.
    cfg.daemon.summary_period_s = 1.0;
    let path = std::env::temp_dir().join(format!("leash-bench-{}.toml", vehicles.join("-")));
    let mut launch = DaemonLaunch::new(daemon, cfg, path).ready_within(Duration::from_secs(15));
    for a in extra {
        launch = launch.arg(a);
    }
    launch.spawn()
}

/// A child process terminated on drop.
pub struct ChildGuard(pub Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let _ = self.0.wait();
    }
}

/// CPU time (user + system) of a process, s, from /proc/<pid>/stat.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name in parentheses; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds")
}

/// CPU time of the calling thread, s.
pub fn thread_cpu_seconds() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write to.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// Round trips through a real daemon. Returns the row and the histogram (ns).
pub fn measure_daemon(
    setup: &Setup,
    inputs: &[(VehicleState, NominalCommand)],
    daemon: &Path,
    name: &str,
) -> anyhow::Result<(Row, Histogram<u64>)> {
    // Counted in this process before any load thread allocates.
    let tick_allocs = crate::alloc_count::daemon_tick_allocs(setup.mode);
    let vehicles: Vec<String> = (0..setup.vehicles)
        .map(|i| format!("bench{}v{i}", std::process::id()))
        .collect();
    // The inputs are a flight stamped 1 ms apart in its own time (see `stamped`): the daemon
    // judges state age by those stamps, as for a lockstep simulator, so that the observer sees
    // physics and not the benchmark's free-running pace.
    let mut extra = Vec::new();
    if setup.mode == Mode::Spin {
        extra.push("--spin");
    }
    if setup.rt {
        extra.push("--rt");
    }
    let child = launch_daemon_waiting(daemon, &vehicles, &extra, setup.mode)?;
    let pid = child.pid();
    let mut clients = Vec::new();
    for v in &vehicles {
        clients.push(
            Client::builder()
                .vehicle(v)
                .deadline(Duration::from_millis(50))
                .wait(setup.mode.client_wait())
                .create()?,
        );
    }
    let deadline = Instant::now() + Duration::from_secs(15);
    for c in &clients {
        if !c.wait_connected(deadline.saturating_duration_since(Instant::now())) {
            bail!("filter-daemon did not come up");
        }
    }
    let node = iceoryx2::prelude::NodeBuilder::new().create::<iceoryx2::prelude::ipc::Service>()?;
    let diagnostics = vehicles
        .iter()
        .map(|v| DiagnosticsReader::open(&node, &VehicleId::new(v)?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut wait0 = Vec::new();
    let _load = setup.load.then(|| Load::start(2));
    let period = (setup.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / setup.rate_hz));
    // At a fixed rate the client is an autopilot: real-time, one step below the daemon, asleep
    // between ticks. (Free-running or spinning at RT priority would be throttled by the kernel.)
    let _client_rt = (setup.rt && period.is_some() && setup.mode != Mode::Spin).then(|| {
        filter_daemon::daemon::realtime::apply(&filter_daemon::daemon::realtime::RealtimeOptions {
            rt: true,
            no_fifo: false,
            priority: 70,
            cpu: None,
        })
    });
    let mut hist = histogram();
    let mut unanswered = 0u64;
    let mut next = Instant::now();
    let warmup = 2000.min(setup.ticks);
    let (mut cpu0, mut wall0) = (None, Instant::now());
    let mut own_cpu = 0.0;
    for i in 0..setup.ticks + warmup {
        if i == warmup {
            cpu0 = cpu_seconds(pid);
            wall0 = Instant::now();
            // The newest diagnostics so far (at most a second old): the counters' baseline.
            wait0 = diagnostics
                .iter()
                .map(|r| r.latest().ok().flatten().map(|d| WaitCounts::of(&d)))
                .collect();
        }
        let (s, n) = crate::workload::stamped(i, &inputs[i % inputs.len()], true);
        pace(&mut next, period);
        let n_clients = clients.len();
        let client = &mut clients[i % n_clients];
        // The client's CPU is counted inside the round trip only, not in the pacing.
        let cpu_in = thread_cpu_seconds();
        let t = Instant::now();
        let answer = client.filter(&s, &n, Duration::from_millis(50));
        let ns = t.elapsed().as_nanos() as u64;
        if let (Some(a), Some(b)) = (cpu_in, thread_cpu_seconds())
            && i >= warmup
        {
            own_cpu += b - a;
        }
        if answer.is_err() {
            unanswered += 1;
        }
        if i >= warmup {
            hist.saturating_record(ns.max(1));
        }
    }
    let wall = wall0.elapsed().as_secs_f64();
    if _client_rt.is_some() {
        // Back to normal priority for the next configuration.
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: plain syscall on the calling thread with a valid sched_param.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    }
    let cpu = cpu0
        .zip(cpu_seconds(pid))
        .map(|(a, b)| 100.0 * (b - a) / wall);
    let own = Some(100.0 * own_cpu / wall);
    let wait = wait_counts_since(&diagnostics, &wait0);
    if unanswered > 0 {
        eprintln!("leash-bench: {name}: {unanswered} ticks unanswered within 50 ms");
    }
    let mut row = Row::from_histogram(
        name,
        setup.mode.as_str(),
        setup.load,
        setup.vehicles,
        setup.rate_hz,
        &hist,
        cpu,
        tick_allocs,
    );
    row.client_cpu_percent = own;
    if let Some(w) = wait.filter(|w| w.hits + w.misses > 0) {
        row.note = w.describe();
    }
    Ok((row, hist))
}

/// The daemon's hybrid-wait counters summed over vehicles (see [`client_sdk::Diagnostics`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WaitCounts {
    /// Commands that arrived while the daemon spun for them.
    pub hits: u64,
    /// Spin windows that ended without the command (it came while the daemon slept).
    pub misses: u64,
    /// Spins that lost the CPU.
    pub preempted: u64,
    /// Falls back to event mode.
    pub degradations: u64,
}

impl WaitCounts {
    fn of(d: &client_sdk::Diagnostics) -> Self {
        Self {
            hits: d.spin_hits,
            misses: d.spin_misses,
            preempted: d.spin_preempted,
            degradations: d.wait_degradations,
        }
    }

    /// One line for the report's notes.
    pub fn describe(&self) -> String {
        let spins = self.hits + self.misses;
        format!(
            "daemon spins: {} hit, {} missed ({:.1} %), {} preempted, {} degradations",
            self.hits,
            self.misses,
            100.0 * self.misses as f64 / spins.max(1) as f64,
            self.preempted,
            self.degradations
        )
    }
}

/// The counters' growth since `before`, from a diagnostics sample newer than the measurement
/// (waits up to 2.5 s for it); `None` when a vehicle gave none.
fn wait_counts_since(
    readers: &[DiagnosticsReader],
    before: &[Option<WaitCounts>],
) -> Option<WaitCounts> {
    let deadline = Instant::now() + Duration::from_millis(2500);
    let mut sum = WaitCounts::default();
    for (r, b) in readers.iter().zip(before) {
        let _ = r.latest(); // published during the measurement: too early
        let after = loop {
            if let Some(d) = r.latest().ok().flatten() {
                break WaitCounts::of(&d);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let b = b.unwrap_or_default();
        sum.hits += after.hits.saturating_sub(b.hits);
        sum.misses += after.misses.saturating_sub(b.misses);
        sum.preempted += after.preempted.saturating_sub(b.preempted);
        sum.degradations += after.degradations.saturating_sub(b.degradations);
    }
    Some(sum)
}

/// The in-process lower bound: the library call on the same inputs. With `restamp`, the inputs
/// are stamped 1 ms apart in call order (a flight, with the observer running); without, each
/// keeps its stamp (independent samples: the envelope set, stamp 0, exercises every QP path
/// with the observer at its worst-case error).
pub fn measure_in_process(
    config: &FilterConfig,
    inputs: &[(VehicleState, NominalCommand)],
    ticks: usize,
    load: bool,
    restamp: bool,
) -> (Row, Histogram<u64>) {
    // Counted before any load thread allocates.
    let allocs = crate::alloc_count::filter_allocs_per_tick(config, inputs, restamp);
    let mut filter = SafetyFilter::new(config.clone()).expect("a valid config");
    let _load = load.then(|| Load::start(2));
    let mut hist = histogram();
    for i in 0..ticks + 2000 {
        let (s, n) = crate::workload::stamped(i, &inputs[i % inputs.len()], restamp);
        let t = Instant::now();
        std::hint::black_box(filter.filter(&s, &n));
        let ns = t.elapsed().as_nanos() as u64;
        if i >= 2000 {
            hist.saturating_record(ns.max(1));
        }
    }
    (
        Row::from_histogram(
            "in-process",
            "library",
            load,
            1,
            0.0,
            &hist,
            None,
            Some(allocs),
        ),
        hist,
    )
}

/// The UDP loopback sidecar peer on the same inputs.
pub fn measure_udp(
    inputs: &[(VehicleState, NominalCommand)],
    ticks: usize,
    load: bool,
) -> anyhow::Result<(Row, Histogram<u64>)> {
    let addr = format!("127.0.0.1:{}", 20_000 + std::process::id() % 20_000);
    let exe = std::env::current_exe()?;
    let server = ChildGuard(
        Command::new(exe)
            .args(["udp-serve", "--addr", &addr])
            .stdout(Stdio::null())
            .spawn()?,
    );
    let mut client = crate::udp::UdpClient::connect(&addr)?;
    let start = Instant::now();
    while client.filter(&inputs[0].0, &inputs[0].1).is_err() {
        if start.elapsed() > Duration::from_secs(10) {
            bail!("UDP sidecar did not answer");
        }
    }
    let pid = server.0.id();
    let _load = load.then(|| Load::start(2));
    let mut hist = histogram();
    let cpu0 = cpu_seconds(pid);
    let wall0 = Instant::now();
    for i in 0..ticks + 2000 {
        let (s, n) = crate::workload::stamped(i, &inputs[i % inputs.len()], true);
        let t = Instant::now();
        let ok = client.filter(&s, &n).is_ok();
        let ns = t.elapsed().as_nanos() as u64;
        if i >= 2000 && ok {
            hist.saturating_record(ns.max(1));
        }
    }
    let cpu = cpu0
        .zip(cpu_seconds(pid))
        .map(|(a, b)| 100.0 * (b - a) / wall0.elapsed().as_secs_f64());
    Ok((
        Row::from_histogram(
            "udp-loopback",
            "blocking-udp",
            load,
            1,
            0.0,
            &hist,
            cpu,
            None,
        ),
        hist,
    ))
}

/// The Python reference (cvxpy, Clarabel backend) on the same inputs, via benches/peers.
/// `None` with a message when Python is not available.
mod client_sdk_rows {
    pub use leash_filter::qp::{ROW_GROUND as GROUND, ROW_TETHER as TETHER};
}

pub fn measure_python(
    inputs: &[(VehicleState, NominalCommand)],
    ticks: usize,
    out: &Path,
) -> anyhow::Result<Option<Row>> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peers/run-python.sh");
    let mut filter = SafetyFilter::new(FilterConfig::default())?;
    let g = *filter.gains();
    let cfg = filter.config().clone();
    let cones = *filter.cones();
    let params = serde_json::json!({
        "gravity_mps2": cfg.vehicle.gravity_mps2,
        "mass_kg": cfg.vehicle.mass_kg,
        "drag_coeff_nspm": cfg.vehicle.drag_coeff_nspm,
        "l_eff_m": g.l_eff_m,
        "braking_accel_mps2": g.braking_accel_mps2,
        "thrust_max_mps2": cones.thrust_max_mps2,
        "tan_tilt": cones.tan_tilt,
        "min_thrust_to_weight": cfg.limits.min_thrust_to_weight,
    });
    let params_path = out.join("python-params.json");
    std::fs::write(&params_path, serde_json::to_string_pretty(&params)?)?;
    let csv_path = out.join("python-inputs.csv");
    let mut csv = String::new();
    for (s, n) in inputs.iter().cycle().take(ticks) {
        // The rows depend on the observer's state: hand Python the rows Leash solved.
        let problem = filter.problem(s, n);
        let u = filter.filter(s, n).accel_mps2;
        let t = problem.rows[client_sdk_rows::TETHER];
        let gr = problem.rows[client_sdk_rows::GROUND];
        let a = n.accel_mps2;
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            t.normal.x,
            t.normal.y,
            t.normal.z,
            t.bound,
            gr.bound,
            a[0],
            a[1],
            a[2],
            u[0],
            u[1],
            u[2]
        ));
    }
    std::fs::write(&csv_path, csv)?;
    let result_path = out.join("python-result.json");
    let status = Command::new("bash")
        .arg(&script)
        .arg(&params_path)
        .arg(&csv_path)
        .arg(&result_path)
        .status();
    match status {
        Ok(s) if s.success() => {}
        Ok(s) if s.code() == Some(3) => {
            eprintln!("leash-bench: python3 not found, skipping the Python reference");
            return Ok(None);
        }
        Ok(s) => {
            eprintln!("leash-bench: the Python reference failed ({s}); skipping it");
            return Ok(None);
        }
        Err(e) => {
            eprintln!(
                "leash-bench: cannot run {}: {e}; skipping the Python reference",
                script.display()
            );
            return Ok(None);
        }
    }
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&result_path)?)?;
    let get = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "leash-bench: Python reference max |u_py − u_leash| = {} m/s²",
        r["max_abs_diff_mps2"]
    );
    Ok(Some(Row {
        name: "python-cvxpy".into(),
        mode: "in-process-python".into(),
        load: false,
        vehicles: 1,
        rate_hz: 0.0,
        ticks: r["ticks"].as_u64().unwrap_or(0),
        p50_us: get("p50_us"),
        p99_us: get("p99_us"),
        p999_us: get("p999_us"),
        p9999_us: get("p9999_us"),
        max_us: get("max_us"),
        cpu_percent: None,
        client_cpu_percent: None,
        allocs_per_tick: None,
        note: format!("max |u_py − u_leash| = {} m/s²", r["max_abs_diff_mps2"]),
    }))
}

/// `roundtrip`: one configuration, printed.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let inputs = envelope_inputs(4096);
    let flight = flight_inputs()?;
    let setup = Setup {
        mode: args.mode,
        rate_hz: args.rate_hz,
        vehicles: args.vehicles,
        load: args.load,
        rt: args.rt,
        ticks: args.ticks,
    };
    let (row, _) = measure_daemon(
        &setup,
        &flight,
        &daemon_binary(args.daemon.as_deref())?,
        "round trip",
    )?;
    let default = FilterConfig::default();
    let (mut env, _) =
        measure_in_process(&default, &inputs, args.ticks.min(100_000), args.load, false);
    env.name = "in-process, envelope samples".into();
    let (mut ip, _) =
        measure_in_process(&default, &flight, args.ticks.min(100_000), args.load, true);
    ip.name = "in-process, flight".into();
    let note = row.note.clone();
    println!("{}", crate::report::markdown(&[ip, env, row]));
    if !note.is_empty() {
        println!("{note}");
    }
    Ok(())
}

/// Pins the calling thread to `cpu` (`realtime::pin_thread`); returns the mask it had.
fn pin_current_thread(cpu: usize) -> Option<Affinity> {
    let old = Affinity::of_this_thread().ok()?;
    pin_thread(0, cpu).ok().map(|()| old)
}

fn restore_affinity(old: Option<Affinity>) {
    if let Some(old) = old {
        let _ = old.restore();
    }
}

/// Vehicle A's round trips while a second client floods vehicle B of the same daemon with
/// nominal commands at `flood_hz`. Returns A's row and the flood rate achieved.
///
/// The flooder busy-waits between commands, so on two cores it also competes with A's client
/// for a CPU. With `pin`, A's client runs on CPU 0 and the flooder on CPU 1 (the daemon is left
/// free): what remains is the daemon's own isolation of A from B.
pub fn measure_flood(
    inputs: &[(VehicleState, NominalCommand)],
    ticks: usize,
    flood_hz: f64,
    daemon: &Path,
    rt: bool,
    pin: bool,
) -> anyhow::Result<(Row, Histogram<u64>, f64)> {
    let tag = if pin { "p" } else { "" };
    let a = format!("bench{}fa{tag}", std::process::id());
    let b = format!("bench{}fb{tag}", std::process::id());
    let extra: &[&str] = if rt { &["--rt"] } else { &[] };
    let _child = launch_daemon(daemon, &[a.clone(), b.clone()], extra)?;
    let mut client = Client::builder()
        .vehicle(&a)
        .deadline(Duration::from_millis(50))
        .create()?;
    if !client.wait_connected(Duration::from_secs(15)) {
        bail!("filter-daemon did not come up");
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let flood_inputs: Vec<_> = inputs.iter().take(256).copied().collect();
    let flooder = std::thread::spawn(move || -> u64 {
        if pin {
            pin_current_thread(1);
        }
        let Ok(mut c) = Client::builder().vehicle(&b).create() else {
            return 0;
        };
        let period = Duration::from_secs_f64(1.0 / flood_hz);
        let mut next = Instant::now();
        let mut sent = 0u64;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            let k = sent as usize;
            let (s, n) = crate::workload::stamped(k, &flood_inputs[k % flood_inputs.len()], true);
            if c.publish_state(&s).is_ok() && c.publish_nominal(&n).is_ok() {
                sent += 1;
            }
            // Drain the answers so that the flood keeps flowing.
            while c.recv_filtered(Duration::ZERO).is_ok() {}
            next += period;
            while Instant::now() < next {
                std::hint::spin_loop();
            }
        }
        sent
    });
    std::thread::sleep(Duration::from_millis(200));
    let old_affinity = if pin { pin_current_thread(0) } else { None };
    let mut hist = histogram();
    let t0 = Instant::now();
    for i in 0..ticks + 1000 {
        let (s, n) = crate::workload::stamped(i, &inputs[i % inputs.len()], true);
        let t = Instant::now();
        let ok = client.filter(&s, &n, Duration::from_millis(50)).is_ok();
        let ns = t.elapsed().as_nanos() as u64;
        if i >= 1000 && ok {
            hist.saturating_record(ns.max(1));
        }
    }
    let elapsed = t0.elapsed().as_secs_f64() + 0.2;
    restore_affinity(old_affinity);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent = flooder.join().unwrap_or(0);
    let rate = sent as f64 / elapsed;
    let name = if pin {
        "event+flood-pinned"
    } else {
        "event+flood"
    };
    let mut row = Row::from_histogram(name, "event", false, 2, 0.0, &hist, None, None);
    row.note = format!(
        "vehicle B flooded at {rate:.0} Hz{}",
        if pin {
            "; A's client on CPU 0, the flooder on CPU 1"
        } else {
            ""
        }
    );
    Ok((row, hist, rate))
}
