//! One vehicle served by the daemon: its ports, its filter workspace, its counters and
//! histograms. `process_nominals` is the per-tick hot path: receive, filter, publish, record; it
//! does not allocate, lock or log.

use super::config::DaemonParams;
use super::latency::{LatencyStats, summarize};
use crate::{FilterConfig, SafetyFilter};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use leash_contract::{
    CONTRACT_VERSION, CommandStatus, DaemonState, Diagnostics, FallbackReason, FilteredCommand,
    NominalCommand, VehicleId, VehicleState,
};
use leash_transport::monotonic_ns;
use leash_transport::transport::{TransportError, VehicleServices, event_ids};

/// Counters published on diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Nominal commands answered.
    pub ticks: u64,
    /// Forwarded unchanged.
    pub passthrough: u64,
    /// Modified by the QP.
    pub modified: u64,
    /// Fallbacks of every reason, watchdog included.
    pub fallback: u64,
    /// Fallbacks per reason code.
    pub fallback_by_reason: [u64; 16],
    /// Samples refused at the transport (version, order).
    pub rejected_samples: u64,
    /// Commands whose disturbance estimate exceeded the declared bounds.
    pub bound_exceeded: u64,
    /// Commands that were the maximum-authority brake.
    pub max_brake: u64,
}

/// Sequence tracking of one input stream; restarts when the publisher changes.
#[derive(Debug, Default, Clone, Copy)]
struct SeqTracker {
    origin: Option<UniquePublisherId>,
    last_seq: u64,
}

impl SeqTracker {
    /// True if `seq` from `origin` is newer than the last accepted sample.
    fn accept(&mut self, origin: UniquePublisherId, seq: u64) -> bool {
        if self.origin != Some(origin) {
            self.origin = Some(origin);
            self.last_seq = seq;
            return true;
        }
        if seq > self.last_seq {
            self.last_seq = seq;
            true
        } else {
            false
        }
    }
}

/// The event-loop listeners of one vehicle.
#[derive(Debug)]
pub struct VehicleListeners {
    /// Notified after each state sample.
    pub state: Listener<ipc::Service>,
    /// Notified after each nominal command.
    pub nominal: Listener<ipc::Service>,
}

/// The ports and filter of one vehicle.
pub struct VehicleWorker {
    id: VehicleId,
    state_sub: Subscriber<ipc::Service, VehicleState, ()>,
    nominal_sub: Subscriber<ipc::Service, NominalCommand, ()>,
    filtered_pub: Publisher<ipc::Service, FilteredCommand, ()>,
    filtered_notifier: Notifier<ipc::Service>,
    diagnostics_pub: Publisher<ipc::Service, Diagnostics, ()>,
    services: VehicleServices,
    filter: SafetyFilter,
    params: DaemonParams,
    last_state: Option<VehicleState>,
    /// The state stream's period measured from successive stamps, as a peak that rises at
    /// once and decays by 1 % per state, ns (0 until two states came).
    state_period_peak_ns: f64,
    /// The last nominal command answered (for [`VehicleWorker::warm`]).
    last_nominal: Option<NominalCommand>,
    /// Why the newest state sample was refused, until an acceptable one arrives.
    state_refused: Option<FallbackReason>,
    state_seq: SeqTracker,
    nominal_seq: SeqTracker,
    last_nominal_rx_ns: u64,
    last_fallback_ns: u64,
    inputs_seen: bool,
    filtered_seq: u64,
    diagnostics_seq: u64,
    started_ns: u64,
    /// Counters since start.
    pub counters: Counters,
    /// Histograms since start.
    pub latency: LatencyStats,
    /// The hybrid wait's cadence and counters (used by the event loop).
    pub wait: super::wait::Hybrid,
    /// The whole loop spins (`run --spin`): reported as such.
    pub spin_loop: bool,
}

impl std::fmt::Debug for VehicleWorker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VehicleWorker")
            .field("id", &self.id)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn transport(name: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::new(name, e)
}

