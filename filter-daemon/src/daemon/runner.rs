//! The daemon's main loop: event mode (WaitSet, no spinning) or spin mode (busy polling).

use super::config::DaemonConfig;
use super::housekeeping::Housekeeper;
use super::vehicle::VehicleWorker;
use super::wait::{PREEMPTION_GAP_NS, SpinOutcome, Window};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use leash_contract::{DaemonState, VehicleId};
use leash_transport::monotonic_ns;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How the loop waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopMode {
    /// Sleep in a WaitSet until a peer notifies, a deadline passes or a timer fires.
    Event,
    /// Busy-poll every subscriber; for a dedicated core.
    Spin,
}

/// Options from the command line.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Vehicles to serve (already validated).
    pub vehicles: Vec<VehicleId>,
    /// Event or spin.
    pub mode: LoopMode,
    /// Where to write the HdrHistogram interval log, if anywhere.
    pub histogram_log: Option<PathBuf>,
    /// Stop on SIGINT/SIGTERM (the binary). An embedded daemon leaves the process's signals
    /// alone and is stopped through [`Daemon::stop_handle`].
    pub handle_signals: bool,
}

/// A running daemon.
pub struct Daemon {
    // Workers hold ports and drop before the node.
    workers: Vec<VehicleWorker>,
    housekeeper: Option<Housekeeper>,
    node: Node<ipc::Service>,
    config: DaemonConfig,
    histogram_log: Option<BufWriter<File>>,
    log_path: Option<PathBuf>,
    started_ns: u64,
    last_summary_ns: u64,
    last_housekeeping_ns: u64,
    stop: Arc<AtomicBool>,
    signals: SignalHandlingMode,
}

fn signal_mode(handle_signals: bool) -> SignalHandlingMode {
    if handle_signals {
        SignalHandlingMode::HandleTerminationRequests
    } else {
        SignalHandlingMode::Disabled
    }
}

/// Stops a [`Daemon`] running on another thread of the same process (an embedded daemon, a
/// test). The daemon notices within one watchdog-fallback period in event mode and at once in
/// spin mode, then shuts down as on SIGTERM.
#[derive(Debug, Clone)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    /// Asks the daemon to stop.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Release);
    }
}

impl std::fmt::Debug for Daemon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Daemon")
            .field("workers", &self.workers)
            .finish_non_exhaustive()
    }
}

