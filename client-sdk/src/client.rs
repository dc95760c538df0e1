//! The `Client` an autopilot links: publish state and nominal commands, receive the filtered
//! command, and learn within one deadline when the daemon is gone.

use crate::clock::monotonic_ns;
use crate::contract::{CONTRACT_VERSION, FilteredCommand, NominalCommand, VehicleState};
use crate::service_names::{VehicleId, VehicleIdError};
use crate::spin::SpinVerdicts;
use crate::transport::{TransportError, VehicleServices, event_ids};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// What can go wrong on the client side.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClientError {
    /// No filtered command answered within the deadline: the daemon is dead, stalled or absent.
    /// The autopilot must fail safe (brake and hold) now.
    #[error("filter daemon unavailable: no answer within {waited:?}")]
    DaemonUnavailable {
        /// How long the client waited.
        waited: Duration,
    },
    /// Another process already publishes on this vehicle's state or nominal topic.
    #[error("another process already publishes {topic} for this vehicle (single-writer rule)")]
    WriterTaken {
        /// The topic.
        topic: String,
    },
    /// The vehicle id is not valid.
    #[error(transparent)]
    InvalidVehicle(#[from] VehicleIdError),
    /// No vehicle id was given to the builder.
    #[error("Client::builder() needs .vehicle(id)")]
    MissingVehicle,
    /// iceoryx2 refused an operation.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// How a [`Client`] waits for the daemon's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Sleep on the answer's event notification: no CPU while waiting, one wake-up of this
    /// thread (tens of µs on a VM) per round trip.
    Event,
    /// Busy-poll for the answer for up to this long, then sleep on the event. The default,
    /// with [`WaitMode::DEFAULT_SPIN`]: a daemon that answers within it costs no wake-up.
    Hybrid(Duration),
    /// Busy-poll until the answer or the deadline: for a thread with a core of its own.
    Spin,
}

impl WaitMode {
    /// The default hybrid spin: longer than a hybrid or spinning daemon's answer (a few µs)
    /// with room for its tail, at most 5 % of a 1 kHz tick.
    pub const DEFAULT_SPIN: Duration = Duration::from_micros(50);
}

impl Default for WaitMode {
    fn default() -> Self {
        Self::Hybrid(Self::DEFAULT_SPIN)
    }
}

/// Builds a [`Client`].
#[derive(Debug, Clone)]
pub struct ClientBuilder {
    vehicle: Option<String>,
    deadline: Duration,
    wait: WaitMode,
    raw: bool,
}

impl ClientBuilder {
    /// The vehicle to serve.
    pub fn vehicle(mut self, id: &str) -> Self {
        self.vehicle = Some(id.to_owned());
        self
    }

    /// Longest wait for a filtered command before [`ClientError::DaemonUnavailable`]
    /// (default 20 ms).
    pub fn deadline(mut self, deadline: Duration) -> Self {
        self.deadline = deadline;
        self
    }

    /// How to wait for the answer (default [`WaitMode::Hybrid`] with
    /// [`WaitMode::DEFAULT_SPIN`]).
    pub fn wait(mut self, wait: WaitMode) -> Self {
        self.wait = wait;
        self
    }

    /// `true`: [`WaitMode::Spin`]; `false`: the default hybrid wait.
    pub fn spin(mut self, spin: bool) -> Self {
        self.wait = if spin {
            WaitMode::Spin
        } else {
            WaitMode::default()
        };
        self
    }

    /// Publish samples exactly as given: no sequence numbering, no stamping, no version fix-up.
    /// For replay tools and fault-injection tests; an autopilot leaves this off.
    pub fn raw(mut self, raw: bool) -> Self {
        self.raw = raw;
        self
    }