impl VehicleWorker {
    /// Opens the vehicle's services and ports and builds its filter workspace.
    pub fn new(
        node: &Node<ipc::Service>,
        id: VehicleId,
        filter_config: &FilterConfig,
        params: &DaemonParams,
    ) -> anyhow::Result<Self> {
        let services = VehicleServices::open_or_create(node, &id)?;
        let id_str = id.to_string();
        let id_str = id_str.as_str();
        let n = &services.names;
        let filter = SafetyFilter::new(filter_config.clone())?;
        let state_sub = services
            .state
            .subscriber_builder()
            .buffer_size(leash_transport::transport::DAEMON_STATE_BUFFER)
            .create()
            .map_err(|e| transport(&n.state, e))?;
        let nominal_sub = services
            .nominal
            .subscriber_builder()
            .create()
            .map_err(|e| transport(&n.nominal, e))?;
        // The filtered publisher comes last: clients take its existence as "daemon ready", so
        // the input subscribers must already be there.
        let filtered_pub = services
            .filtered
            .publisher_builder()
            .create()
            .map_err(|e| transport(&n.filtered, e))?;
        let diagnostics_pub = services
            .diagnostics
            .publisher_builder()
            .create()
            .map_err(|e| transport(&n.diagnostics, e))?;
        let filtered_notifier = services
            .filtered_event
            .notifier_builder()
            .default_event_id(event_ids::SAMPLE)
            .create()
            .map_err(|e| transport(&n.filtered, e))?;
        Ok(Self {
            latency: LatencyStats::new(params.tick_budget_us * 1000),
            id,
            state_sub,
            nominal_sub,
            filtered_pub,
            filtered_notifier,
            diagnostics_pub,
            services,
            filter,
            params: params.clone(),
            last_state: None,
            state_period_peak_ns: 0.0,
            last_nominal: None,
            state_refused: None,
            state_seq: SeqTracker::default(),
            nominal_seq: SeqTracker::default(),
            last_nominal_rx_ns: 0,
            last_fallback_ns: 0,
            inputs_seen: false,
            filtered_seq: 0,
            diagnostics_seq: 0,
            started_ns: monotonic_ns(),
            counters: Counters::default(),
            wait: super::wait::Hybrid::new(params.wait_for(id_str)),
            spin_loop: false,
        })
    }

    /// Listener ports that wake the event loop on new state and nominal samples. They live
    /// apart from the worker so that a WaitSet can borrow them while the worker is mutated.
    pub fn listeners(&self) -> Result<VehicleListeners, TransportError> {
        let n = &self.services.names;
        Ok(VehicleListeners {
            state: self
                .services
                .state_event
                .listener_builder()
                .create()
                .map_err(|e| transport(&n.state, e))?,
            nominal: self
                .services
                .nominal_event
                .listener_builder()
                .create()
                .map_err(|e| transport(&n.nominal, e))?,
        })
    }

    /// The vehicle id.
    pub fn id(&self) -> &VehicleId {
        &self.id
    }

    /// Takes every queued state sample and keeps the newest acceptable one. No allocation.
    pub fn drain_states(&mut self) {
        while let Ok(Some(sample)) = self.state_sub.receive() {
            let s = *sample.payload();
            let restarted = self.state_seq.origin.is_some_and(|o| o != sample.origin());
            let refused = if s.contract_version != CONTRACT_VERSION {
                Some(FallbackReason::ContractMismatch)
            } else if !self.state_seq.accept(sample.origin(), s.seq) {
                Some(FallbackReason::OutOfOrder)
            } else {
                None
            };
            if refused.is_some() {
                // Not silently dropped: the newest state was refused, so the next command is
                // answered with a fallback naming why, not against an older state.
                self.counters.rejected_samples += 1;
                self.state_refused = refused;
                continue;
            }
            self.state_refused = None;
            // A new publisher is a restarted state stream: what the observer learned is stale.
            if restarted {
                self.filter.reset_observer();
                self.state_period_peak_ns = 0.0;
            }
            if let Some(last) = self.last_state
                && s.stamp_ns > last.stamp_ns
            {
                let dt = (s.stamp_ns - last.stamp_ns) as f64;
                // Gaps the observer treats as a restart are not a period.
                if dt <= self.filter.config().robust.observer_max_gap_s * 1e9 {
                    self.state_period_peak_ns =
                        dt.max(self.state_period_peak_ns * 0.99 + dt * 0.01);
                }
            }
            self.last_state = Some(s);
        }
    }

