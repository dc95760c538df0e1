"""The bridge's behaviour toward an autopilot, tested with pymavlink: this test plays the
offboard application and the autopilot (ArduCopter or PX4, by its HEARTBEAT), with a real
filter-daemon behind the bridge.

- mode gating: the guarantee holds only in GUIDED (ArduPilot) and OFFBOARD (PX4); in any other
  mode the application is told once, by STATUSTEXT, and the bridge counts it;
- type masks as each autopilot reads them: ArduPilot ignores a whole group when any of its
  bits is set, PX4 reads each axis; the yaw fields are kept;
- FORCE setpoints are refused with a reason and never reach the autopilot;
- the outer loop's damping: a position-only setpoint, flown by a point mass this test
  integrates from the accelerations the bridge sends, settles without oscillating;
- the failsafe hold without the daemon: PX4 gets a zero velocity at the current yaw, ArduPilot
  an acceleration closed on the fresh estimate, none from a stale one, and after
  --failsafe-hold-s the bridge falls silent so that the autopilot's own failsafe takes over.

The binaries come from the workspace's target/debug (cargo test --workspace builds them), or
from LEASH_BIN_DIR.
"""

import math
import os
import subprocess
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from mavtest import binary, bridge_counters, free_port  # noqa: E402
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink

ARDUCOPTER_GUIDED, ARDUCOPTER_LOITER = 4, 5
PX4_OFFBOARD, PX4_POSCTL = 6 << 16, 3 << 16

# Type masks (MAVLink's POSITION_TARGET_TYPEMASK).
X, Y, Z = M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_Z_IGNORE
VX, VY, VZ = M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
AX, AY, AZ = M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE, \
    M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
FORCE = M.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW, YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE, M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
POS, VEL, ACC = X | Y | Z, VX | VY | VZ, AX | AY | AZ
ACC_ONLY = POS | VEL | YAW_RATE
POS_ONLY = VEL | ACC | YAW_RATE




class Rig:
    """A filter-daemon serving one vehicle, the bridge in front of it, and this test's two
    pymavlink links: `app` (system 255) and `ap`, the autopilot (system 1)."""

    def __init__(self, tmp_path, tag, *extra):
        self.vehicle = f"pyb{tag}{os.getpid()}"
        config = tmp_path / "daemon.toml"
        # A debug build: give the solver room.
        config.write_text(f'[daemon]\nvehicles = ["{self.vehicle}"]\n'
                          '[filter.solver]\ntime-limit-us = 1000000\n')
        self.daemon_log = tmp_path / "daemon.log"
        self.daemon = subprocess.Popen([binary("filter-daemon"), "run", "--config", config],
                                       stdout=subprocess.DEVNULL, stderr=open(self.daemon_log, "w"))
        deadline = time.monotonic() + 30
        while "filter-daemon running" not in self.daemon_log.read_text():
            assert self.daemon.poll() is None, self.daemon_log.read_text()
            assert time.monotonic() < deadline, "the daemon did not start"
            time.sleep(0.05)
        app_port, ap_port = free_port(), free_port()
        self.bridge_log = tmp_path / "bridge.log"
        self.bridge = subprocess.Popen(
            [binary("leash-mavlink"), "--vehicle", self.vehicle,
             "--app-listen", f"127.0.0.1:{app_port}",
             "--autopilot-listen", f"127.0.0.1:{ap_port}", *extra],
            stdout=subprocess.DEVNULL, stderr=open(self.bridge_log, "w"))
        # Frames sent before the bridge binds are lost: wait until it says it serves.
        deadline = time.monotonic() + 30
        while "leash-mavlink: serving" not in self.bridge_log.read_text():
            assert self.bridge.poll() is None, self.bridge_log.read_text()
            assert time.monotonic() < deadline, "the bridge did not start"
            time.sleep(0.01)
        self.app = mavutil.mavlink_connection(f"udpout:127.0.0.1:{app_port}",
                                              source_system=255, source_component=190)
        self.ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap_port}",
                                             source_system=1, source_component=1)
        self.app.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.yaw = 0.0

    def close(self):
        for p in (self.bridge, self.daemon):
            if p.poll() is None:
                p.kill()
            p.wait()
        self.app.close()
        self.ap.close()

    def kill_daemon(self):
        self.daemon.kill()
        self.daemon.wait()

    def heartbeat(self, autopilot, custom_mode):
        self.ap.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, autopilot,
                                   M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode,
                                   M.MAV_STATE_ACTIVE)

    def state(self, p_ned, v_ned):
        """The autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE) and the winch's telemetry."""
        t_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.ap.mav.local_position_ned_send(t_ms, *p_ned, *v_ned)
        self.ap.mav.attitude_send(t_ms, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)
        r = math.sqrt(sum(x * x for x in p_ned))
        self.ap.mav.named_value_float_send(t_ms, b"TETH_LEN", r + 0.5)
        self.ap.mav.named_value_float_send(t_ms, b"TETH_TEN", 3.0)

    def setpoint(self, mask, p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw=0.0):
        self.app.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *p, *v, *a, yaw, 0.0)

    def drain(self, link, within):
        """Every message `link` receives within `within` s (the bridge's own heartbeats and
        stream requests included)."""
        out, end = [], time.monotonic() + within
        while time.monotonic() < end:
            m = link.recv_match(blocking=True, timeout=max(0.0, end - time.monotonic()))
            if m is not None and m.get_type() != "BAD_DATA":
                out.append(m)
        return out

    def forwarded(self, within=0.3):
        """The first setpoint the autopilot receives within `within` s, or None."""
        end = time.monotonic() + within
        while time.monotonic() < end:
            m = self.ap.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True,
                                   timeout=max(0.0, end - time.monotonic()))
            if m is not None:
                return m
        return None

    def push(self, p_ned, v_ned, mask=ACC_ONLY, **fields):
        """A fresh state, then the application's setpoint: what reaches the autopilot."""
        self.state(p_ned, v_ned)
        time.sleep(0.01)
        self.setpoint(mask, **fields)
        return self.forwarded()

    def counters(self):
        return bridge_counters(self.bridge_log)


