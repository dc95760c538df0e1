#!/usr/bin/env python3
"""Offboard applications written with pymavlink, as a companion-computer user would write them
for ArduCopter's GUIDED mode (or PX4's OFFBOARD). They know nothing of Leash: point one at the
vehicle and it flies its pattern; point it at the bridge and Leash filters what it asks for.

Each app sets the mode, arms, takes off to `--takeoff-alt`, then streams its setpoints for
`--duration` seconds, and prints one JSON line of what it saw (acks, STATUSTEXTs).

Apps (the first argument):
- `line`: position plus velocity setpoints along a line that runs out at `--speed`;
- `circle`: position plus velocity setpoints around a circle of `--radius` about the start;
- `jumps`: an operator's position targets, each jumping `--step` metres further out;
- `dash`: velocity only, outward at `--speed`;
- `body`: a dash as a body-frame velocity (`MAV_FRAME_BODY_NED`): forward at `--speed`, the
  heading left as it is;
- `accel`: acceleration only, outward at `--accel` then a brake the app computes itself from
  its own velocity (it never sees the tether);
- `global`: the line of `line`, as `SET_POSITION_TARGET_GLOBAL_INT` (latitude, longitude and
  altitude above home, from the vehicle's `GLOBAL_POSITION_INT` at the start), as a ground
  station's "fly to here" stream would send it;
- `goto`: one `DO_REPOSITION` (`COMMAND_INT`, relative altitude) to a point `--reach` metres
  out along the bearing, as a ground station's "go to here" click sends it, then nothing but
  heartbeats;
- `flyto`: the same click as ArduPilot's guided "fly to here": one `MISSION_ITEM_INT` with
  `current` 2 (a waypoint flown at once in GUIDED, not stored), then nothing but heartbeats;
- `hover`: no setpoints at all, the autopilot holds where it took off (for `identify`; on PX4
  it streams a zero-velocity hold until PX4 is in OFFBOARD, where `identify`'s stream takes over).
"""

import argparse
import json
import math
import sys
import time

from pymavlink import mavutil

ARDUPILOT_GUIDED = 4
PX4_MAIN_OFFBOARD = 6
M = mavutil.mavlink
IGNORE_POS = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
IGNORE_VEL = M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
IGNORE_ACC = M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
IGNORE_YAW_RATE = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
IGNORE_YAW = M.POSITION_TARGET_TYPEMASK_YAW_IGNORE


def offset(lat0, lon0, north, east):
    """The latitude and longitude `north` and `east` metres from (lat0, lon0), flat earth."""
    lat = lat0 + math.degrees(north / 6_371_000.0)
    lon = lon0 + math.degrees(east / (6_371_000.0 * math.cos(math.radians(lat0))))
    return lat, lon