    /// Answers every queued nominal command with one filtered command. Returns how many.
    /// The hot path: no allocation, no lock, no log.
    pub fn process_nominals(&mut self) -> usize {
        let mut answered = 0;
        while let Ok(Some(sample)) = self.nominal_sub.receive() {
            let received_ns = monotonic_ns();
            let origin = sample.origin();
            let nominal = *sample.payload();
            drop(sample);
            // An autopilot publishes the state before the command it computed from it, so the
            // freshest state is taken after the command is seen.
            self.drain_states();
            self.last_nominal_rx_ns = received_ns;
            self.inputs_seen = true;
            // The cadence is learned from publication times: the client's stamp when it is
            // on this clock and plausible (published within the last 2 ms), else the receipt.
            let published_ns = if (received_ns.saturating_sub(2_000_000)..=received_ns)
                .contains(&nominal.stamp_ns)
            {
                nominal.stamp_ns
            } else {
                received_ns
            };
            self.wait.observe(published_ns);
            // How late it is read, when its stamp is on this clock (earlier, within a second).
            let late_ns = received_ns.saturating_sub(nominal.stamp_ns);
            if self.params.clock == super::config::DaemonClock::Monotonic
                && nominal.stamp_ns <= received_ns
                && late_ns < 1_000_000_000
            {
                self.wait.received(late_ns, received_ns);
            }
            let refused = if nominal.contract_version != CONTRACT_VERSION {
                Some(FallbackReason::ContractMismatch)
            } else if !self.nominal_seq.accept(origin, nominal.seq) {
                Some(FallbackReason::OutOfOrder)
            } else {
                None
            };
            if refused.is_some() {
                self.counters.rejected_samples += 1;
            }
            let refused = refused.or(self.state_refused);
            let now_ns = match self.params.clock {
                super::config::DaemonClock::Monotonic => received_ns,
                super::config::DaemonClock::Stamps => nominal.stamp_ns,
            };
            let cmd = self.compute(&nominal, refused, now_ns);
            self.last_nominal = Some(nominal);
            let notify = nominal.flags & leash_contract::nominal_flags::CLIENT_POLLS == 0;
            if let Some(published_ns) = self.publish(cmd, notify) {
                self.counters.ticks += 1;
                self.latency.record(
                    cmd.solve_ns,
                    published_ns.saturating_sub(received_ns),
                    published_ns.saturating_sub(nominal.stamp_ns),
                );
            }
            answered += 1;
        }
        answered
    }

    /// Builds the last tick's rows and solves them on the exact path, reading the real
    /// filter's data and writing nothing (no observer update, nothing published, no
    /// allocation), so that the code and data of a tick are in cache when the expected command
    /// comes. The hybrid wait calls it as its window opens: after 10 ms asleep the daemon's
    /// tick took 22 µs at the median against 6 µs at 1 kHz, cold caches on a shared host.
    pub fn warm(&self) {
        if let (Some(s), Some(n)) = (self.last_state, self.last_nominal) {
            let p = self.filter.problem(&s, &n);
            let w = self.filter.weights();
            std::hint::black_box(leash_filter::exact::solve_exact(
                &p,
                &w,
                self.filter.cones(),
            ));
        }
    }

    /// The oldest a state may be when a command comes, ns: `max-state-age-ms`, or one and a
    /// half of the state stream's measured period when that is longer (a state may be a whole
    /// period old when the command computed after it comes), but never past the observer's
    /// gap limit. The filter measures the age it then flies with and widens its margin for it.
    pub fn max_state_age_ns(&self) -> f64 {
        let configured = self.params.max_state_age_ms * 1e6;
        let gap = self.filter.config().robust.observer_max_gap_s * 1e9;
        configured.max((1.5 * self.state_period_peak_ns).min(gap))
    }

