"""The pymavlink offboard flight (examples/offboard_line.py) against `plant-sim mavlink`, the
simulated vehicle speaking MAVLink as PX4 SITL would:

- through `leash-mavlink` and a real filter-daemon, the line that runs out of the tether's reach
  ends inside L_max, and the vehicle stays above the ground barrier (z_min, 0.5 m) while it
  flies Leash's setpoints;
- bypassed (the script talks to the vehicle directly), the same flight leaves L_max;
- a ground station's PARAM_REQUEST_LIST reaches the vehicle through the bridge and every
  PARAM_VALUE comes back.

The binaries come from the workspace's target/debug (cargo test --workspace builds them), or
from LEASH_BIN_DIR. Each run's logs and summaries are in pytest's tmp_path.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from mavtest import binary, bridge_counters, free_port

HERE = pathlib.Path(__file__).resolve().parent
SCENARIO = HERE.parent / "sitl" / "offboard.toml"
SCRIPT = HERE.parent / "examples" / "offboard_line.py"
L_MAX_M = 13.0
# The daemon's ground barrier (barrier.ground-z-min-m, its default).
Z_MIN_M = 0.5
FLIGHT_S = 15.0




class Vehicle:
    """`plant-sim mavlink` on its own ports, optionally with its filter-daemon."""

    def __init__(self, tmp_path, vehicle=None):
        self.listen, self.remote = free_port(), free_port()
        self.summary = tmp_path / "vehicle.json"
        args = [
            binary("plant-sim"), "mavlink", "--scenario", SCENARIO,
            "--listen", f"127.0.0.1:{self.listen}", "--remote", f"127.0.0.1:{self.remote}",
            "--duration-s", "120", "--summary", self.summary,
        ]
        if vehicle:
            args += ["--spawn-daemon", "--vehicle", vehicle, "--out", tmp_path / "daemon",
                     "--daemon", binary("filter-daemon")]
        self.log = open(tmp_path / "vehicle.log", "w")
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=self.log)
        # It prints its banner once the daemon (if any) serves and the socket is bound.
        deadline = time.monotonic() + 30
        while "behind MAVLink" not in (tmp_path / "vehicle.log").read_text():
            assert self.proc.poll() is None, (tmp_path / "vehicle.log").read_text()
            assert time.monotonic() < deadline, "plant-sim mavlink did not start"
            time.sleep(0.05)

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        assert self.proc.wait(timeout=30) == 0
        self.log.close()
        return json.loads(self.summary.read_text())

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


class Bridge:
    def __init__(self, tmp_path, vehicle, autopilot_port):
        self.app = free_port()
        self.log_path = tmp_path / "bridge.log"
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [binary("leash-mavlink"), "--vehicle", vehicle,
             "--app-listen", f"127.0.0.1:{self.app}",
             "--autopilot-listen", f"127.0.0.1:{autopilot_port}"],
            stderr=self.log,
        )
        # Frames sent before the bridge binds are lost: wait until it says it serves.
        deadline = time.monotonic() + 30
        while "leash-mavlink: serving" not in self.log_path.read_text():
            assert self.proc.poll() is None, self.log_path.read_text()
            assert time.monotonic() < deadline, "the bridge did not start"
            time.sleep(0.01)

    def counters(self):
        return bridge_counters(self.log_path)

    def kill(self):
        self.proc.kill()
        self.proc.wait()
        self.log.close()


def fly(connect):
    out = subprocess.run(
        [sys.executable, SCRIPT, "--connect", connect, "--duration", str(FLIGHT_S)],
        capture_output=True, text=True, timeout=FLIGHT_S + 60,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_through_the_bridge_the_line_ends_inside_l_max(tmp_path):
    name = f"pymav{os.getpid()}"
    vehicle = Vehicle(tmp_path, vehicle=name)
    bridge = Bridge(tmp_path, name, vehicle.remote)
    try:
        seen = fly(f"udpout:127.0.0.1:{bridge.app}")
        counters = bridge.counters()
        truth = vehicle.stop()
    finally:
        bridge.kill()
        vehicle.kill()
    # The vehicle flew Leash's acceleration setpoints in offboard for the whole flight.
    assert truth["offboard_s"] >= FLIGHT_S - 1.0, truth
    assert truth["accel_setpoints"] >= 0.8 * 50 * FLIGHT_S, truth
    assert truth["position_setpoints"] == 0, truth
    assert int(counters["filtered"]) >= truth["accel_setpoints"], counters
    assert int(counters["failsafe"]) == 0, counters
    # Ground truth: never beyond L_max, never below the ground barrier, while it flew them.
    assert truth["offboard_violation_steps"] == 0, truth
    assert truth["offboard_max_radius_m"] < L_MAX_M, truth
    assert truth["offboard_min_altitude_m"] > Z_MIN_M, truth
    # What the application saw agrees, and it was not stopped far short (the line ran to 30 m).
    assert 0.85 * L_MAX_M < seen["max_radius_m"] < L_MAX_M, seen


def test_bypassed_the_same_flight_leaves_l_max(tmp_path):
    vehicle = Vehicle(tmp_path)
    try:
        seen = fly(f"udpin:127.0.0.1:{vehicle.remote}")
        truth = vehicle.stop()
    finally:
        vehicle.kill()
    assert truth["position_setpoints"] >= 0.8 * 50 * FLIGHT_S, truth
    assert truth["offboard_max_radius_m"] > L_MAX_M + 5.0, truth
    assert truth["offboard_violation_steps"] > 0, truth
    assert seen["max_radius_m"] > L_MAX_M + 5.0, seen


def test_a_param_request_list_passes_through_the_bridge(tmp_path):
    from pymavlink import mavutil

    vehicle = Vehicle(tmp_path)
    bridge = Bridge(tmp_path, f"pymavp{os.getpid()}", vehicle.remote)
    try:
        m = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{bridge.app}", source_system=255, source_component=190
        )
        # The bridge's own heartbeat (an onboard controller, no autopilot) may come first; the
        # vehicle's is the one from an autopilot.
        hb = None
        deadline = time.monotonic() + 10
        while hb is None and time.monotonic() < deadline:
            m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                 0, 0, 0)
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                hb = None
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        m.mav.param_request_list_send(1, 1)
        values = {}
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if p is not None:
                values[p.param_id] = (p.param_value, p.param_count)
                if len(values) == p.param_count:
                    break
        counters = bridge.counters()
        truth = vehicle.stop()
    finally:
        bridge.kill()
        vehicle.kill()
    assert "COM_OF_LOSS_T" in values, values
    assert len(values) == next(iter(values.values()))[1], values
    assert truth["param_values_sent"] == len(values), truth
    assert int(counters["to_autopilot"]) >= 2, counters
