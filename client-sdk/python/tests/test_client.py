"""The Python client against the real daemon: round trips, every kind of bad input with its
reason, daemon loss and restart. The daemon runs the vendored (patched) iceoryx2 and this
process the stock PyPI wheel, so every test here is also an interoperability test."""

import math
import time

import iceoryx2
import pytest

from leash import (
    Client,
    CommandStatus,
    DaemonUnavailable,
    FallbackReason,
    NominalCommand,
    VehicleState,
    WriterTaken,
    monotonic_ns,
)


def hover(**fields) -> VehicleState:
    s = VehicleState(tether_length_m=5.5, **fields)
    s.position_m[2] = 5.0
    return s


def test_the_peer_is_the_stock_wheel():
    assert iceoryx2.__file__.endswith("site-packages/iceoryx2/__init__.py")


def test_round_trip_passthrough_and_modified(client):
    cmd = client.filter(hover(), NominalCommand())
    assert cmd.status == CommandStatus.PASSTHROUGH
    assert cmd.nominal_seq == 1 and cmd.state_seq == 1
    # 0.8 m inside the enforced sphere, drifting outward, asked to speed up outward: modified.
    # The vehicle cannot jump 12 m between two ticks: a state that does, tens of µs after the
    # last, reads to the disturbance observer as an acceleration of thousands of m/s² (flagged
    # beyond the bounds, answered with the maximum brake). A pause longer than the observer's
    # gap limit (0.1 s) starts it afresh, as after a restarted estimator.
    time.sleep(0.15)
    s = VehicleState(tether_length_m=12.5)
    s.position_m[0], s.position_m[2] = 12.0, 2.0
    s.velocity_mps[0] = 1.0
    n = NominalCommand()
    n.accel_mps2[0] = 4.0
    cmd = client.filter(s, n)
    assert cmd.status == CommandStatus.MODIFIED, cmd.reason_name()
    assert cmd.accel_mps2[0] < 0.0
    time.sleep(0.15)  # and back to the hover point: another jump
    for _ in range(200):
        cmd = client.filter(hover(), NominalCommand())
        assert cmd.status == CommandStatus.PASSTHROUGH
    assert cmd.nominal_seq == 202


def _nan_position():
    s = hover()
    s.position_m[0] = math.nan
    return s


def _far_away():
    s = hover()
    s.position_m[0] = 1e7
    return s


def _negative_tether():
    s = hover()
    s.tether_length_m = -1.0
    return s


def _stale():
    return hover(stamp_ns=monotonic_ns() - 5_000_000_000)


def _nan_nominal():
    n = NominalCommand()
    n.accel_mps2[1] = math.inf
    return n


def _huge_nominal():
    n = NominalCommand()
    n.accel_mps2[0] = 1e6
    return n


@pytest.mark.parametrize(
    "state, nominal, reason",
    [
        (_nan_position, NominalCommand, FallbackReason.NON_FINITE_STATE),
        (_far_away, NominalCommand, FallbackReason.STATE_OUT_OF_ENVELOPE),
        (_negative_tether, NominalCommand, FallbackReason.NEGATIVE_TETHER_LENGTH),
        (_stale, NominalCommand, FallbackReason.STALE_STATE),
        (hover, _nan_nominal, FallbackReason.NON_FINITE_NOMINAL),
        (hover, _huge_nominal, FallbackReason.NOMINAL_OUT_OF_RANGE),
    ],
    ids=lambda x: getattr(x, "__name__", str(x)),
)
def test_bad_input_gives_a_fallback_with_its_reason(client, state, nominal, reason):
    cmd = client.filter(state(), nominal())
    assert cmd.status == CommandStatus.FALLBACK, cmd.reason_name()
    assert cmd.reason == reason, cmd.reason_name()
    assert all(math.isfinite(a) for a in cmd.accel_mps2)
    # And the daemon keeps serving.
    assert client.filter(hover(), NominalCommand()).status == CommandStatus.PASSTHROUGH


def test_a_wrong_contract_version_is_answered_with_its_reason(client, vehicle):
    # Publish as a foreign peer would, bypassing the client's version fix-up.
    bad = hover(seq=1000, stamp_ns=monotonic_ns())
    bad.contract_version = 1
    client._state_seq = 1000
    client._state_pub.send_copy(bad)
    client._state_notifier.notify()
    seq = client.publish_nominal(NominalCommand())
    deadline = time.monotonic() + 1.0
    cmd = None
    while time.monotonic() < deadline and cmd is None:
        cmd = client._drain(seq)
    assert cmd is not None
    assert cmd.reason == FallbackReason.CONTRACT_MISMATCH, cmd.reason_name()
    # A good state afterwards is served normally again.
    assert client.filter(hover(), NominalCommand()).status == CommandStatus.PASSTHROUGH


def test_a_second_writer_is_refused(client, vehicle):
    with pytest.raises(WriterTaken):
        Client(vehicle)


def test_daemon_loss_is_reported_within_the_deadline_and_a_restart_is_served(daemon, vehicle):
    with Client(vehicle, deadline_s=0.05) as c:
        assert c.wait_connected(20.0)
        assert c.filter(hover(), NominalCommand()).status == CommandStatus.PASSTHROUGH
        daemon.kill_hard()
        start = time.monotonic()
        with pytest.raises(DaemonUnavailable) as lost:
            c.filter(hover(), NominalCommand())
        took = time.monotonic() - start
        assert lost.value.waited_s >= 0.05
        assert took < 0.05 + 0.03, f"DaemonUnavailable after {took * 1e3:.1f} ms"
        daemon.start()
        deadline = time.monotonic() + 20.0
        while True:
            try:
                cmd = c.filter(hover(), NominalCommand())
                break
            except DaemonUnavailable:
                assert time.monotonic() < deadline, "the restarted daemon never answered"
        assert cmd.status == CommandStatus.PASSTHROUGH


def test_no_daemon_at_all_is_daemon_unavailable(vehicle):
    with Client(vehicle + "-none", deadline_s=0.01) as c:
        with pytest.raises(DaemonUnavailable):
            c.filter(hover(), NominalCommand())


def test_the_event_wait_and_the_hybrid_spin_both_answer(daemon, vehicle):
    # spin_s = 0 sleeps on the event at once (the Rust WaitMode::Event); the default polls for
    # 50 µs first. Both get every answer; a spin longer than the deadline is refused.
    for spin_s in (0.0, 50e-6):
        with Client(vehicle, deadline_s=0.05, spin_s=spin_s) as c:
            assert c.wait_connected(10.0)
            passed = 0
            for _ in range(50):
                cmd = c.filter(hover(), NominalCommand())
                # Every call is answered: with the passthrough, or, on a host too busy to
                # deliver the state within the daemon's state-age limit (20 ms), with its
                # defined reaction to that, the stale-state brake (a CI run had one).
                assert (
                    cmd.status == CommandStatus.PASSTHROUGH
                    or cmd.reason_name() == "stale-state"
                ), (spin_s, cmd.reason_name())
                passed += cmd.status == CommandStatus.PASSTHROUGH
            assert passed > 0, spin_s
    with pytest.raises(ValueError):
        Client(vehicle, deadline_s=0.01, spin_s=0.02)