impl Daemon {
    /// Cleans up the resources of dead iceoryx2 nodes (a crashed earlier daemon or client), then
    /// opens every vehicle's services and ports.
    pub fn new(config: DaemonConfig, options: &RunOptions) -> anyhow::Result<Self> {
        let signals = signal_mode(options.handle_signals);
        let node = NodeBuilder::new()
            .name(&NodeName::new("leash-filter-daemon").map_err(|e| anyhow::anyhow!("{e:?}"))?)
            .signal_handling_mode(signals)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("cannot create the iceoryx2 node: {e:?}"))?;
        // iceoryx2 installs its SIGINT/SIGTERM handler on the first termination check; do it
        // before any service exists so that a signal during start-up still exits cleanly.
        let _ = node.wait(Duration::ZERO);
        let cleaned = node.try_cleanup_dead_nodes();
        if cleaned.cleanups + cleaned.failed_cleanups > 0 {
            tracing::warn!(
                cleaned = cleaned.cleanups,
                failed = cleaned.failed_cleanups,
                "removed resources of dead iceoryx2 nodes"
            );
        }
        let mut workers = Vec::with_capacity(options.vehicles.len());
        for id in &options.vehicles {
            let worker = VehicleWorker::new(&node, id.clone(), &config.filter, &config.daemon)
                .map_err(|e| anyhow::anyhow!("vehicle {id}: {e}"))?;
            tracing::info!(vehicle = %id, "serving");
            workers.push(worker);
        }
        let mut histogram_log = None;
        if let Some(path) = &options.histogram_log {
            match File::create(path) {
                Ok(f) => {
                    let mut w = BufWriter::new(f);
                    match super::latency::LatencyStats::write_header(&mut w) {
                        Ok(()) => histogram_log = Some(w),
                        Err(e) => {
                            tracing::error!(path = %path.display(), error = %e, "histogram log unwritable; continuing without it")
                        }
                    }
                }
                Err(e) => {
                    tracing::error!(path = %path.display(), error = %e, "histogram log unwritable; continuing without it")
                }
            }
        }
        let now = monotonic_ns();
        Ok(Self {
            housekeeper: Some(Housekeeper::spawn(
                options.vehicles.clone(),
                Duration::from_secs_f64(config.daemon.housekeeping_period_ms * 1e-3),
            )),
            workers,
            node,
            config,
            histogram_log,
            log_path: options.histogram_log.clone(),
            started_ns: now,
            last_summary_ns: now,
            last_housekeeping_ns: 0,
            stop: Arc::new(AtomicBool::new(false)),
            signals,
        })
    }

    /// A handle that stops [`Daemon::run`] from another thread.
    pub fn stop_handle(&self) -> StopHandle {
        StopHandle(self.stop.clone())
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// The workers, one per vehicle.
    pub fn workers(&mut self) -> &mut [VehicleWorker] {
        &mut self.workers
    }

    /// Runs until SIGINT, SIGTERM or [`StopHandle::stop`], then announces "stopping" and logs the final summary.
    pub fn run(&mut self, mode: LoopMode) -> anyhow::Result<()> {
        // systemd (Type=notify): ready once every vehicle's ports exist. A no-op elsewhere.
        if let Err(e) = sd_notify::notify(&[sd_notify::NotifyState::Ready]) {
            tracing::warn!(error = %e, "sd_notify READY failed");
        }
        let result = match mode {
            LoopMode::Event => self.run_event(),
            LoopMode::Spin => self.run_spin(),
        };
        self.shutdown();
        result
    }

    fn run_event(&mut self) -> anyhow::Result<()> {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(self.signals)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("cannot create the WaitSet: {e:?}"))?;
        let watchdog = Duration::from_secs_f64(self.config.daemon.watchdog_timeout_ms * 1e-3);
        let fallback_period = Duration::from_secs_f64(1.0 / self.config.daemon.fallback_rate_hz);
        let housekeeping =
            Duration::from_secs_f64(self.config.daemon.housekeeping_period_ms * 1e-3);
        let mut workers = std::mem::take(&mut self.workers);
        let listeners = workers
            .iter_mut()
            .map(|w| w.listeners())
            .collect::<Result<Vec<_>, _>>()?;
        let result = {
            // Only nominal commands wake the loop: the state is drained when a command
            // arrives, so a wake-up per state sample would only add latency.
            let mut nominal_guards = Vec::new();
            for l in &listeners {
                nominal_guards.push(
                    waitset
                        .attach_deadline(&l.nominal, watchdog)
                        .map_err(|e| anyhow::anyhow!("WaitSet attach: {e:?}"))?,
                );
            }
            let fallback_tick = waitset
                .attach_interval(fallback_period)
                .map_err(|e| anyhow::anyhow!("WaitSet attach: {e:?}"))?;
            let housekeeping_tick = waitset
                .attach_interval(housekeeping)
                .map_err(|e| anyhow::anyhow!("WaitSet attach: {e:?}"))?;
            // Which workers have pending work, recorded in the callback (the listeners are
            // borrowed by the guards) and served after it.
            let n = workers.len();
            let mut nominal_ready = vec![false; n];
            let mut housekeeping_due = false;
            let mut watchdog_due = false;
            // The hybrid wait's precise sleeps: ppoll on every vehicle's nominal listener (the
            // WaitSet's epoll timeout rounds up to whole milliseconds).
            let mut pfds: Vec<libc::pollfd> = listeners
                .iter()
                .map(|l| libc::pollfd {
                    // SAFETY: the descriptor stays open as long as the listener, which
                    // outlives this loop.
                    fd: unsafe { l.nominal.file_descriptor().native_handle() },
                    events: libc::POLLIN,
                    revents: 0,
                })
                .collect();
            let mut timers = HybridTimers {
                wake_late_ns: 0.0,
                last_fallback_ns: monotonic_ns(),
                last_signal_check_ns: monotonic_ns(),
                fallback_ns: fallback_period.as_nanos() as u64,
                housekeeping_ns: housekeeping.as_nanos() as u64,
            };
            if workers
                .iter()
                .any(|w| w.wait.params().mode == super::config::WaitMode::Hybrid)
            {
                exact_timer_slack();
            }
            loop {
                // Hybrid: sleep precisely until the soonest vehicle's spin window, then spin in
                // it; the WaitSet sleeps only while no window is planned.
                if let Some((i, window)) = next_window(&workers, monotonic_ns()) {
                    let hybrid = self.hybrid_step(
                        &mut workers,
                        &listeners,
                        &mut pfds,
                        &mut timers,
                        i,
                        window,
                    );
                    match hybrid {
                        Ok(true) => continue,
                        Ok(false) => break Ok(()),
                        Err(e) => break Err(e),
                    }
                }
                let outcome = waitset.wait_and_process_once(|id| {
                    if id.has_event_from(&fallback_tick) {
                        watchdog_due = true;
                    } else if id.has_event_from(&housekeeping_tick) {
                        housekeeping_due = true;
                    } else {
                        for i in 0..n {
                            if id.has_event_from(&nominal_guards[i]) {
                                nominal_ready[i] = true;
                            } else if id.has_missed_deadline(&nominal_guards[i]) {
                                watchdog_due = true;
                            }
                        }
                    }
                    CallbackProgression::Continue
                });
                match outcome {
                    Ok(WaitSetRunResult::TerminationRequest) => break Ok(()),
                    // EINTR: SIGINT, or any interrupted wait (epoll_wait is not restarted after
                    // SIGSTOP/SIGCONT). Only a termination request stops the daemon.
                    Ok(WaitSetRunResult::Interrupt) => {
                        if self.node.wait(Duration::ZERO).is_err() {
                            break Ok(());
                        }
                    }
                    Ok(_) => {}
                    Err(e) => break Err(anyhow::anyhow!("WaitSet failed: {e:?}")),
                }
                if self.stop_requested() {
                    break Ok(());
                }
                for ((w, l), ready) in workers
                    .iter_mut()
                    .zip(&listeners)
                    .zip(nominal_ready.iter_mut())
                {
                    if std::mem::take(ready) {
                        VehicleWorker::drain_events(&l.nominal, w.id());
                        w.process_nominals();
                    }
                }
                let now = monotonic_ns();
                if std::mem::take(&mut watchdog_due) {
                    for w in workers.iter_mut() {
                        // A command whose notification was lost (published while the listener
                        // was being created) is answered here, at the latest one period late.
                        w.process_nominals();
                        w.watchdog(now);
                    }
                }
                if std::mem::take(&mut housekeeping_due) {
                    for (w, l) in workers.iter().zip(&listeners) {
                        VehicleWorker::drain_events(&l.state, w.id());
                    }
                    self.housekeeping(&mut workers, now);
                }
            }
        };
        self.workers = workers;
        result
    }

    /// One step of the hybrid wait for vehicle `i`'s `window`: before it, sleep precisely
    /// (serving any command that comes meanwhile); in it, spin for the command while serving
    /// every vehicle. Runs the fallback and housekeeping timers by the clock, as the WaitSet
    /// would. Returns false when the daemon must stop.
    fn hybrid_step(
        &mut self,
        workers: &mut [VehicleWorker],
        listeners: &[super::vehicle::VehicleListeners],
        pfds: &mut [libc::pollfd],
        timers: &mut HybridTimers,
        i: usize,
        window: Window,
    ) -> anyhow::Result<bool> {
        let now = monotonic_ns();
        let wake_at = window.start_ns.saturating_sub(timers.wake_late_ns as u64);
        if now < wake_at {
            // At most one fallback period at a time, so that the watchdog and housekeeping
            // timers below run on time however long the vehicle's period is.
            let full = wake_at - now <= timers.fallback_ns;
            let ready = precise_wait(pfds, (wake_at - now).min(timers.fallback_ns))?;
            let woke = monotonic_ns();
            if ready == 0 && full {
                // Learn how late a timed sleep wakes, to start the next one that much earlier.
                let late = woke.saturating_sub(wake_at).min(200_000) as f64;
                timers.wake_late_ns += (late - timers.wake_late_ns) / 8.0;
            }
            for ((w, l), p) in workers.iter_mut().zip(listeners).zip(pfds.iter()) {
                if p.revents != 0 {
                    VehicleWorker::drain_events(&l.nominal, w.id());
                    w.process_nominals();
                }
            }
        } else {
            spin_window(workers, i, &window, &self.stop);
        }
        let now = monotonic_ns();
        if now.saturating_sub(timers.last_fallback_ns) >= timers.fallback_ns {
            timers.last_fallback_ns = now;
            for w in workers.iter_mut() {
                w.process_nominals();
                w.watchdog(now);
            }
        }
        if now.saturating_sub(self.last_housekeeping_ns) >= timers.housekeeping_ns {
            for (w, l) in workers.iter().zip(listeners) {
                VehicleWorker::drain_events(&l.state, w.id());
            }
            self.housekeeping(workers, now);
        }
        if self.stop_requested() {
            return Ok(false);
        }
        if now.saturating_sub(timers.last_signal_check_ns) >= 1_000_000 {
            timers.last_signal_check_ns = now;
            if self.node.wait(Duration::ZERO).is_err() {
                return Ok(false);
            }
        }
        Ok(true)
    }

    fn run_spin(&mut self) -> anyhow::Result<()> {
        let mut workers = std::mem::take(&mut self.workers);
        for w in workers.iter_mut() {
            w.spin_loop = true;
            // Polling needs no listener; one left unread would fill with the clients'
            // notifications.
            drop(w.listeners());
        }
        let housekeeping_ns = (self.config.daemon.housekeeping_period_ms * 1e6) as u64;
        let mut last_signal_check = monotonic_ns();
        let mut polls = 0u32;
        loop {
            let mut served = 0;
            for w in workers.iter_mut() {
                served += w.process_nominals();
            }
            // The clock and the timers every 64th idle poll: a clock read costs as much as a
            // poll, and each one delays the next command's receipt.
            polls = polls.wrapping_add(1);
            if served == 0 && !polls.is_multiple_of(64) {
                std::hint::spin_loop();
                continue;
            }
            let now = monotonic_ns();
            for w in workers.iter_mut() {
                w.watchdog(now);
            }
            if now.saturating_sub(self.last_housekeeping_ns) >= housekeeping_ns {
                self.housekeeping(&mut workers, now);
            }
            if self.stop_requested() {
                break;
            }
            // Signals are checked every millisecond, not every spin.
            if now.saturating_sub(last_signal_check) >= 1_000_000 {
                last_signal_check = now;
                if self.node.wait(Duration::ZERO).is_err() {
                    break;
                }
            }
        }
        self.workers = workers;
        Ok(())
    }

    /// The periodic summary. Peer tracking and dead-node cleanup run on the housekeeper thread:
    /// a cleanup pass walks iceoryx2's node directory and retries every dead node it cannot
    /// remove, which took ~300 µs with a few unremovable leftovers, once per housekeeping period
    /// (it showed as the p99 of 1 kHz round trips while it ran here).
    fn housekeeping(&mut self, workers: &mut [VehicleWorker], now: u64) {
        self.last_housekeeping_ns = now;
        // systemd watchdog: pinged from the serving thread, so a stalled loop is restarted.
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
        let period_ns = (self.config.daemon.summary_period_s * 1e9) as u64;
        if now.saturating_sub(self.last_summary_ns) >= period_ns {
            let start = Duration::from_nanos(self.last_summary_ns.saturating_sub(self.started_ns));
            let length = Duration::from_nanos(now - self.last_summary_ns);
            self.last_summary_ns = now;
            for w in workers.iter_mut() {
                w.publish_diagnostics(DaemonState::Running);
                log_summary(w, "latency summary");
                if let Some(out) = self.histogram_log.as_mut() {
                    let id = w.id().to_string();
                    let written = w
                        .latency
                        .write_interval(out, &id, start, length)
                        .and_then(|_| out.flush().map_err(|e| e.to_string()));
                    if let Err(e) = written {
                        tracing::error!(path = ?self.log_path, error = %e, "histogram log write failed; disabling it, filtering continues");
                        self.histogram_log = None;
                        break;
                    }
                }
            }
        }
    }

    fn shutdown(&mut self) {
        tracing::info!("stopping");
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        if let Some(housekeeper) = self.housekeeper.take() {
            housekeeper.stop();
        }
        for w in self.workers.iter_mut() {
            w.publish_diagnostics(DaemonState::Stopping);
            log_summary(w, "final latency summary");
            if let Some(p) = w.prediction() {
                tracing::info!(
                    vehicle = %w.id(),
                    predicted = p.predicted,
                    unpredicted = p.unpredicted,
                    checks = p.checks,
                    exceeded = p.exceeded,
                    peak_error_mps2 = p.peak_error_mps2,
                    declared_mps2 = w.filter_config().robust.inner_loop_error_mps2,
                    steady_mps2 = w.filter_config().robust.inner_loop_error_at(Some(0.0)),
                    "prediction over the delay"
                );
            }
        }
        if let Some(out) = self.histogram_log.as_mut() {
            let _ = out.flush();
        }
    }
}

