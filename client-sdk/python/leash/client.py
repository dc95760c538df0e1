"""The Leash client for Python autopilots, on the stock iceoryx2 wheel (PyPI, 0.10.x).

Behaves as the Rust `client_sdk::Client`: one round trip per `filter()` call, the answer that
echoes this command's sequence number or `DaemonUnavailable` within the timeout, and no
reconnection code for the caller: when a daemon comes back it serves the same services.

It absorbs the snags a new user of the wheel meets:
- every QoS setting is the SDK's (`transport.rs`), so either side may start first;
- waits go through a `WaitSet` (a `Listener.timed_wait` of 2 ms lasts 7-8 ms);
- samples are copied out and released at once (held samples run into `ExceedsMaxBorrows`);
- peer events (a notifier came, left or died) share the event service with data and are
  ignored as wake-ups;
- every publish is followed by `notify()` (without it the daemon answers only on its fallback
  tick, about 8 ms later).
"""

import ctypes
import time

import iceoryx2 as iox2

from .contract import CONTRACT_VERSION, FilteredCommand, NominalCommand, VehicleState

# The quality of service of leash-transport/src/transport.rs: all peers must agree exactly.
COMMAND_BUFFER = 64
STATE_BUFFER = 64
DIAGNOSTICS_BUFFER = 4
MAX_SUBSCRIBERS = 8
EVENT_SAMPLE = 1
EVENT_PEER_CAME = 2
EVENT_PEER_LEFT = 3
EVENT_PEER_DEAD = 4


class ClientError(Exception):
    """Base of the client's errors."""


class DaemonUnavailable(ClientError):
    """No answer within the timeout: brake and hold now. The client keeps working and is
    answered again once a daemon serves the vehicle."""

    def __init__(self, waited_s: float):
        super().__init__(f"filter daemon unavailable: no answer within {waited_s * 1e3:.1f} ms")
        self.waited_s = waited_s


class WriterTaken(ClientError):
    """Another process already publishes this vehicle's state or nominal commands."""


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC in ns, the clock every Leash stamp uses."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def _service_name(name: str):
    return iox2.ServiceName.new(name)