    /// Opens the vehicle's services (creating them if the daemon is not up yet) and the ports.
    pub fn create(self) -> Result<Client, ClientError> {
        let vehicle = VehicleId::new(self.vehicle.as_deref().ok_or(ClientError::MissingVehicle)?)?;
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::new("node", e))?;
        // A crashed earlier client may still hold the single publisher slot.
        node.try_cleanup_dead_nodes();
        let services = VehicleServices::open_or_create(&node, &vehicle)?;
        let writer = |topic: &str, e: iceoryx2::port::publisher::PublisherCreateError| match e {
            iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers => {
                ClientError::WriterTaken {
                    topic: topic.to_owned(),
                }
            }
            other => TransportError::new(topic, other).into(),
        };
        let names = &services.names;
        let state_pub = services
            .state
            .publisher_builder()
            .create()
            .map_err(|e| writer(&names.state, e))?;
        let nominal_pub = services
            .nominal
            .publisher_builder()
            .create()
            .map_err(|e| writer(&names.nominal, e))?;
        let notifier = |svc: &crate::transport::EventService, name: &str| {
            svc.notifier_builder()
                .default_event_id(event_ids::SAMPLE)
                .create()
                .map_err(|e| ClientError::from(TransportError::new(name, e)))
        };
        let state_notifier = notifier(&services.state_event, &names.state)?;
        let nominal_notifier = notifier(&services.nominal_event, &names.nominal)?;
        let filtered_sub = services
            .filtered
            .subscriber_builder()
            .create()
            .map_err(|e| TransportError::new(&names.filtered, e))?;
        let filtered_listener = services
            .filtered_event
            .listener_builder()
            .create()
            .map_err(|e| TransportError::new(&names.filtered, e))?;
        Ok(Client {
            state_pub,
            nominal_pub,
            state_notifier,
            nominal_notifier,
            filtered_sub,
            filtered_listener,
            services,
            node,
            deadline: self.deadline,
            wait: self.wait,
            raw: self.raw,
            state_seq: 0,
            nominal_seq: 0,
            spins: SpinRecord::default(),
        })
    }
}

/// An autopilot's connection to `filter-daemon` for one vehicle.
///
/// Runnable without a daemon: the answer is then [`ClientError::DaemonUnavailable`] after one
/// deadline, and the autopilot brakes on its own.
/// ```
/// use client_sdk::prelude::*;
/// use std::time::Duration;
///
/// let deadline = Duration::from_millis(5);
/// let mut client = Client::builder().vehicle("doc-example").deadline(deadline).create()?;
/// let state = VehicleState { position_m: [1.0, 2.0, 3.0], ..Default::default() };
/// let nominal = NominalCommand { accel_mps2: [0.5, 0.0, 0.0], ..Default::default() };
/// let accel = match client.filter(&state, &nominal, deadline) {
///     Ok(cmd) if !cmd.is_fallback() => cmd.accel_mps2, // safe: fly it
///     Ok(cmd) => cmd.accel_mps2,                        // flagged fallback: it brakes
///     Err(ClientError::DaemonUnavailable { .. }) => {
///         state.velocity_mps.map(|v| -2.0 * v)          // no filter: brake on our own
///     }
///     Err(e) => return Err(e.into()),
/// };
/// assert!(accel.iter().all(|a| a.is_finite()));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct Client {
    // Ports are declared before the node and services so that they drop first.
    state_pub: Publisher<ipc::Service, VehicleState, ()>,
    nominal_pub: Publisher<ipc::Service, NominalCommand, ()>,
    state_notifier: Notifier<ipc::Service>,
    nominal_notifier: Notifier<ipc::Service>,
    filtered_sub: Subscriber<ipc::Service, FilteredCommand, ()>,
    filtered_listener: Listener<ipc::Service>,
    services: VehicleServices,
    node: Node<ipc::Service>,
    deadline: Duration,
    wait: WaitMode,
    raw: bool,
    state_seq: u64,
    nominal_seq: u64,
    spins: SpinRecord,
}

/// How the hybrid wait's recent spins went, judged by the shared [`SpinVerdicts`] (a spin that
/// ends before the answer is a miss). When most answers came only after the spin (the daemon
/// is waking on events, or shares this CPU and waits behind the spin), the client stops
/// spinning for a while, 2 s doubling to 64 s while it keeps failing, as the daemon does.
#[derive(Debug, Default)]
struct SpinRecord {
    verdicts: SpinVerdicts,
    off_until: Option<Instant>,
    /// Times spinning was switched off.
    fallbacks: u64,
}

impl SpinRecord {
    /// Whether spinning is off at `now`.
    fn off(&self, now: Instant) -> bool {
        self.off_until.is_some_and(|t| now < t)
    }

    /// Records a spin whose answer came while spinning (`hit`) or after it, at `now`.
    fn record(&mut self, hit: bool, now: Instant) {
        if let Some(hold_ns) = self.verdicts.record(!hit, false) {
            self.off_until = Some(now + Duration::from_nanos(hold_ns));
            self.fallbacks += 1;
        }
    }
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("vehicle", &self.services.vehicle)
            .field("deadline", &self.deadline)
            .field("wait", &self.wait)
            .field("state_seq", &self.state_seq)
            .field("nominal_seq", &self.nominal_seq)
            .finish_non_exhaustive()
    }
}

impl Client {
    /// Starts a builder.
    pub fn builder() -> ClientBuilder {
        ClientBuilder {
            vehicle: None,
            deadline: Duration::from_millis(20),
            wait: WaitMode::default(),
            raw: false,
        }
    }

    /// The vehicle this client serves.
    pub fn vehicle(&self) -> &VehicleId {
        &self.services.vehicle
    }