/// The hybrid path's clocks: how late timed sleeps wake, and when the timers last ran.
#[derive(Debug)]
struct HybridTimers {
    wake_late_ns: f64,
    last_fallback_ns: u64,
    last_signal_check_ns: u64,
    fallback_ns: u64,
    housekeeping_ns: u64,
}

/// The soonest spin window among the vehicles, with the vehicle's index.
fn next_window(workers: &[VehicleWorker], now_ns: u64) -> Option<(usize, Window)> {
    workers
        .iter()
        .enumerate()
        .filter_map(|(i, w)| w.wait.window(now_ns).map(|win| (i, win)))
        .min_by_key(|(_, w)| w.start_ns)
}

/// Timed sleeps of a normal (SCHED_OTHER) thread end anywhere up to its timer slack after
/// they are due, 50 µs by default; the hybrid wait's precise sleeps want 1 ns, as cyclictest
/// asks. (SCHED_FIFO threads have no slack.) Applies to the calling thread only.
fn exact_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes a plain integer and affects the calling thread only.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    if rc != 0 {
        tracing::warn!(error = %std::io::Error::last_os_error(), "PR_SET_TIMERSLACK failed; hybrid sleeps may wake up to 50 µs late");
    }
}

/// Sleeps on the nominal listeners for at most `timeout_ns` on the high-resolution timer;
/// returns how many became readable (0 on timeout or a signal).
fn precise_wait(pfds: &mut [libc::pollfd], timeout_ns: u64) -> std::io::Result<usize> {
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    for p in pfds.iter_mut() {
        p.revents = 0;
    }
    // SAFETY: a valid array of pollfds and a valid timespec, no signal mask change.
    let rc = unsafe {
        libc::ppoll(
            pfds.as_mut_ptr(),
            pfds.len() as libc::nfds_t,
            &ts,
            std::ptr::null(),
        )
    };
    if rc < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            return Ok(0);
        }
        return Err(e);
    }
    Ok(rc as usize)
}