class App:
    def __init__(self, args):
        self.args = args
        self.m = mavutil.mavlink_connection(args.connect, source_system=args.sysid, source_component=190)
        self.seen = {"statustexts": [], "acks": {}, "armed": False, "mode_ok": False, "max_alt_m": 0.0}
        self.pos = None  # last LOCAL_POSITION_NED (x, y, z, vx, vy, vz)
        self.mode = None
        self.armed = False
        self.last_hb = 0.0
        self.target = None
        self.home_amsl = None  # from GLOBAL_POSITION_INT: PX4's takeoff altitude is AMSL
        self.fix = None  # the last GLOBAL_POSITION_INT: (lat, lon) in degrees, m above home
        self.frame = M.MAV_FRAME_LOCAL_NED  # of the local setpoints

    def heartbeat(self, force=False):
        now = time.monotonic()
        if force or now - self.last_hb >= 1.0:
            self.m.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.last_hb = now

    def absorb(self, timeout=0.0):
        end = time.monotonic() + timeout
        while True:
            msg = self.m.recv_match(blocking=timeout > 0, timeout=max(0.0, end - time.monotonic()))
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "HEARTBEAT" and self.target and (msg.get_srcSystem(), msg.get_srcComponent()) == self.target:
                self.mode = msg.custom_mode
                self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "LOCAL_POSITION_NED":
                self.pos = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                self.seen["max_alt_m"] = max(self.seen["max_alt_m"], -msg.z)
            elif kind == "GLOBAL_POSITION_INT":
                self.home_amsl = (msg.alt - msg.relative_alt) * 1e-3
                self.fix = (msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3)
            elif kind == "STATUSTEXT":
                self.seen["statustexts"].append(msg.text)
            elif kind == "COMMAND_ACK":
                self.seen["acks"][str(msg.command)] = msg.result
            elif kind == "MISSION_ACK":
                self.seen["acks"]["mission"] = msg.type
            if timeout > 0 and time.monotonic() >= end:
                return

    def connect(self):
        deadline = time.monotonic() + 60.0
        while self.target is None:
            if time.monotonic() > deadline:
                sys.exit("no heartbeat from the vehicle")
            self.heartbeat(force=True)
            hb = self.m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.autopilot != M.MAV_AUTOPILOT_INVALID and hb.type != M.MAV_TYPE_ONBOARD_CONTROLLER:
                self.target = (hb.get_srcSystem(), hb.get_srcComponent())
        # The position this app shows its user, at a modest rate.
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100000)

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.target[0], self.target[1], cmd, 0, *p)

    def wait_until(self, what, done, every, action, limit):
        deadline = time.monotonic() + limit
        while not done():
            if time.monotonic() > deadline:
                sys.exit(f"{what}: not done in {limit:.0f} s; {json.dumps(self.seen)}")
            action()
            self.heartbeat()
            self.absorb(every)

    def take_off(self):
        a = self.args
        # A position estimate first: neither autopilot flies a guided takeoff without one.
        self.wait_until("position estimate", lambda: self.pos is not None, 1.0,
                        lambda: self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                             100000), 120)
        self.absorb(3.0)
        if a.autopilot == "ardupilot":
            self.wait_until("GUIDED", lambda: self.mode == ARDUPILOT_GUIDED, 1.0,
                            lambda: self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUPILOT_GUIDED),
                            120)
            self.wait_until("arm", lambda: self.armed, 2.0,
                            lambda: self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), 120)
            takeoff = str(M.MAV_CMD_NAV_TAKEOFF)

            def ask():
                if not self.armed:
                    self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, a.takeoff_alt)

            self.wait_until("takeoff accepted", lambda: self.seen["acks"].get(takeoff) == M.MAV_RESULT_ACCEPTED,
                            1.0, ask, 60)
        else:
            self.wait_until("home altitude", lambda: self.home_amsl is not None, 1.0,
                            lambda: self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                                 200000), 60)
            takeoff = str(M.MAV_CMD_NAV_TAKEOFF)

            def ask():
                # PX4 disarms an armed vehicle left on the ground: arm and take off together.
                if not self.armed:
                    self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                else:
                    self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                                 a.takeoff_alt + self.home_amsl)

            self.wait_until("takeoff accepted", lambda: self.armed and self.seen["acks"].get(takeoff) == M.MAV_RESULT_ACCEPTED,
                            1.0, ask, 120)
        self.wait_until("takeoff", lambda: self.pos is not None and -self.pos[2] > a.takeoff_alt - 0.3, 0.5,
                        lambda: None, 60)
        self.absorb(2.0)
        self.seen["armed"] = True

    def setpoint(self, mask, p=(0, 0, 0), v=(0, 0, 0), acc=(0, 0, 0), yaw=0.0):
        self.m.mav.set_position_target_local_ned_send(
            0, self.target[0], self.target[1], self.frame, mask,
            p[0], p[1], p[2], v[0], v[1], v[2], acc[0], acc[1], acc[2], yaw, 0.0)

    def global_fix(self):
        """The vehicle's `GLOBAL_POSITION_INT` (asked for until it comes)."""
        self.wait_until("global position", lambda: self.fix is not None, 1.0,
                        lambda: self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                             200000), 30)
        return self.fix

    def global_setpoint(self, mask, p=(0, 0, 0), v=(0, 0, 0), acc=(0, 0, 0), yaw=0.0):
        """The local setpoint `p` (metres from the start, NED) as a global one about the start's
        fix: latitude, longitude, altitude above home."""
        lat0, lon0, _ = self.start_fix
        north, east, down = p
        lat, lon = offset(lat0, lon0, north, east)
        self.m.mav.set_position_target_global_int_send(
            0, self.target[0], self.target[1], M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mask,
            int(round(lat * 1e7)), int(round(lon * 1e7)), -down, v[0], v[1], v[2],
            acc[0], acc[1], acc[2], yaw, 0.0)

    def fly(self, pattern):
        """Streams `pattern(t, pos)` (returns the setpoint's arguments) for the duration."""
        a = self.args
        period = 1.0 / a.rate
        if a.autopilot == "px4":
            for _ in range(int(a.rate)):
                self.setpoint(*pattern(0.0, self.pos))
                self.absorb(period)
            self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD)
        t0 = time.monotonic()
        tick = t0
        asked = t0
        send = self.global_setpoint if a.app == "global" else self.setpoint
        while (now := time.monotonic()) - t0 < a.duration:
            send(*pattern(now - t0, self.pos))
            # PX4 refuses OFFBOARD until it has seen a setpoint stream: ask again for a while.
            if (a.autopilot == "px4" and now - t0 < 5.0 and now - asked > 1.0
                    and (self.mode is None or (self.mode >> 16) & 0xFF != PX4_MAIN_OFFBOARD)):
                self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD)
                asked = now
            self.heartbeat()
            tick += period
            self.absorb(max(0.0, tick - time.monotonic()))
        if a.autopilot == "ardupilot":
            self.seen["mode_ok"] = self.mode == ARDUPILOT_GUIDED
        else:
            self.seen["mode_ok"] = self.mode is not None and (self.mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("app", choices=["line", "global", "goto", "flyto", "circle", "jumps", "dash", "body", "accel",
                                    "hover"])
    ap.add_argument("--reach", type=float, default=40.0, help="m out (goto)")
    ap.add_argument("--connect", required=True, help="pymavlink connection string")
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], default="ardupilot")
    ap.add_argument("--sysid", type=int, default=245, help="this app's MAVLink system id")
    ap.add_argument("--bearing-deg", type=float, default=20.0, help="outward direction, from north")
    ap.add_argument("--speed", type=float, default=2.0, help="m/s (line, circle, dash)")
    ap.add_argument("--radius", type=float, default=16.0, help="m (circle)")
    ap.add_argument("--step", type=float, default=6.0, help="m per jump (jumps)")
    ap.add_argument("--accel", type=float, default=1.0, help="m/s² (accel)")
    ap.add_argument("--takeoff-alt", type=float, default=4.0, help="m above home")
    ap.add_argument("--duration", type=float, default=25.0, help="s of offboard flight")
    ap.add_argument("--rate", type=float, default=25.0, help="setpoints per second")
    a = ap.parse_args()

    app = App(a)
    app.connect()
    app.take_off()
    x0, y0, z0 = app.pos[:3]
    b = math.radians(a.bearing_deg)
    d = (math.cos(b), math.sin(b))
    yaw = b

    if a.app == "hover":
        end = time.monotonic() + a.duration
        asked = 0.0
        offboard = False
        while (now := time.monotonic()) < end:
            # On PX4, into OFFBOARD over a zero-velocity hold this app streams until it is there;
            # from then on `identify`'s own setpoints keep it there.
            if a.autopilot == "px4" and not offboard:
                offboard = app.mode is not None and (app.mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
                if not offboard:
                    app.setpoint(IGNORE_POS | IGNORE_ACC | IGNORE_YAW_RATE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
                    if now - asked > 1.0:
                        app.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD)
                        asked = now
            app.heartbeat()
            app.absorb(0.1)
        print(json.dumps(app.seen))
        return
    if a.app in ("goto", "flyto"):
        lat0, lon0, height = app.global_fix()
        lat, lon = offset(lat0, lon0, d[0] * a.reach, d[1] * a.reach)
        point = (int(round(lat * 1e7)), int(round(lon * 1e7)), height)
        if a.app == "goto":
            key, accepted = str(M.MAV_CMD_DO_REPOSITION), M.MAV_RESULT_ACCEPTED

            def ask():
                app.m.mav.command_int_send(app.target[0], app.target[1], M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                           M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, 0.0, 0.0, float("nan"), *point)
        else:
            key, accepted = "mission", M.MAV_MISSION_ACCEPTED

            def ask():
                app.m.mav.mission_item_int_send(app.target[0], app.target[1], 0,
                                                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                                2, 0, 0.0, 0.0, 0.0, float("nan"), *point)

        app.wait_until("go-to accepted", lambda: app.seen["acks"].get(key) == accepted, 1.0, ask, 20)
        end = time.monotonic() + a.duration
        while time.monotonic() < end:
            app.heartbeat()
            app.absorb(0.1)
        app.seen["mode_ok"] = app.mode == ARDUPILOT_GUIDED
        print(json.dumps(app.seen))
        return
    if a.app == "global":
        app.start_fix = app.global_fix()
        x0, y0, z0 = 0.0, 0.0, -app.fix[2]  # about the start's fix, at its height
    if a.app in ("line", "global"):
        mask = IGNORE_ACC | IGNORE_YAW_RATE

        def pattern(t, _):
            s = a.speed * t
            return mask, (x0 + d[0] * s, y0 + d[1] * s, z0), (d[0] * a.speed, d[1] * a.speed, 0.0), (0, 0, 0), yaw
    elif a.app == "circle":
        mask = IGNORE_ACC | IGNORE_YAW_RATE
        # Out to the circle along the bearing, then around it at the speed.
        reach = a.radius / a.speed

        def pattern(t, _):
            if t < reach:
                s = a.speed * t
                return mask, (x0 + d[0] * s, y0 + d[1] * s, z0), (d[0] * a.speed, d[1] * a.speed, 0.0), (0, 0, 0), yaw
            th = b + a.speed * (t - reach) / a.radius
            p = (x0 + a.radius * math.cos(th), y0 + a.radius * math.sin(th), z0)
            v = (-a.speed * math.sin(th), a.speed * math.cos(th), 0.0)
            return mask, p, v, (0, 0, 0), yaw
    elif a.app == "jumps":
        mask = IGNORE_VEL | IGNORE_ACC | IGNORE_YAW_RATE

        def pattern(t, _):
            s = a.step * (1 + int(t // 6.0))
            return mask, (x0 + d[0] * s, y0 + d[1] * s, z0), (0, 0, 0), (0, 0, 0), yaw
    elif a.app == "dash":
        mask = IGNORE_POS | IGNORE_ACC | IGNORE_YAW_RATE

        def pattern(t, _):
            return mask, (0, 0, 0), (d[0] * a.speed, d[1] * a.speed, 0.0), (0, 0, 0), yaw
    elif a.app == "body":
        # Forward at the speed in the body frame, the heading left as it is (ArduCopter reads
        # a body frame's yaw as relative: a yaw in every setpoint would spin it).
        mask = IGNORE_POS | IGNORE_ACC | IGNORE_YAW | IGNORE_YAW_RATE
        app.frame = M.MAV_FRAME_BODY_NED

        def pattern(t, _):
            return mask, (0, 0, 0), (a.speed, 0.0, 0.0), (0, 0, 0), 0.0
    else:
        mask = IGNORE_POS | IGNORE_VEL | IGNORE_YAW_RATE
        # Out at the acceleration until 4 m/s, then coast; z held by the app's own damping.

        def pattern(t, pos):
            vx, vy, vz = pos[3:] if pos else (0, 0, 0)
            along = vx * d[0] + vy * d[1]
            push = a.accel if along < 4.0 else 0.0
            return mask, (0, 0, 0), (0, 0, 0), (d[0] * push, d[1] * push, -0.5 * vz), yaw

    app.fly(pattern)
    print(json.dumps(app.seen))


if __name__ == "__main__":
    main()