    /// The configured answer deadline.
    pub fn deadline(&self) -> Duration {
        self.deadline
    }

    /// How this client waits for answers.
    pub fn wait_mode(&self) -> WaitMode {
        self.wait
    }

    /// Changes how this client waits for answers (and forgets how its spins went).
    pub fn set_wait(&mut self, wait: WaitMode) {
        self.wait = wait;
        self.spins = SpinRecord::default();
    }

    /// Times the hybrid wait stopped spinning for a while because 12 of its last 16 answers
    /// came only after the spin: the daemon was waking on events (its own hybrid wait degraded,
    /// or event mode), or it shared this CPU and waited behind the spin.
    pub fn spin_fallbacks(&self) -> u64 {
        self.spins.fallbacks
    }

    /// True while the hybrid wait has stopped spinning (see [`Client::spin_fallbacks`]).
    pub fn spinning_suspended(&self) -> bool {
        self.spins.off(Instant::now())
    }

    /// True while a daemon publishes filtered commands for this vehicle.
    pub fn daemon_connected(&self) -> bool {
        self.services
            .filtered
            .dynamic_config()
            .number_of_publishers()
            > 0
    }

    /// Waits until a daemon serves this vehicle (polling every 10 ms); false after `timeout`.
    /// For start-up and tests; not for the control loop.
    pub fn wait_connected(&self, timeout: std::time::Duration) -> bool {
        let start = std::time::Instant::now();
        while !self.daemon_connected() {
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        true
    }

    /// Publishes a state sample, zero-copy. The client assigns `seq` (strictly increasing), the
    /// contract version, and `stamp_ns` when it is 0. Returns the sequence number used.
    pub fn publish_state(&mut self, state: &VehicleState) -> Result<u64, ClientError> {
        self.publish_state_notifying(state, true)
    }

    /// [`Client::publish_state`], with the state's event notification or without it. The
    /// daemon wakes on nominal commands only and takes the freshest state when one arrives, so
    /// a round trip ([`Client::filter`]) skips the state's notification: one syscall less.
    fn publish_state_notifying(
        &mut self,
        state: &VehicleState,
        notify: bool,
    ) -> Result<u64, ClientError> {
        self.state_seq += 1;
        let mut s = *state;
        if !self.raw {
            s.seq = self.state_seq;
            s.contract_version = CONTRACT_VERSION;
            if s.stamp_ns == 0 {
                s.stamp_ns = monotonic_ns();
            }
        }
        let name = &self.services.names.state;
        let sample = self
            .state_pub
            .loan_uninit()
            .map_err(|e| TransportError::new(name, e))?;
        sample
            .write_payload(s)
            .send()
            .map_err(|e| TransportError::new(name, e))?;
        if notify {
            self.state_notifier
                .notify()
                .map_err(|e| TransportError::new(name, e))?;
        }
        Ok(s.seq)
    }

    /// Publishes a nominal command, zero-copy, like [`Client::publish_state`]. Returns the
    /// sequence number the command carries.
    pub fn publish_nominal(&mut self, nominal: &NominalCommand) -> Result<u64, ClientError> {
        self.nominal_seq += 1;
        let mut n = *nominal;
        if !self.raw {
            n.seq = self.nominal_seq;
            n.contract_version = CONTRACT_VERSION;
            if self.wait == WaitMode::Spin {
                n.flags |= crate::contract::nominal_flags::CLIENT_POLLS;
            }
            if n.stamp_ns == 0 {
                n.stamp_ns = monotonic_ns();
            }
        }
        let name = &self.services.names.nominal;
        let sample = self
            .nominal_pub
            .loan_uninit()
            .map_err(|e| TransportError::new(name, e))?;
        sample
            .write_payload(n)
            .send()
            .map_err(|e| TransportError::new(name, e))?;
        self.nominal_notifier
            .notify()
            .map_err(|e| TransportError::new(name, e))?;
        Ok(n.seq)
    }

    /// Waits up to `timeout` for the next filtered command (the newest if several are queued).
    pub fn recv_filtered(&mut self, timeout: Duration) -> Result<FilteredCommand, ClientError> {
        self.wait_for(timeout, |_| true)
    }

    /// One round trip: publishes `state` and `nominal`, and waits up to `timeout` for the
    /// filtered command that answers this nominal command.
    pub fn filter(
        &mut self,
        state: &VehicleState,
        nominal: &NominalCommand,
        timeout: Duration,
    ) -> Result<FilteredCommand, ClientError> {
        self.publish_state_notifying(state, false)?;
        let seq = self.publish_nominal(nominal)?;
        let wanted = if self.raw { nominal.seq } else { seq };
        self.wait_for(timeout, |cmd| cmd.nominal_seq == wanted)
    }

    fn wait_for(
        &mut self,
        timeout: Duration,
        mut wanted: impl FnMut(&FilteredCommand) -> bool,
    ) -> Result<FilteredCommand, ClientError> {
        let start = Instant::now();
        let name = &self.services.names.filtered;
        let spin_for = match self.wait {
            WaitMode::Event => Duration::ZERO,
            WaitMode::Hybrid(_) if self.spins.off(start) => Duration::ZERO,
            WaitMode::Hybrid(d) => d,
            WaitMode::Spin => Duration::MAX,
        };
        let judged = matches!(self.wait, WaitMode::Hybrid(_)) && spin_for > Duration::ZERO;
        let mut blocked = false;
        let mut polls = 0u32;
        loop {
            let mut found = None;
            while let Some(sample) = self
                .filtered_sub
                .receive()
                .map_err(|e| TransportError::new(name, e))?
            {
                if wanted(&sample) {
                    found = Some(*sample);
                }
            }
            if let Some(cmd) = found {
                if judged {
                    self.spins.record(!blocked, Instant::now());
                }
                return Ok(cmd);
            }
            // While spinning, the clock is read every 16th poll: a clock read costs as much as
            // a poll and delays seeing the answer.
            polls = polls.wrapping_add(1);
            if spin_for > Duration::ZERO && !polls.is_multiple_of(16) {
                std::hint::spin_loop();
                continue;
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Err(ClientError::DaemonUnavailable { waited });
            }
            if waited < spin_for {
                std::hint::spin_loop();
                continue;
            }
            blocked = true;
            // Sleep on the event. Notifications of answers already taken while spinning are
            // consumed first, then the subscriber is checked once more, so that neither a stale
            // wake-up nor an answer that raced the drain is missed.
            self.filtered_listener
                .try_wait(|_| {})
                .map_err(|e| TransportError::new(name, e))?;
            if !self.filtered_sub.has_samples().unwrap_or(true) {
                wait_readable(&self.filtered_listener, timeout - waited)
                    .map_err(|e| TransportError::new(name, e))?;
            }
        }
    }

    /// The iceoryx2 node, e.g. to run dead-node cleanup.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// Sleeps until `listener` has a notification or `timeout` passes, on the kernel's
/// high-resolution timer (`ppoll`). iceoryx2's `Listener::timed_wait` times out through
/// `SO_RCVTIMEO`, which Linux rounds up to whole scheduler ticks: a 2 ms deadline lasted 8 ms on
/// a HZ=250 kernel, four times the autopilot's budget for failing safe.
fn wait_readable(listener: &Listener<ipc::Service>, timeout: Duration) -> std::io::Result<()> {
    let mut pfd = libc::pollfd {
        // SAFETY: the descriptor stays open as long as the listener, which outlives this call.
        fd: unsafe { listener.file_descriptor().native_handle() },
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    if rc < 0 {
        let e = std::io::Error::last_os_error();
        // A signal: the caller re-checks its deadline and waits again.
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::SpinRecord;
    use crate::spin::SpinVerdicts;
    use std::time::{Duration, Instant};

    fn history(r: &mut SpinRecord, hit: bool, now: Instant) {
        for _ in 0..SpinVerdicts::HISTORY {
            r.record(hit, now);
        }
    }

    #[test]
    fn late_answers_stop_the_spin_for_a_while_and_back_off() {
        let t0 = Instant::now();
        let mut r = SpinRecord::default();
        // 11 late answers of 16: keep spinning.
        for i in 0..SpinVerdicts::HISTORY {
            r.record(i >= 11, t0);
        }
        assert!(!r.off(t0) && r.fallbacks == 0);
        // 16 late: off for 2 s.
        history(&mut r, false, t0);
        assert_eq!(r.fallbacks, 1);
        assert!(r.off(t0 + Duration::from_millis(1999)));
        assert!(!r.off(t0 + Duration::from_millis(2001)));
        // Failing again at once: 4 s.
        let t1 = t0 + Duration::from_secs(3);
        history(&mut r, false, t1);
        assert!(
            r.off(t1 + Duration::from_millis(3999)) && !r.off(t1 + Duration::from_millis(4001))
        );
        // A good history resets the back-off: 2 s again after the next failure.
        let t2 = t1 + Duration::from_secs(5);
        history(&mut r, true, t2);
        history(&mut r, false, t2);
        assert_eq!(r.fallbacks, 3);
        assert!(!r.off(t2 + Duration::from_millis(2001)));
        // Capped at 64 s.
        let mut t = t2;
        for _ in 0..10 {
            t += Duration::from_secs(100);
            history(&mut r, false, t);
        }
        assert!(r.off(t + Duration::from_secs(63)) && !r.off(t + Duration::from_secs(65)));
    }
}