/// Spins for vehicle `i`'s command until it comes or the window ends, serving every vehicle
/// meanwhile; reports the spin to the vehicle's hybrid wait. No allocation; no syscall in the
/// loop but the vDSO clock, and one `getrusage` on each side of it.
fn spin_window(workers: &mut [VehicleWorker], i: usize, window: &Window, stop: &AtomicBool) {
    workers[i].warm();
    let switches = involuntary_switches();
    let start = monotonic_ns();
    let mut last = start;
    let mut longest_gap = 0;
    let mut outcome = SpinOutcome::Miss;
    loop {
        let mut hit = false;
        for (j, w) in workers.iter_mut().enumerate() {
            hit |= w.process_nominals() > 0 && j == i;
        }
        let t = monotonic_ns();
        longest_gap = longest_gap.max(t.saturating_sub(last));
        last = t;
        if hit {
            outcome = SpinOutcome::Hit;
            break;
        }
        if last >= window.end_ns || stop.load(Ordering::Relaxed) {
            break;
        }
        std::hint::spin_loop();
    }
    // CPU pressure: another thread held the CPU for long (an involuntary switch and a long
    // gap in the loop). A short switch is a kernel worker's moment; a gap alone is the
    // hypervisor stealing the vCPU, which spinning less would not cure (counted as pressure
    // once, it degraded a 100 Hz vehicle to event mode most of the time on this VM).
    let preempted = involuntary_switches() > switches && longest_gap > PREEMPTION_GAP_NS;
    workers[i]
        .wait
        .spun(window, outcome, preempted, last.saturating_sub(start), last);
}