class Client:
    """An autopilot's connection to filter-daemon for one vehicle."""

    def __init__(self, vehicle: str, deadline_s: float = 0.020, spin_s: float = 50e-6):
        """`spin_s`: how long `filter` polls for the answer before it sleeps on the event (the
        Rust client's hybrid wait; 0 sleeps at once, like `WaitMode::Event`)."""
        if not vehicle or len(vehicle) > 64 or not all(c.isalnum() or c in "-_" for c in vehicle):
            raise ValueError(f"invalid vehicle id {vehicle!r}: 1-64 of [A-Za-z0-9_-]")
        if not deadline_s > 0:
            raise ValueError("deadline_s must be positive")
        if not 0 <= spin_s <= deadline_s:
            raise ValueError("spin_s must be in [0, deadline_s]")
        self.vehicle = vehicle
        self.deadline_s = deadline_s
        self.spin_s = spin_s
        self._state_seq = 0
        self._nominal_seq = 0
        iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
        self._node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        # A crashed earlier client may still hold the single publisher slot.
        self._node.try_cleanup_dead_nodes()
        base = f"leash/{vehicle}"
        self._state = self._pubsub(f"{base}/state", VehicleState, STATE_BUFFER, 1)
        self._nominal = self._pubsub(f"{base}/nominal", NominalCommand, COMMAND_BUFFER, 1)
        self._filtered = self._pubsub(f"{base}/filtered", FilteredCommand, COMMAND_BUFFER, 0)
        state_event = self._event(f"{base}/state")
        nominal_event = self._event(f"{base}/nominal")
        filtered_event = self._event(f"{base}/filtered")
        try:
            self._state_pub = self._state.publisher_builder().create()
            self._nominal_pub = self._nominal.publisher_builder().create()
        except iox2.PublisherCreateError as e:
            raise WriterTaken(f"another process publishes for vehicle {vehicle}: {e}") from e
        sample = iox2.EventId.new(EVENT_SAMPLE)
        self._state_notifier = state_event.notifier_builder().default_event_id(sample).create()
        self._nominal_notifier = nominal_event.notifier_builder().default_event_id(sample).create()
        self._filtered_sub = self._filtered.subscriber_builder().create()
        self._listener = filtered_event.listener_builder().create()
        self._waitset = (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._guard = self._waitset.attach_notification(self._listener)

    def _pubsub(self, name, payload, buffer, history):
        return (
            self._node.service_builder(_service_name(name))
            .publish_subscribe(payload)
            .max_publishers(1)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(buffer)
            .history_size(history)
            .enable_safe_overflow(True)
            .open_or_create()
        )

    def _event(self, pubsub_name):
        return (
            self._node.service_builder(_service_name(pubsub_name + "/event"))
            .event()
            .max_notifiers(MAX_SUBSCRIBERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .notifier_created_event(iox2.EventId.new(EVENT_PEER_CAME))
            .notifier_dropped_event(iox2.EventId.new(EVENT_PEER_LEFT))
            .notifier_dead_event(iox2.EventId.new(EVENT_PEER_DEAD))
            .open_or_create()
        )

    def daemon_connected(self) -> bool:
        """True while a daemon publishes filtered commands for this vehicle."""
        return self._filtered.dynamic_config.number_of_publishers > 0

    def wait_connected(self, timeout_s: float) -> bool:
        """Waits until a daemon serves this vehicle; for start-up, not for the control loop."""
        end = time.monotonic() + timeout_s
        while not self.daemon_connected():
            if time.monotonic() >= end:
                return False
            time.sleep(0.01)
        return True

    def publish_state(self, state: VehicleState) -> int:
        """Publishes a copy of `state`, numbered, versioned and stamped (when 0); returns its seq."""
        self._state_seq += 1
        return self._publish(VehicleState.from_buffer_copy(state), self._state_seq,
                             self._state_pub, self._state_notifier)

    def publish_nominal(self, nominal: NominalCommand) -> int:
        """Publishes a copy of `nominal`, like `publish_state`; returns its seq."""
        self._nominal_seq += 1
        return self._publish(NominalCommand.from_buffer_copy(nominal), self._nominal_seq,
                             self._nominal_pub, self._nominal_notifier)

    @staticmethod
    def _publish(sample, seq, publisher, notifier) -> int:
        sample.seq = seq
        sample.contract_version = CONTRACT_VERSION
        if sample.stamp_ns == 0:
            sample.stamp_ns = monotonic_ns()
        publisher.send_copy(sample)
        notifier.notify()  # without it the daemon answers only on its fallback tick
        return seq

    def filter(self, state: VehicleState, nominal: NominalCommand, timeout_s: float = None) -> FilteredCommand:
        """One round trip: the filtered command answering `nominal`, or `DaemonUnavailable`."""
        timeout_s = self.deadline_s if timeout_s is None else timeout_s
        self.publish_state(state)
        wanted = self.publish_nominal(nominal)
        start = time.monotonic()
        while True:
            found = self._drain(wanted)
            if found is not None:
                return found
            waited = time.monotonic() - start
            if waited >= timeout_s:
                raise DaemonUnavailable(waited)
            if waited < self.spin_s:
                continue  # hybrid: poll a little before sleeping
            self._waitset.wait_and_process_with_timeout(
                iox2.Duration.from_secs_f64(timeout_s - waited)
            )
            # Consume the wake-ups (data and peer events alike) without blocking.
            self._listener.try_wait()

    def _drain(self, wanted: int):
        found = None
        while True:
            sample = self._filtered_sub.receive()
            if sample is None:
                return found
            # Copy out and release at once: held samples exhaust the borrow limit.
            cmd = FilteredCommand.from_buffer_copy(
                ctypes.cast(sample.payload_ptr, ctypes.POINTER(FilteredCommand)).contents
            )
            sample.delete()
            if cmd.nominal_seq == wanted:
                found = cmd

    def close(self):
        """Releases every port (also done when the object is collected)."""
        for port in (
            "_guard",
            "_waitset",
            "_listener",
            "_filtered_sub",
            "_nominal_notifier",
            "_state_notifier",
            "_nominal_pub",
            "_state_pub",
        ):
            obj = self.__dict__.pop(port, None)
            if obj is not None and hasattr(obj, "delete"):
                obj.delete()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