@pytest.fixture
def rig(request, tmp_path):
    rigs = []

    def make(*extra):
        r = Rig(tmp_path, request.node.name[-12:].replace("_", ""), *extra)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def texts(messages):
    return [m.text for m in messages if m.get_type() == "STATUSTEXT"]


def is_accel(sp):
    return sp.type_mask & (POS | VEL) == POS | VEL and not sp.type_mask & ACC


def test_the_guarantee_is_gated_by_mode_and_said_once(rig):
    r = rig("--outer-max-jerk-mps3", "1e6")
    # PX4 in POSCTL: filtered still, but the application is told once that the guarantee is off.
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_POSCTL)
    own = r.drain(r.ap, 0.5)
    assert any(m.get_type() == "HEARTBEAT" and m.type == M.MAV_TYPE_ONBOARD_CONTROLLER
               for m in own), "the bridge's own heartbeat, as an onboard controller"
    asked = {m.param1: m.param2 for m in own if m.get_type() == "COMMAND_LONG"
             and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert asked.get(32) == 20_000 and asked.get(30) == 20_000, asked  # 50 Hz
    r.drain(r.app, 0.1)
    for _ in range(3):
        assert r.push((-5.0, 0.0, -2.0), (0.0, 0.0, 0.0), a=(1.0, 0.0, 0.0)) is not None
    told = texts(r.drain(r.app, 0.3))
    assert sum("guarantee off" in t for t in told) == 1, told
    # OFFBOARD: nothing more is said.
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)
    time.sleep(0.05)
    for _ in range(3):
        assert r.push((-5.0, 0.0, -2.0), (0.0, 0.0, 0.0), a=(1.0, 0.0, 0.0)) is not None
    assert not any("guarantee off" in t for t in texts(r.drain(r.app, 0.3)))
    # ArduCopter in LOITER: a new mode, said once again; GUIDED: silent.
    r.heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_LOITER)
    time.sleep(0.05)
    for _ in range(2):
        r.push((-5.0, 0.0, -2.0), (0.0, 0.0, 0.0), a=(1.0, 0.0, 0.0))
    told = texts(r.drain(r.app, 0.3))
    assert sum("guarantee off" in t for t in told) == 1, told
    r.heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_GUIDED)
    time.sleep(0.05)
    r.push((-5.0, 0.0, -2.0), (0.0, 0.0, 0.0), a=(1.0, 0.0, 0.0))
    assert not any("guarantee off" in t for t in texts(r.drain(r.app, 0.3)))
    c = r.counters()
    assert c["unguarded_mode"] == 5, c