/// Involuntary context switches of the calling thread so far.
fn involuntary_switches() -> i64 {
    // SAFETY: an all-zero rusage is valid, and getrusage writes only into it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: a valid pointer to a rusage; RUSAGE_THREAD is the calling thread.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    if rc == 0 { usage.ru_nivcsw } else { 0 }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn log_summary(w: &VehicleWorker, what: &str) {
    let d = w.diagnostics(DaemonState::Running);
    tracing::info!(
        vehicle = %w.id(),
        ticks = d.ticks,
        passthrough = d.passthrough,
        modified = d.modified,
        fallback = d.fallback,
        deadline_misses = d.deadline_misses,
        rejected = d.rejected_samples,
        solve_p50_us = us(d.solve.p50_ns),
        solve_p99_us = us(d.solve.p99_ns),
        tick_p50_us = us(d.tick.p50_ns),
        tick_p99_us = us(d.tick.p99_ns),
        tick_p999_us = us(d.tick.p999_ns),
        tick_max_us = us(d.tick.max_ns),
        e2e_p99_us = us(d.end_to_end.p99_ns),
        wait = leash_contract::WaitInForce::from_u8(d.wait_mode).map_or("unknown", |m| m.as_str()),
        spin_hits = d.spin_hits,
        spin_misses = d.spin_misses,
        spin_preempted = d.spin_preempted,
        wait_degradations = d.wait_degradations,
        "{what}"
    );
}