    /// The freshest state if it is inside the age window at `now_ns`.
    fn fresh_state(&self, now_ns: u64) -> Option<VehicleState> {
        let s = self.last_state?;
        let age_ns = now_ns as i128 - s.stamp_ns as i128;
        let max_age = self.max_state_age_ns() as i128;
        let max_skew = (self.params.max_future_skew_ms * 1e6) as i128;
        (age_ns <= max_age && -age_ns <= max_skew).then_some(s)
    }

    fn compute(
        &mut self,
        nominal: &NominalCommand,
        refused: Option<FallbackReason>,
        now_ns: u64,
    ) -> FilteredCommand {
        let fresh = self.fresh_state(now_ns);
        // Without a usable state the fallback brakes against the last state's velocity carried
        // forward: a hold (u = −f − d̂) would keep the vehicle moving at it.
        let last = self.last_state;
        let cmd = match (refused, fresh) {
            (Some(reason), Some(s)) => self.filter.fallback(&s, nominal, reason),
            (Some(reason), None) => {
                self.filter
                    .fallback_stale(last.as_ref(), nominal, reason, now_ns)
            }
            (None, None) => self.filter.fallback_stale(
                last.as_ref(),
                nominal,
                FallbackReason::StaleState,
                now_ns,
            ),
            (None, Some(s)) => return self.filter.filter(&s, nominal),
        };
        self.filter.note_applied(&cmd, now_ns);
        cmd
    }

    /// Stamps, publishes and notifies. Returns the publication time, or `None` if iceoryx2
    /// refused the loan (counted as a solver-independent failure in the log summary).
    fn publish(&mut self, mut cmd: FilteredCommand, notify: bool) -> Option<u64> {
        self.filtered_seq += 1;
        cmd.seq = self.filtered_seq;
        self.counters.bound_exceeded += u64::from(cmd.bound_exceeded());
        self.counters.max_brake +=
            u64::from(cmd.flags & leash_contract::command_flags::MAX_BRAKE != 0);
        match CommandStatus::from_u8(cmd.status) {
            Some(CommandStatus::Passthrough) => self.counters.passthrough += 1,
            Some(CommandStatus::Modified) => self.counters.modified += 1,
            _ => {
                self.counters.fallback += 1;
                if let Some(slot) = self
                    .counters
                    .fallback_by_reason
                    .get_mut(cmd.reason as usize)
                {
                    *slot += 1;
                }
            }
        }
        let sample = self.filtered_pub.loan_uninit().ok()?;
        cmd.stamp_ns = monotonic_ns();
        sample.write_payload(cmd).send().ok()?;
        if notify {
            let _ = self.filtered_notifier.notify();
        }
        Some(monotonic_ns())
    }

    /// Publishes a flagged watchdog fallback when no nominal command arrived within the
    /// watchdog timeout, at most at the fallback rate. Returns true if one was published.
    pub fn watchdog(&mut self, now_ns: u64) -> bool {
        if !self.inputs_seen {
            return false;
        }
        let timeout_ns = (self.params.watchdog_timeout_ms * 1e6) as u64;
        let period_ns = (1e9 / self.params.fallback_rate_hz) as u64;
        if now_ns.saturating_sub(self.last_nominal_rx_ns) < timeout_ns
            || now_ns.saturating_sub(self.last_fallback_ns) < period_ns
        {
            return false;
        }
        self.last_fallback_ns = now_ns;
        self.drain_states();
        let nominal = NominalCommand {
            seq: 0,
            stamp_ns: 0,
            ..NominalCommand::default()
        };
        let last = self.last_state;
        let cmd = match self.fresh_state(now_ns) {
            Some(state) => self
                .filter
                .fallback(&state, &nominal, FallbackReason::Watchdog),
            None => self.filter.fallback_stale(
                last.as_ref(),
                &nominal,
                FallbackReason::Watchdog,
                now_ns,
            ),
        };
        self.filter.note_applied(&cmd, now_ns);
        self.publish(cmd, true).is_some()
    }