def test_masks_as_each_autopilot_reads_them_and_the_yaw_is_kept(rig):
    r = rig("--outer-max-jerk-mps3", "1e6")
    here, target = (5.0, 0.0, -2.0), dict(p=(5.0, 6.0, -2.0))
    x_ignored = POS_ONLY | X
    # PX4 reads each axis: with only x ignored, the y position 6 m east is flown.
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)
    time.sleep(0.05)
    sp = r.push(here, (0, 0, 0), mask=x_ignored, **target)
    assert is_accel(sp) and sp.afy > 1.0, sp
    # ArduPilot ignores the whole position group when any of its bits is set.
    r.heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_GUIDED)
    time.sleep(0.05)
    sp = r.push(here, (0, 0, 0), mask=x_ignored, **target)
    assert is_accel(sp) and abs(sp.afy) < 0.05, sp
    sp = r.push(here, (0, 0, 0), mask=POS_ONLY, **target)
    assert is_accel(sp) and sp.afy > 1.0, sp
    # The yaw is the application's: its value and its ignore bits pass through.
    sp = r.push(here, (0, 0, 0), mask=ACC_ONLY, a=(0.5, 0.0, 0.0), yaw=1.25)
    assert sp.type_mask & (YAW | YAW_RATE) == YAW_RATE and sp.yaw == pytest.approx(1.25), sp
    sp = r.push(here, (0, 0, 0), mask=ACC_ONLY | YAW, a=(0.5, 0.0, 0.0), yaw=1.25)
    assert sp.type_mask & (YAW | YAW_RATE) == YAW | YAW_RATE, sp
    # An acceleration that pushes out of the sphere at 12.9 m of 13 m does not pass as sent.
    sp = r.push((12.9, 0.0, -2.0), (1.0, 0.0, 0.0), a=(3.0, 0.0, 0.0))
    assert sp is not None and sp.afx < 0.0, sp


def test_force_setpoints_are_refused_with_a_reason(rig):
    r = rig()
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)
    time.sleep(0.05)
    r.drain(r.app, 0.1)
    assert r.push((5.0, 0.0, -2.0), (0, 0, 0), mask=ACC_ONLY | FORCE, a=(1.0, 0.0, 0.0)) is None
    assert any("FORCE" in t for t in texts(r.drain(r.app, 0.5)))
    # The same setpoint without FORCE is filtered: it was the flag that was refused.
    assert r.push((5.0, 0.0, -2.0), (0, 0, 0), mask=ACC_ONLY, a=(1.0, 0.0, 0.0)) is not None
    c = r.counters()
    assert c["refused"] == 1 and c["filtered"] == 1, c