/// A [`Daemon`] serving on a thread of this process (see [`spawn`]).
#[derive(Debug)]
pub struct RunningDaemon {
    stop: StopHandle,
    thread: std::thread::JoinHandle<anyhow::Result<()>>,
}

impl RunningDaemon {
    /// Stops the daemon and waits for its clean shutdown.
    pub fn stop(self) -> anyhow::Result<()> {
        self.stop.stop();
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the daemon thread panicked"))?
    }
}

/// Starts a daemon on a new thread of this process, for embedding and for tests. `on_thread`
/// runs first on the serving thread (to pin it, or to mark it for an allocation count). Returns
/// once the ports exist; start-up errors come back here.
pub fn spawn(
    config: DaemonConfig,
    options: RunOptions,
    on_thread: impl FnOnce() + Send + 'static,
) -> anyhow::Result<RunningDaemon> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = std::thread::Builder::new()
        .name("leash-daemon".into())
        .spawn(move || {
            on_thread();
            let mut daemon = match Daemon::new(config, &options) {
                Ok(d) => d,
                Err(e) => {
                    let message = format!("{e:#}");
                    let _ = ready_tx.send(Err(e));
                    return Err(anyhow::anyhow!(message));
                }
            };
            let _ = ready_tx.send(Ok(daemon.stop_handle()));
            daemon.run(options.mode)
        })?;
    match ready_rx.recv() {
        Ok(Ok(stop)) => Ok(RunningDaemon { stop, thread }),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => Err(anyhow::anyhow!("the daemon thread died during start-up")),
    }
}
