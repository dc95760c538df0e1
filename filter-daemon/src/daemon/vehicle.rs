//! One vehicle served by the daemon: its ports, its filter, its counters and histograms.
//! `process_nominals` is the per-tick hot path: receive, hand to the filter's [`Supervisor`]
//! (which decides the command and its reason), publish, record; it does not allocate, lock or
//! log. What is decided lives in `leash-filter`; what is received, sent and counted, here.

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
    NominalCommand, VehicleId, VehicleState, command_flags,
};
use leash_filter::supervisor::{Arrival, StateAge, Supervisor};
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
    /// Commands whose speed row was dropped.
    pub speed_relaxed: u64,
    /// Commands whose tension row took the disturbance estimate as measured, or was made soft.
    pub tension_relaxed: u64,
}

impl Counters {
    /// Counts one published answer: its status, its fallback reason and its flags.
    pub fn count(&mut self, cmd: &FilteredCommand) {
        let flag = |bit: u16| u64::from(cmd.flags & bit != 0);
        self.bound_exceeded += u64::from(cmd.bound_exceeded());
        self.max_brake += flag(command_flags::MAX_BRAKE);
        self.speed_relaxed += flag(command_flags::SPEED_RELAXED);
        self.tension_relaxed += flag(command_flags::TENSION_RELAXED);
        match CommandStatus::from_u8(cmd.status) {
            Some(CommandStatus::Passthrough) => self.passthrough += 1,
            Some(CommandStatus::Modified) => self.modified += 1,
            _ => {
                self.fallback += 1;
                if let Some(slot) = self.fallback_by_reason.get_mut(cmd.reason as usize) {
                    *slot += 1;
                }
            }
        }
    }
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
    /// The event loop's listeners, made before the filtered publisher (which clients read as
    /// "daemon ready") so that no notification sent after it is lost; the loop takes them.
    listeners: Option<VehicleListeners>,
    diagnostics_pub: Publisher<ipc::Service, Diagnostics, ()>,
    services: VehicleServices,
    supervisor: Supervisor,
    params: DaemonParams,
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
        let supervisor = Supervisor::new(
            SafetyFilter::new(filter_config.clone())?,
            StateAge {
                max_age_ns: params.max_state_age_ms * 1e6,
                max_future_skew_ns: params.max_future_skew_ms * 1e6,
            },
        );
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
        // the input subscribers and the listeners must already be there. (A command notified
        // before its listener existed woke nobody: under load, a client's first command was
        // answered at the watchdog tick, its state by then stale.)
        let listeners = Self::make_listeners(&services)?;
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
            listeners: Some(listeners),
            diagnostics_pub,
            services,
            supervisor,
            params: params.clone(),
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
    /// apart from the worker so that a WaitSet can borrow them while the worker is mutated:
    /// the first call takes the ones made before the daemon announced itself, later calls
    /// make new ones.
    pub fn listeners(&mut self) -> Result<VehicleListeners, TransportError> {
        match self.listeners.take() {
            Some(l) => Ok(l),
            None => Self::make_listeners(&self.services),
        }
    }

    fn make_listeners(services: &VehicleServices) -> Result<VehicleListeners, TransportError> {
        let n = &services.names;
        Ok(VehicleListeners {
            state: services
                .state_event
                .listener_builder()
                .create()
                .map_err(|e| transport(&n.state, e))?,
            nominal: services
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

    /// Takes every queued state sample: each is refused at the transport (contract version,
    /// order) or offered to the supervisor. No allocation.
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
            match refused {
                // Not silently dropped: the next command is a fallback naming why.
                Some(reason) => {
                    self.counters.rejected_samples += 1;
                    self.supervisor.refuse_state(reason);
                }
                // A new publisher is a restarted state stream.
                None => self.supervisor.offer_state(s, restarted),
            }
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
            let now_ns = match self.params.clock {
                super::config::DaemonClock::Monotonic => received_ns,
                super::config::DaemonClock::Stamps => nominal.stamp_ns,
            };
            let arrival = Arrival::Command {
                nominal: &nominal,
                refused,
            };
            let cmd = self.supervisor.tick(arrival, now_ns);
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

    /// Warms the caches for the expected command ([`Supervisor::warm`]); the hybrid wait
    /// calls it as its window opens.
    pub fn warm(&self) {
        self.supervisor.warm();
    }

    /// The oldest a state may be when a command comes, ns ([`Supervisor::max_state_age_ns`]).
    pub fn max_state_age_ns(&self) -> f64 {
        self.supervisor.max_state_age_ns()
    }

    /// Stamps, publishes and notifies. Returns the publication time, or `None` if iceoryx2
    /// refused the loan (counted as a solver-independent failure in the log summary).
    fn publish(&mut self, mut cmd: FilteredCommand, notify: bool) -> Option<u64> {
        self.filtered_seq += 1;
        cmd.seq = self.filtered_seq;
        self.counters.count(&cmd);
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
        let cmd = self.supervisor.tick(Arrival::Silence, now_ns);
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
        self.supervisor.filter().config()
    }

    /// With `barrier.predict-delay`: what the prediction did, and how it checked out.
    pub fn prediction(&self) -> Option<leash_filter::predictor::PredictionStats> {
        self.supervisor.filter().prediction_stats()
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
            command_period_s: self.supervisor.filter().measured_period_s(),
            margin_m: self.supervisor.filter().margin_m(),
            disturbance_mps2: self.supervisor.filter().observer().estimate().into(),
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
            speed_relaxed: self.counters.speed_relaxed,
            tension_relaxed: self.counters.tension_relaxed,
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
        self.supervisor.filter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(status: CommandStatus, reason: FallbackReason, flags: u16) -> FilteredCommand {
        FilteredCommand {
            status: status as u8,
            reason: reason as u8,
            flags,
            ..FilteredCommand::default()
        }
    }

    #[test]
    fn the_counters_count_each_status_reason_and_flag() {
        let mut c = Counters::default();
        c.count(&answer(
            CommandStatus::Modified,
            FallbackReason::None,
            command_flags::SPEED_RELAXED | command_flags::TENSION_RELAXED,
        ));
        c.count(&answer(
            CommandStatus::Modified,
            FallbackReason::None,
            command_flags::TENSION_RELAXED,
        ));
        c.count(&answer(
            CommandStatus::Fallback,
            FallbackReason::Infeasible,
            command_flags::MAX_BRAKE | command_flags::BOUND_EXCEEDED,
        ));
        c.count(&answer(CommandStatus::Passthrough, FallbackReason::None, 0));
        assert_eq!((c.passthrough, c.modified, c.fallback), (1, 2, 1));
        assert_eq!((c.speed_relaxed, c.tension_relaxed), (1, 2));
        assert_eq!((c.max_brake, c.bound_exceeded), (1, 1));
        assert_eq!(c.fallback_by_reason[FallbackReason::Infeasible as usize], 1);
        assert_eq!(c.fallback_by_reason.iter().sum::<u64>(), 1);
    }
}