def test_a_position_setpoint_is_flown_damped(rig):
    """A point mass at rest 2 m up flies the bridge's accelerations toward a position 4 m
    north: the outer loop (kp = 1, kv = 2) brings it there without oscillating. Position-only
    through an undamped loop would swing it to 8 m and back."""
    r = rig()
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)
    time.sleep(0.05)
    p, v = [0.0, 0.0, -2.0], [0.0, 0.0, 0.0]
    a = [0.0, 0.0, 0.0]
    track, missed = [], 0
    start = last = time.monotonic()
    while time.monotonic() - start < 14.0:
        now = time.monotonic()
        dt = now - last
        last = now
        for i in range(3):  # the acceleration last received acts over the interval
            p[i] += v[i] * dt + 0.5 * a[i] * dt * dt
            v[i] += a[i] * dt
        r.state(p, v)
        r.setpoint(POS_ONLY, p=(4.0, 0.0, -2.0))
        sp = r.forwarded(0.1)
        if sp is None or not is_accel(sp):
            missed += 1
        else:
            a = [sp.afx, sp.afy, sp.afz]
        track.append((now - start, p[0], v[0], p[2]))
        time.sleep(max(0.0, 0.02 - (time.monotonic() - now)))
    assert missed <= 0.02 * len(track), f"{missed} of {len(track)} setpoints unanswered"
    peak = max(x for _, x, _, _ in track)
    assert peak < 4.0 + 0.15 * 4.0, f"overshoot to {peak:.2f} m of 4"
    t_end, x_end, v_end, z_end = track[-1]
    assert abs(x_end - 4.0) < 0.15 and abs(v_end) < 0.1, track[-1]
    assert abs(z_end + 2.0) < 0.1, track[-1]
    # Past the first approach it stays near: a damped loop does not come back out.
    late = [x for t, x, _, _ in track if t > 9.0]
    assert max(late) - min(late) < 0.4, (min(late), max(late))


def test_px4_failsafe_holds_zero_velocity_at_the_yaw_then_falls_silent(rig):
    r = rig("--failsafe-hold-s", "0.4")
    r.heartbeat(M.MAV_AUTOPILOT_PX4, PX4_OFFBOARD)
    r.yaw = 0.7
    time.sleep(0.05)
    assert is_accel(r.push((5.0, 0.0, -2.0), (1.0, 0.0, 0.0), a=(1.0, 0.0, 0.0)))
    r.kill_daemon()
    holds, start, last_hold = 0, time.monotonic(), None
    while time.monotonic() - start < 1.5:
        sp = r.push((5.0, 0.0, -2.0), (1.0, 0.0, 0.0), a=(1.0, 0.0, 0.0))
        if sp is not None:
            # A velocity the autopilot closes its own loop on: zero, at the current yaw.
            assert sp.type_mask & (POS | ACC) == POS | ACC and not sp.type_mask & (VEL | YAW), sp
            assert (sp.vx, sp.vy, sp.vz) == (0.0, 0.0, 0.0), sp
            assert sp.yaw == pytest.approx(0.7, abs=1e-4), sp
            holds += 1
            last_hold = time.monotonic() - start
    assert holds >= 3, holds
    assert last_hold < 0.4 + 0.3, f"held until {last_hold:.2f} s, then the autopilot's failsafe"
    told = texts(r.drain(r.app, 0.2))
    c = r.counters()
    assert c["failsafe"] == holds and c["silent"] >= 3, c
    assert any("filter unavailable" in t for t in told), told


def test_ardupilot_failsafe_closes_on_the_fresh_estimate_and_never_on_a_stale_one(rig):
    r = rig("--failsafe-hold-s", "5")
    r.heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_GUIDED)
    time.sleep(0.05)
    assert is_accel(r.push((5.0, 0.0, -2.0), (0.0, 0.0, 0.0), a=(1.0, 0.0, 0.0)))
    r.kill_daemon()
    # ArduCopter (GUIDED_OPTIONS 48) does not close a velocity setpoint, so the hold is an
    # acceleration against the estimated velocity: twice the speed, twice the brake.
    slow = r.push((5.0, 0.0, -2.0), (0.5, 0.0, 0.0), a=(1.0, 0.0, 0.0))
    fast = r.push((5.0, 0.0, -2.0), (1.0, 0.0, 0.0), a=(1.0, 0.0, 0.0))
    for sp in (slow, fast):
        assert sp is not None and is_accel(sp), sp
    assert slow.afx < -0.1 and fast.afx == pytest.approx(2.0 * slow.afx, rel=0.05), (slow, fast)
    assert abs(fast.afy) < 1e-3 and abs(fast.afz) < 1e-3, fast
    # With no state for longer than --max-state-age-ms (100): nothing, not an acceleration
    # from a velocity that old.
    silent = r.counters()["silent"]
    time.sleep(0.15)
    r.setpoint(ACC_ONLY, a=(1.0, 0.0, 0.0))
    assert r.forwarded() is None
    assert r.counters()["silent"] == silent + 1
