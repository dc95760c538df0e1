#!/usr/bin/env python3
"""An offboard application written with pymavlink, as a companion-computer user would write it:
it streams position setpoints (with a velocity feed-forward) along a straight line that runs
out of the tether's reach, switches the vehicle to PX4 offboard mode, and flies for a while.

It knows nothing of Leash. Point it at the bridge (`--connect udpout:127.0.0.1:14650`) and the
vehicle stops inside the tether sphere; point it at the vehicle itself
(`--connect udpin:127.0.0.1:14540`) and it flies the line out.

It prints one JSON line: what it saw of the flight (largest distance from the winch in the
vehicle's own LOCAL_POSITION_NED, the STATUSTEXTs, whether offboard was accepted).
"""

import argparse
import json
import math
import sys
import time

from pymavlink import mavutil

PX4_MAIN_OFFBOARD = 6


def vec(text):
    parts = [float(x) for x in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("three comma-separated numbers: N,E,D")
    return parts


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="udpout:127.0.0.1:14650", help="pymavlink connection string")
    ap.add_argument("--direction", type=vec, default=[1.0, 0.3, 0.0], help="line direction, NED")
    ap.add_argument("--speed", type=float, default=2.0, help="speed along the line, m/s")
    ap.add_argument("--duration", type=float, default=20.0, help="offboard flight time, s")
    ap.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz")
    ap.add_argument("--winch-ned", type=vec, default=[0.0, 0.0, 0.0], help="the winch, local NED")
    args = ap.parse_args()

    m = mavutil.mavlink_connection(args.connect, source_system=255, source_component=190)
    norm = math.sqrt(sum(d * d for d in args.direction))
    direction = [d / norm for d in args.direction]
    w = args.winch_ned

    def gcs_heartbeat():
        m.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    # Introduce ourselves until the vehicle answers (a bridge learns where we are from this).
    deadline = time.monotonic() + 15.0
    hb = None
    while hb is None:
        if time.monotonic() > deadline:
            sys.exit("no heartbeat from the vehicle")
        gcs_heartbeat()
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        # Only an autopilot's heartbeat names the vehicle: a bridge in between (leash-mavlink)
        # introduces itself too, as an onboard controller with no autopilot.
        if hb is not None and (
            hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID
            or hb.type in (mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        ):
            hb = None
    target = (hb.get_srcSystem(), hb.get_srcComponent())

    start = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5.0)
    if start is None:
        sys.exit("no LOCAL_POSITION_NED from the vehicle")
    origin = [start.x, start.y, start.z]

    mask = (
        mavutil.mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | mavutil.mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | mavutil.mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | mavutil.mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    )
    t0 = time.monotonic()

    def setpoint(t):
        p = [origin[i] + direction[i] * args.speed * t for i in range(3)]
        v = [direction[i] * args.speed for i in range(3)]
        m.mav.set_position_target_local_ned_send(
            int((time.monotonic() - t0) * 1e3) & 0xFFFFFFFF,
            target[0],
            target[1],
            mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            p[0], p[1], p[2],
            v[0], v[1], v[2],
            0.0, 0.0, 0.0,
            0.0, 0.0,
        )

    seen = {"max_radius_m": 0.0, "statustexts": [], "offboard_ack": None, "positions": 0}

    def absorb():
        while True:
            msg = m.recv_match(blocking=False)
            if msg is None:
                return
            kind = msg.get_type()
            if kind == "LOCAL_POSITION_NED":
                r = math.sqrt((msg.x - w[0]) ** 2 + (msg.y - w[1]) ** 2 + (msg.z - w[2]) ** 2)
                seen["max_radius_m"] = max(seen["max_radius_m"], r)
                seen["positions"] += 1
            elif kind == "STATUSTEXT":
                seen["statustexts"].append(msg.text)
            elif kind == "COMMAND_ACK" and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                seen["offboard_ack"] = msg.result

    # PX4 takes offboard only while setpoints stream: stream first, hold the start point.
    period = 1.0 / args.rate
    for _ in range(int(args.rate // 2)):
        setpoint(0.0)
        absorb()
        time.sleep(period)
    m.mav.command_long_send(
        target[0], target[1], mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
        mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0,
    )
    t0 = time.monotonic()
    next_tick, next_hb = t0, t0
    while (now := time.monotonic()) - t0 < args.duration:
        if now >= next_hb:
            gcs_heartbeat()
            next_hb += 1.0
        setpoint(now - t0)
        absorb()
        next_tick += period
        time.sleep(max(0.0, next_tick - time.monotonic()))
    absorb()
    print(json.dumps(seen))
    if seen["offboard_ack"] != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        sys.exit(f"offboard not accepted: {seen['offboard_ack']}")


if __name__ == "__main__":
    main()