    /// True while the watchdog holds the vehicle (inputs seen, then missing).
    pub fn starving(&self, now_ns: u64) -> bool {
        self.inputs_seen
            && now_ns.saturating_sub(self.last_nominal_rx_ns)
                >= (self.params.watchdog_timeout_ms * 1e6) as u64
    }

    /// The filter's configuration.
    pub fn filter_config(&self) -> &leash_filter::FilterConfig {
        self.filter.config()
    }

    /// With `barrier.predict-delay`: what the prediction did, and how it checked out.
    pub fn prediction(&self) -> Option<leash_filter::predictor::PredictionStats> {
        self.filter.prediction_stats()
    }

    /// The diagnostics sample of this vehicle now.
    pub fn diagnostics(&self, state: DaemonState) -> Diagnostics {
        let now = monotonic_ns();
        Diagnostics {
            contract_version: CONTRACT_VERSION,
            daemon_state: state as u8,
            seq: self.diagnostics_seq,
            stamp_ns: now,
            uptime_ns: now.saturating_sub(self.started_ns),
            ticks: self.counters.ticks,
            passthrough: self.counters.passthrough,
            modified: self.counters.modified,
            fallback: self.counters.fallback,
            fallback_by_reason: self.counters.fallback_by_reason,
            deadline_misses: self.latency.deadline_misses,
            rejected_samples: self.counters.rejected_samples,
            solve: summarize(&self.latency.solve),
            tick: summarize(&self.latency.tick),
            end_to_end: summarize(&self.latency.end_to_end),
            bound_exceeded: self.counters.bound_exceeded,
            max_brake: self.counters.max_brake,
            command_period_s: self.filter.measured_period_s(),
            margin_m: self.filter.margin_m(),
            disturbance_mps2: self.filter.observer().estimate().into(),
            wait_mode: if self.spin_loop {
                leash_contract::WaitInForce::Spin
            } else {
                self.wait.in_force(now)
            } as u8,
            learned_period_s: self.wait.cadence().period_ns().unwrap_or(0.0) * 1e-9,
            arrival_jitter_s: self.wait.cadence().jitter_ns() * 1e-9,
            spin_hits: self.wait.counters.hits,
            spin_misses: self.wait.counters.misses,
            spin_preempted: self.wait.counters.preempted,
            wait_degradations: self.wait.counters.degradations,
            spin_ns: self.wait.counters.spin_ns,
            ..Diagnostics::default()
        }
    }

    /// Publishes [`VehicleWorker::diagnostics`]. Off the hot path.
    pub fn publish_diagnostics(&mut self, state: DaemonState) {
        self.diagnostics_seq += 1;
        let d = self.diagnostics(state);
        if let Ok(sample) = self.diagnostics_pub.loan_uninit() {
            let _ = sample.write_payload(d).send();
        }
    }

    /// Drains a listener's pending events; returns true if any was a data event. Peer events
    /// (notifier created, dropped, dead) are rare and logged.
    pub fn drain_events(listener: &Listener<ipc::Service>, vehicle: &VehicleId) -> bool {
        let mut data = false;
        let _ = listener.try_wait(|ev| {
            if ev.id == event_ids::SAMPLE {
                data = true;
            } else if ev.id == event_ids::PEER_DEAD {
                tracing::warn!(vehicle = %vehicle, "a peer process died");
            } else if ev.id == event_ids::PEER_CAME {
                tracing::debug!(vehicle = %vehicle, "a peer notifier came");
            } else if ev.id == event_ids::PEER_LEFT {
                tracing::debug!(vehicle = %vehicle, "a peer notifier left");
            }
        });
        data
    }

    /// The filter, e.g. for its configuration.
    pub fn filter(&self) -> &SafetyFilter {
        &self.filter
    }
}
