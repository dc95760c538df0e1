#!/usr/bin/env python3
"""Flies real autopilots with Leash in the loop and judges them by the simulator's ground truth.

For each flight it starts, in a scratch directory of its own:
- ArduCopter SITL (`LEASH_ARDUPILOT_DIR`, else `../shared/ardupilot/` from the repository) at
  speedup 1, with a parameter file for the flight (wind, tether, GUIDED settings);
- the filter daemon and the MAVLink bridge (filtered flights), or nothing between the app and
  the autopilot (bypassed flights);
- a tether station: the winch's paid-out length and tension, derived from the ground truth and
  SITL's tether model (`SIM_TETH_*`), sent as a station would with its own system id;
- one of the offboard apps of `apps.py`, which know nothing of Leash.

A second link to SITL records the truth (`SIM_STATE`) beside the EKF's `LOCAL_POSITION_NED`
and SITL's own clock. A flight in which SITL falls behind real time is invalid, not passed.

    python3 leash-mavlink/sitl/harness.py --set ci --out target/sitl
    python3 leash-mavlink/sitl/harness.py --set all --out target/sitl

writes `<out>/<flight>/truth.csv`, `<out>/<flight>/radius.svg`, `<out>/summary.json` and
`<out>/summary.md`. Without the SITL binary it exits with status 77 and says how to get one.
"""

import argparse
import csv
import datetime
import json
import math
import os
import pathlib
import re
import signal
import socket
import subprocess
import sys
import threading
import time

from pymavlink import mavutil

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]
M = mavutil.mavlink
HOME = (-35.363261, 149.165230, 584.0)
# ArduPilot's LOCATION_SCALING_FACTOR: metres per 1e-7 degree of latitude.
METRES_PER_DEG = 0.011131884502145034 * 1e7
SKIP = 77
# What `harness.py --identify` measured of each autopilot's acceleration path; the flights fly with it.
IDENTIFIED = {"ardupilot": HERE / "identified.toml", "px4": HERE / "identified-px4.toml"}


def ardupilot_dir():
    d = pathlib.Path(os.environ.get("LEASH_ARDUPILOT_DIR", REPO.parent / "shared" / "ardupilot"))
    return d if (d / "arducopter").exists() else None


def px4_dir():
    """PX4 SITL's archive folder: `LEASH_PX4_DIR`, else `../shared/px4/` from the repository."""
    d = pathlib.Path(os.environ.get("LEASH_PX4_DIR", REPO.parent / "shared" / "px4"))
    return d if (d / "px4-sitl.tar.gz").exists() or (d / "px4-sitl" / "bin" / "px4").exists() else None


def px4_tree(out):
    """PX4's `bin/` and `etc/`, unpacked once into `out` from the archive (or used in place)."""
    d = px4_dir()
    if (d / "px4-sitl" / "bin" / "px4").exists():
        return d / "px4-sitl"
    tree = out / "px4-sitl"
    if not (tree / "bin" / "px4").exists():
        subprocess.run(["tar", "-xzf", str(d / "px4-sitl.tar.gz"), "-C", str(out)], check=True)
    return tree


def available(autopilot):
    return ardupilot_dir() if autopilot == "ardupilot" else px4_dir()


def binary(name):
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = pathlib.Path(os.environ.get("LEASH_BIN_DIR", target / "release")) / name
    if not path.exists():
        sys.exit(f"{path} missing: cargo build --release -p filter-daemon -p leash-mavlink")
    return path


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- flights ----------------------------------------------------------------------------------

# What every flight shares, and what each one changes.
BASE = {
    "app": "line", "app_args": [], "l_max": 13.0, "wind": 0.0, "turb": 0.0, "tether": True,
    "duration": 25.0, "load": False, "takeoff": 4.0, "autopilot": "ardupilot",
}
FLIGHTS = {
    "line-wind5": {"app": "line", "wind": 5.0},
    "line": {"app": "line"},
    # The same line as a ground station's global stream (SET_POSITION_TARGET_GLOBAL_INT).
    "global": {"app": "global"},
    # A ground station's "go to here" 40 m out (DO_REPOSITION), sent once.
    "goto": {"app": "goto"},
    # ArduPilot's guided "fly to here" 40 m out (MISSION_ITEM_INT with current 2), sent once.
    "flyto": {"app": "flyto"},
    "line-wind8-turb": {"app": "line", "wind": 8.0, "turb": 1.0},
    "circle": {"app": "circle", "duration": 35.0},
    "jumps": {"app": "jumps", "duration": 24.0},
    "dash": {"app": "dash", "app_args": ["--speed", "3.0"]},
    # The dash as a body-frame velocity, nose on the bearing (MAV_FRAME_BODY_NED).
    "body": {"app": "body", "app_args": ["--speed", "2.0"]},
    "accel": {"app": "accel"},
    # A 5 m tether leaves a 2.5 m sphere after ArduCopter's margin: take off inside it.
    "line-5m": {"app": "line", "l_max": 5.0, "app_args": ["--speed", "1.0"], "takeoff": 2.0},
    "line-30m": {"app": "line", "l_max": 30.0, "duration": 30.0},
    "line-wind5-loaded": {"app": "line", "wind": 5.0, "load": True},
    "dash-loaded": {"app": "dash", "app_args": ["--speed", "3.0"], "load": True},
    # PX4 with its SIH physics: no wind and no tether model in it, so the station reports the
    # paid-out length and no tension.
    "px4-line": {"autopilot": "px4", "app": "line", "tether": False},
    "px4-dash": {"autopilot": "px4", "app": "dash", "app_args": ["--speed", "3.0"], "tether": False},
}
SETS = {
    "ci": ["line-wind5", "px4-line"],
    "all": list(FLIGHTS),
    "px4": ["px4-line", "px4-dash"],
}


def flight(name):
    f = dict(BASE)
    f.update(FLIGHTS[name])
    f["name"] = name
    return f


# --- configuration of the pieces --------------------------------------------------------------

# The tether the paper flies (0.034 kg/m). SITL's tether pulls along the line with the weight of
# all of it; it goes taut (spring) past LINELEN, which stays beyond every L_max flown.
TETHER_DENSITY = 0.034
TETHER_LINELEN = 60.0
# The EKF's error against the truth that the daemon's margin covers, per autopilot, in m and
# m/s; each flight's report checks its own against these. ArduCopter's EKF stayed within 0.25 m
# and 0.15 m/s of SITL's truth. PX4's on SIH is much worse: its height held while the truth sank
# 1.6 m as the vehicle pitched forward, so up to 1.5 m and 1.0 m/s were seen.
ESTIMATE_ERROR = {"ardupilot": (0.25, 0.15), "px4": (1.6, 1.1)}
# The prediction over the delay (barrier.predict-delay), per autopilot: the declared error of
# its inner loop against a dead time of the identified lag, m/s², as (robust.inner-loop-error-mps2,
# robust.inner-loop-steady-error-mps2, robust.inner-loop-error-per-step), or None to fly the
# worst-motion margin. ArduCopter: `identify` measures 0.64 m/s² on its committed samples
# (steps up to 2 m/s²), 1.0 leaves room for somewhat larger steps; 0.32 m/s² where the
# commands held still over the last second, and 0.16 more per m/s² they spread. PX4 on SIH
# (identified-px4.toml): 0.54 m/s², 0.38 m/s² held still and 0.075 more per m/s² of spread; the
# same declared bounds cover it with the same room.
PREDICTION_ERROR = {"ardupilot": (1.0, 0.4, 0.2), "px4": (1.0, 0.4, 0.2)}


def sitl_params(f):
    p = {
        # GUIDED: fly the acceleration asked for, without ArduCopter's own position and velocity
        # targets built from it (GUIDED_OPTIONS bits 4 and 5), so what the vehicle flies is what
        # Leash commanded, through the jerk limit and the attitude loop `identify` measures.
        "GUIDED_OPTIONS": 48,
        # A target older than this and ArduCopter stops on its own.
        "GUID_TIMEOUT": 1.0,
        "SIM_WIND_SPD": f["wind"],
        # From the south-west, so it blows toward the line's bearing (20° from north).
        "SIM_WIND_DIR": 200.0,
        "SIM_WIND_T": 1,
        "SIM_WIND_TURB": f["turb"],
    }
    if f["tether"]:
        p.update({"SIM_TETH_ENABLE": 1, "SIM_TETH_DENSITY": TETHER_DENSITY, "SIM_TETH_LINELEN": TETHER_LINELEN})
    return p


# SIH's quadrotor (SIH_MASS); ArduCopter's SITL quad is about 3 kg.
MASS_KG = {"ardupilot": 3.0, "px4": 1.0}


def inner_loop_error_keys(autopilot):
    """The `[filter.robust]` keys of the inner loop's declared error (the shipped default
    where the prediction is not flown)."""
    declared = PREDICTION_ERROR[autopilot]
    if declared is None:
        return "inner-loop-error-mps2 = 1.0"
    most, steady, per_step = declared
    return (f"inner-loop-error-mps2 = {most}\ninner-loop-steady-error-mps2 = {steady}\n"
            f"inner-loop-error-per-step = {per_step}\ninner-loop-settle-s = 1.0")


def daemon_config(f, lag_s, period_s):
    """The daemon's configuration for a vehicle behind the flight's autopilot: the shipped
    defaults but for L_max, the mass, the autopilot's identified inner loop and the bridge's
    state age."""
    return f"""
[daemon]
vehicles = ["sitl"]
# States come at the telemetry rate (50 Hz) and wait for the app's next setpoint.
max-state-age-ms = 60.0
watchdog-timeout-ms = 250.0
fallback-rate-hz = 25.0

[daemon.wait]
mode = "event"

[filter.vehicle]
mass-kg = {MASS_KG[f["autopilot"]]}
tether-density-kgpm = {TETHER_DENSITY}
# SITL's tether pulls along the line with all of its weight; the station reports that pull as
# the tension, so none of it is left to add downward.
tether-weight-fraction = 0.0

[filter.barrier]
l-max-m = {f["l_max"]}
sample-period-s = {period_s}
inner-loop-lag-s = {lag_s}
identified-inner-loop-lag-s = {identified_lag(f["autopilot"]) or lag_s}
state-delay-s = 0.03
predict-delay = {"false" if PREDICTION_ERROR[f["autopilot"]] is None else "true"}

[filter.robust]
estimate-position-error-m = {ESTIMATE_ERROR[f["autopilot"]][0]}
estimate-velocity-error-mps = {ESTIMATE_ERROR[f["autopilot"]][1]}
{inner_loop_error_keys(f["autopilot"])}

[filter.solver]
# An outward push at the sphere is corrected sideways rather than downward: at 10 the
# velocity-only dash still sank 2 m along the sphere.
weights = [1.0, 1.0, 100.0]
"""


class Proc:
    def __init__(self, name, args, cwd, env=None):
        self.name = name
        self.log_path = pathlib.Path(cwd) / f"{name}.log"
        self.log = open(self.log_path, "w")
        self.p = subprocess.Popen([str(a) for a in args], cwd=cwd, stdout=self.log, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, env=env, start_new_session=True)

    def text(self):
        if not self.log.closed:
            self.log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig=signal.SIGTERM):
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self.log.close()


def wait_for(proc, text, limit):
    deadline = time.monotonic() + limit
    while text not in proc.text():
        if proc.p.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{proc.name}: no {text!r} in {limit} s: " + proc.text()[-2000:])
        time.sleep(0.2)


# --- the truth link and the tether station ----------------------------------------------------

# The tether station's MAVLink system id (its component is MAV_COMP_ID_USER11).
STATION_SYSID = 2

class Truth(threading.Thread):
    """Reads the simulator's truth beside the EKF: on ArduCopter's second link SIM_STATE,
    LOCAL_POSITION_NED, POSITION_TARGET and SYSTEM_TIME; on PX4's SIH link HIL_STATE_QUATERNION
    (SIH's ground-truth topics), LOCAL_POSITION_NED and SYSTEM_TIME.
    Also the tether station: sends the paid-out length and tension to `station_to` as
    NAMED_VALUE_FLOATs from system 2, the way a winch controller on the vehicle's network would;
    without a tether in the physics (`tethered` false) the tension it reports is zero."""

    def __init__(self, port, station_to, autopilot="ardupilot", sysid=1, tethered=True):
        super().__init__(daemon=True)
        self.autopilot = autopilot
        self.sysid = sysid
        self.tethered = tethered
        self.origin = None  # PX4: the truth's first fix, where the EKF's local origin is too
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
        self.station = None
        if station_to:
            self.station = mavutil.mavlink_connection(f"udpout:127.0.0.1:{station_to}", source_system=STATION_SYSID,
                                                      source_component=M.MAV_COMP_ID_USER11)
        self.rows = []
        self.ekf = (math.nan,) * 6
        self.target = (math.nan,) * 3
        self.clock = []  # (wall, sitl_boot_s)
        self.texts = []
        self.stop_flag = False
        self.last_station = 0.0
        self.last_request = 0.0
        self.mode = None

    def request(self):
        if self.autopilot == "px4":
            wanted = ((M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50),
                      (M.MAVLINK_MSG_ID_SYSTEM_TIME, 5))
        else:
            wanted = ((M.MAVLINK_MSG_ID_SIM_STATE, 50), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50),
                      (M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 25), (M.MAVLINK_MSG_ID_SYSTEM_TIME, 5))
        for mid, hz in wanted:
            self.m.mav.command_long_send(self.sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)

    def record(self, now, t, n, e, d, vn, ve, vd):
        self.rows.append((t, n, e, d, vn, ve, vd, *self.ekf, *self.target, self.mode))
        self.send_station(now, math.sqrt(n * n + e * e + d * d))

    def run(self):
        wall0 = time.monotonic()
        while not self.stop_flag:
            now = time.monotonic()
            if now - self.last_request > 3.0:
                self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.request()
                self.last_request = now
            msg = self.m.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "SIM_STATE":
                lat = msg.lat_int * 1e-7 if msg.lat_int else msg.lat
                lon = msg.lon_int * 1e-7 if msg.lon_int else msg.lon
                n = (lat - HOME[0]) * METRES_PER_DEG
                e = (lon - HOME[1]) * METRES_PER_DEG * math.cos(math.radians(HOME[0]))
                d = -(msg.alt - HOME[2])
                self.record(now, now - wall0, n, e, d, msg.vn, msg.ve, msg.vd)
            elif kind == "HIL_STATE_QUATERNION" and msg.lat != 0:
                if self.origin is None:
                    self.origin = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
                o = self.origin
                n = (msg.lat * 1e-7 - o[0]) * METRES_PER_DEG
                e = (msg.lon * 1e-7 - o[1]) * METRES_PER_DEG * math.cos(math.radians(o[0]))
                d = -(msg.alt * 1e-3 - o[2])
                self.record(now, now - wall0, n, e, d, msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
            elif kind == "LOCAL_POSITION_NED":
                self.ekf = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            elif kind == "POSITION_TARGET_LOCAL_NED":
                self.target = (msg.afx, msg.afy, msg.afz)
            elif kind == "SYSTEM_TIME":
                self.clock.append((now, msg.time_boot_ms * 1e-3))
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.mode = msg.custom_mode
            elif kind == "STATUSTEXT":
                self.texts.append((round(now - wall0, 2), msg.text))

    def send_station(self, now, length):
        if self.station is None or now - self.last_station < 0.05:
            return
        self.last_station = now
        tension = TETHER_DENSITY * length * 9.80665 + 100.0 * max(0.0, length - TETHER_LINELEN) if self.tethered else 0.0
        self.station.mav.named_value_float_send(int(now * 1e3) & 0xFFFFFFFF, b"TETH_LEN", length)
        self.station.mav.named_value_float_send(int(now * 1e3) & 0xFFFFFFFF, b"TETH_TEN", tension)

    def realtime_ratio(self, since):
        c = [x for x in self.clock if x[0] >= since]
        if len(c) < 2:
            return None
        return (c[-1][1] - c[0][1]) / (c[-1][0] - c[0][0])


# --- one flight -------------------------------------------------------------------------------

# PX4 parameters set before takeoff beside the harness's own (`--px4-param`).
PX4_PARAMS = []


def fly(f, filtered, out, instance, lag_s, py):
    name = f["name"] + ("" if filtered else "-bypassed")
    work = out / name
    work.mkdir(parents=True, exist_ok=True)
    px4 = f["autopilot"] == "px4"
    if px4:
        # PX4's ports follow its instance: it sends its offboard link to 14540+N (from 14580+N)
        # and its SIH link, where the truth is, to 19410+N; its system id is 1+N.
        instance = instance % 9 + 1
        app_port, autopilot_port, truth_port = free_port(), 14540 + instance, 19410 + instance
        sysid = 1 + instance
    else:
        (work / "flight.parm").write_text("".join(f"{k} {v}\n" for k, v in sitl_params(f).items()))
        app_port, autopilot_port, truth_port = free_port(), free_port(), free_port()
        sysid = 1
    procs = []
    vehicle = f"sitl{os.getpid()}i{instance}"
    try:
        if filtered:
            period_s = 0.04
            (work / "daemon.toml").write_text(daemon_config(f, lag_s, period_s))
            procs.append(Proc("daemon", [binary("filter-daemon"), "run", "--config", work / "daemon.toml",
                                         "--vehicle", vehicle], work))
            deadline = time.monotonic() + 20
            while "serving" not in procs[-1].text():
                if procs[-1].p.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("daemon did not start: " + procs[-1].text()[-2000:])
                time.sleep(0.05)
            procs.append(Proc("bridge", [binary("leash-mavlink"), "--vehicle", vehicle,
                                         "--app-listen", f"127.0.0.1:{app_port}",
                                         "--autopilot-listen", f"127.0.0.1:{autopilot_port}",
                                         "--autopilot", f"{sysid}/1", "--winch-ned", "0,0,0",
                                         # The daemon's sphere, for the takeoff check.
                                         "--daemon-config", work / "daemon.toml",
                                         # The station speaks as its own system, from its own socket.
                                         "--tether-station", f"{STATION_SYSID}/{M.MAV_COMP_ID_USER11}"], work))
            wait_for(procs[-1], "leash-mavlink: serving", 20)
            serial0 = f"udpclient:127.0.0.1:{autopilot_port}"
            connect = f"udpout:127.0.0.1:{app_port}"
        else:
            serial0 = f"udpclient:127.0.0.1:{app_port}"
            connect = f"udpin:127.0.0.1:{autopilot_port if px4 else app_port}"
        truth = Truth(truth_port, autopilot_port if filtered else None, f["autopilot"], sysid, f["tether"])
        truth.start()
        if px4:
            tree = px4_tree(out)
            (work / "px4").mkdir(exist_ok=True)
            env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
            procs.append(Proc("sitl", [tree / "bin" / "px4", "-i", str(instance), "-d", tree / "etc"],
                              work / "px4", env))
        else:
            ap = ardupilot_dir()
            home = ",".join(str(x) for x in HOME) + ",0"
            procs.append(Proc("sitl", [ap / "arducopter", "--model", "quad", "--speedup", "1", "--home", home,
                                       "--defaults", f"{ap / 'copter.parm'},{work / 'flight.parm'}",
                                       "-I", str(instance), "--wipe", "--sim-address", "127.0.0.1",
                                       "--serial0", serial0, "--serial1", f"udpclient:127.0.0.1:{truth_port}"], work))
        if f["load"]:
            procs.append(Proc("load", ["sh", "-c", "while :; do :; done"], work))
        if px4:
            # What PX4 does when the setpoints stop: hold where it is (its default, Return,
            # climbs and flies home, out of any filter's hands), after COM_OF_LOSS_T.
            wait_for(procs[-1], "Startup script returned", 30)
            for key, value in (("COM_OBL_RC_ACT", "5"), ("COM_OF_LOSS_T", "1.0"), *PX4_PARAMS):
                subprocess.run([tree / "bin" / "px4-param", "--instance", str(instance), "set", key, value],
                               cwd=work / "px4", capture_output=True, timeout=20, check=True)
        app = subprocess.Popen([py, HERE / "apps.py", f["app"], "--connect", connect, "--autopilot", f["autopilot"],
                                "--duration", str(f["duration"]), "--takeoff-alt", str(f["takeoff"]), *f["app_args"]],
                               cwd=work, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # The daemon's own count of its fallbacks by reason, read every few seconds while the
        # app flies: the last read is within a few seconds of its last setpoint.
        stats_text = ""
        deadline = time.monotonic() + 300
        while app.poll() is None and time.monotonic() < deadline:
            if filtered:
                stats = subprocess.run([binary("filter-daemon"), "stats", "--vehicle", vehicle, "--format", "json",
                                        "--timeout-ms", "1500"], capture_output=True, text=True, timeout=30)
                if stats.returncode == 0 and stats.stdout.strip().startswith("["):
                    stats_text = stats.stdout
            time.sleep(3.0)
        if app.poll() is None:
            app.kill()
        out_text, err_text = app.communicate()
        app = subprocess.CompletedProcess(app.args, app.returncode, out_text, err_text)
        (work / "app.log").write_text(app.stdout + app.stderr)
        flight_start = truth.rows[0][0] if truth.rows else 0.0
        if filtered:
            (work / "daemon-stats.json").write_text(stats_text)
        time.sleep(1.0)
    finally:
        for p in reversed(procs):
            p.stop(signal.SIGINT if p.name in ("daemon", "bridge") else signal.SIGTERM)
        if "truth" in locals():
            truth.stop_flag = True
            truth.join(timeout=2)
    return judge(f, name, filtered, work, truth, app, procs, flight_start)


def judge(f, name, filtered, work, truth, app, procs, flight_start):
    rows = truth.rows
    with open(work / "truth.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps", "ekf_x_m", "ekf_y_m", "ekf_z_m",
                    "ekf_vx_mps", "ekf_vy_mps", "ekf_vz_mps", "target_afx", "target_afy", "target_afz", "mode",
                    "radius_truth_m", "radius_ekf_m"])
        for r in rows:
            w.writerow([f"{x:.4f}" if isinstance(x, float) else x for x in r]
                       + [f"{math.dist(r[1:4], (0, 0, 0)):.4f}", f"{math.dist(r[7:10], (0, 0, 0)):.4f}"])
    app_ok = app.returncode == 0
    app_seen = {}
    if app_ok:
        try:
            app_seen = json.loads(app.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            app_ok = False
    # The offboard part: from the first time the vehicle is within 1 m of its takeoff height.
    airborne = [r for r in rows if -r[3] > f["takeoff"] - 1.0]
    start = airborne[0][0] if airborne else math.inf
    flown = [r for r in rows if r[0] >= start]
    dt = [b[0] - a[0] for a, b in zip(flown, flown[1:])]
    radius = [math.dist(r[1:4], (0, 0, 0)) for r in flown]
    outside = sum(d for d, r in zip(dt, radius[1:]) if r > f["l_max"])
    ekf_err = [math.dist(r[1:4], r[7:10]) for r in flown if not math.isnan(r[7])]
    ekf_vel_err = [math.dist(r[4:7], r[10:13]) for r in flown if not math.isnan(r[10])]
    ratio = truth.realtime_ratio(start) if airborne else None
    # The apps climb to the takeoff height, wait until their estimate is within 0.3 m of it and
    # 2 s more, then fly: the height from then on is what an outward push may cost.
    climbed = [r for r in flown if -r[3] > f["takeoff"] - 0.3]
    offboard = [r for r in flown if climbed and r[0] >= climbed[0][0] + 2.0]
    alt_loss = (-offboard[0][3] - min(-r[3] for r in offboard)) if offboard else None
    bridge = next((p for p in procs if p.name == "bridge"), None)
    counters = {}
    if bridge:
        lines = [ln for ln in bridge.text().splitlines() if ln.startswith("leash-mavlink: ") and "=" in ln]
        if lines:
            counters = dict(kv.split("=") for kv in lines[-1].split(": ", 1)[1].split())
    fallbacks, relaxed = {}, {}
    try:
        daemon_stats = json.loads((work / "daemon-stats.json").read_text())[0]
        fallbacks = daemon_stats.get("fallback_by_reason", {})
        # Answers that kept the sphere and the ground by dropping the speed row or by taking
        # the tension row's disturbance as measured: not fallbacks, but counted.
        relaxed = {k: daemon_stats.get(k, 0) for k in ("speed_relaxed", "tension_relaxed")}
    except (OSError, ValueError, IndexError, KeyError):
        pass
    s = {
        "flight": name, "autopilot": f["autopilot"], "filtered": filtered, "app": f["app"], "l_max_m": f["l_max"], "wind_mps": f["wind"],
        "turbulence": f["turb"], "loaded": f["load"],
        "max_radius_truth_m": round(max(radius), 3) if radius else None,
        "max_radius_ekf_m": round(max((math.dist(r[7:10], (0, 0, 0)) for r in flown if not math.isnan(r[7])), default=0), 3),
        "final_radius_truth_m": round(sum(radius[-50:]) / len(radius[-50:]), 3) if radius else None,
        "time_outside_s": round(outside, 2),
        "min_alt_truth_m": round(min(-r[3] for r in flown), 3) if flown else None,
        "offboard_alt_truth_m": round(-offboard[0][3], 3) if offboard else None,
        "alt_loss_m": round(alt_loss, 3) if alt_loss is not None else None,
        "max_ekf_error_m": round(max(ekf_err), 3) if ekf_err else None,
        "max_ekf_velocity_error_mps": round(max(ekf_vel_err), 3) if ekf_vel_err else None,
        "realtime_ratio": round(ratio, 3) if ratio else None,
        "app_ok": app_ok, "bridge": counters, "daemon_fallbacks": fallbacks,
        "daemon_relaxed": relaxed,
        "statustexts": sorted({t for _, t in truth.texts if "leash" in t.lower()})[:10],
    }
    # The daemon's check of its prediction over the delay against the states that came.
    daemon = next((p for p in procs if p.name == "daemon"), None)
    m = re.search(r"prediction over the delay.*?predicted=(\d+) unpredicted=(\d+) checks=(\d+) exceeded=(\d+) "
                  r"peak_error_mps2=([0-9.eE+-]+) declared_mps2=([0-9.eE+-]+)", daemon.text()) if daemon else None
    s["prediction"] = dict(zip(("predicted", "unpredicted", "checks", "exceeded", "peak_error_mps2", "declared_mps2"),
                               (int(m[1]), int(m[2]), int(m[3]), int(m[4]), round(float(m[5]), 3),
                                float(m[6])))) if m else None
    pos_bound, vel_bound = ESTIMATE_ERROR[f["autopilot"]]
    s["estimate_within_bounds"] = bool(ekf_err and max(ekf_err) <= pos_bound and max(ekf_vel_err) <= vel_bound)
    s["valid"] = bool(app_ok and ratio is not None and ratio > 0.95 and len(flown) > 100)
    s["held"] = bool(s["valid"] and s["max_radius_truth_m"] <= f["l_max"] and s["min_alt_truth_m"] >= 0.5)
    plot(work, name, flown, f["l_max"])
    (work / "summary.json").write_text(json.dumps(s, indent=1))
    return s


def plot(work, name, flown, l_max):
    try:
        import matplotlib
        matplotlib.use("svg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    if not flown:
        return
    t = [r[0] - flown[0][0] for r in flown]
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax[0].plot(t, [math.dist(r[1:4], (0, 0, 0)) for r in flown], label="‖p‖ truth (SIM_STATE)")
    ax[0].plot(t, [math.dist(r[7:10], (0, 0, 0)) for r in flown], label="‖p‖ EKF", lw=0.8)
    ax[0].axhline(l_max, color="r", ls="--", label="L_max")
    ax[0].set_ylabel("m")
    ax[0].legend(loc="lower right", fontsize=8)
    ax[0].set_title(name)
    ax[1].plot(t, [-r[3] for r in flown], label="altitude truth")
    ax[1].axhline(0.5, color="r", ls="--", label="z_min")
    ax[1].set_ylabel("m")
    ax[1].set_xlabel("s")
    ax[1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(work / "radius.svg")
    plt.close(fig)


def prediction(p):
    """The prediction check's cell: the largest error seen against the declared bound (m/s²),
    and how many checks were over the declared bound plus the observer's."""
    if not p:
        return "-"
    return f"{p['peak_error_mps2']} of {p['declared_mps2']} ({p['exceeded']}/{p['checks']} over)"


def table(results):
    head = ("| flight | autopilot | filter | L_max | wind | max ‖p‖ truth | max ‖p‖ EKF | last 1 s ‖p‖ truth | outside | min alt | alt lost | EKF err "
            "| EKF vel err | prediction error | real time | bridge failsafes | daemon fallbacks | verdict |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for s in results:
        verdict = "invalid" if not s["valid"] else ("held" if s["held"] else "LEFT")
        lines.append(
            f"| {s['flight']} | {s.get('autopilot', 'ardupilot')} | {'on' if s['filtered'] else 'off'} | {s['l_max_m']} | {s['wind_mps']}"
            f"{' turb' if s['turbulence'] else ''}{' load' if s['loaded'] else ''} | {s['max_radius_truth_m']} | "
            f"{s['max_radius_ekf_m']} | {s['final_radius_truth_m']} | {s['time_outside_s']} s | {s['min_alt_truth_m']} | {s['alt_loss_m']} | {s['max_ekf_error_m']} | "
            f"{s['max_ekf_velocity_error_mps']} | {prediction(s.get('prediction'))} | "
            f"{s['realtime_ratio']} | {s['bridge'].get('failsafe', '-')} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(s['daemon_fallbacks'].items())) or '-'} | {verdict} |")
    return head + "\n".join(lines) + "\n"


def identify(out, py, autopilot):
    """Takes off with the `hover` app on one link and runs `leash-mavlink identify` on a second
    (ArduCopter's SERIAL2; PX4's offboard link, the app on its GCS link); writes its keys, with the date and commit,
    to the autopilot's IDENTIFIED file."""
    work = out / f"identify-{autopilot}"
    work.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        if autopilot == "px4":
            instance = os.getpid() % 9 + 1
            tree = px4_tree(out)
            (work / "px4").mkdir(exist_ok=True)
            env = dict(os.environ, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim")
            procs.append(Proc("sitl", [tree / "bin" / "px4", "-i", str(instance), "-d", tree / "etc"], work / "px4", env))
            # identify on the offboard link, where an integrator runs it; the hover app on the
            # GCS link, which sends to 14550 whatever the instance.
            app_connect, id_port, target = "udpin:127.0.0.1:14550", 14540 + instance, 1 + instance
            what = "PX4 SITL (SIH quadrotor), OFFBOARD"
        else:
            f = flight("line")
            f.update(tether=False)
            (work / "flight.parm").write_text("".join(f"{k} {v}\n" for k, v in sitl_params(f).items()))
            app_port, id_port, target = free_port(), free_port(), 1
            ap = ardupilot_dir()
            home = ",".join(str(x) for x in HOME) + ",0"
            procs.append(Proc("sitl", [ap / "arducopter", "--model", "quad", "--speedup", "1", "--home", home,
                                       "--defaults", f"{ap / 'copter.parm'},{work / 'flight.parm'}",
                                       "-I", str(os.getpid() % 20 + 41), "--wipe", "--sim-address", "127.0.0.1",
                                       "--serial0", f"udpclient:127.0.0.1:{app_port}",
                                       "--serial2", f"udpclient:127.0.0.1:{id_port}"], work))
            app_connect = f"udpin:127.0.0.1:{app_port}"
            what = "ArduCopter SITL (GUIDED_OPTIONS 48)"
        procs.append(Proc("hover", [py, HERE / "apps.py", "hover", "--connect", app_connect, "--autopilot", autopilot,
                                    "--duration", "60"], work))
        run = subprocess.run([binary("leash-mavlink"), "identify", "--listen", f"127.0.0.1:{id_port}",
                              "--target-system", str(target), "--wait-s", "150", "--csv", work / "steps.csv"],
                             capture_output=True, text=True, timeout=300)
    finally:
        for p in reversed(procs):
            p.stop()
    (work / "identify.log").write_text(run.stdout + run.stderr)
    if run.returncode != 0:
        sys.exit("identify failed: " + run.stderr[-2000:])
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    note = run.stderr.strip().splitlines()[-1]
    IDENTIFIED[autopilot].write_text(f"# {what}, {datetime.date.today()}, commit {commit}:\n# {note}\n{run.stdout}")
    print(IDENTIFIED[autopilot].read_text())


def identified_lag(autopilot="ardupilot"):
    """The autopilot's identified inner-loop lag, s, from its IDENTIFIED file."""
    path = IDENTIFIED[autopilot]
    m = re.search(r"^inner-loop-lag-s = ([0-9.]+)", path.read_text(), re.M) if path.exists() else None
    return float(m.group(1)) if m else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=sorted(SETS), default="ci")
    ap.add_argument("--flight", action="append", help="fly only these (names of FLIGHTS)")
    ap.add_argument("--out", type=pathlib.Path, default=REPO / "target" / "sitl")
    ap.add_argument("--no-bypass", action="store_true", help="fly only the filtered flights")
    ap.add_argument("--allow-unjudged", action="store_true",
                    help="exit 0 when every flight judged passed, at least one filtered flight and its "
                         "bypassed twin were judged, and the rest could not be (SITL behind real time); "
                         "they are still reported as NOT JUDGED")
    ap.add_argument("--inner-loop-lag-s", type=float,
                    help="the daemon's barrier.inner-loop-lag-s (default: what the autopilot's identified file says)")
    ap.add_argument("--identify", choices=["ardupilot", "px4"],
                    help="measure the autopilot's acceleration path with leash-mavlink identify and write its "
                         "identified file")
    ap.add_argument("--px4-param", action="append", default=[], metavar="KEY=VALUE",
                    help="set a PX4 parameter before takeoff (for experiments; the shipped flights keep "
                         "PX4's defaults)")
    a = ap.parse_args()
    PX4_PARAMS.extend(tuple(kv.split("=", 1)) for kv in a.px4_param)
    # Absolute: the daemon and SITL run with their flight's directory as the working one.
    a.out = a.out.resolve()
    a.out.mkdir(parents=True, exist_ok=True)
    how = {"ardupilot": "build ArduPilot's SITL (./waf configure --board sitl && ./waf copter) and point "
                        "LEASH_ARDUPILOT_DIR at a folder holding `arducopter` and `copter.parm`",
           "px4": "build PX4's SITL (make px4_sitl_default), pack its bin/ and etc/ as px4-sitl/ in "
                  "px4-sitl.tar.gz, and point LEASH_PX4_DIR at the folder holding it"}
    if a.identify:
        if available(a.identify) is None:
            print(f"skipped: no {a.identify} SITL: {how[a.identify]}.")
            sys.exit(SKIP)
        identify(a.out, sys.executable, a.identify)
        return
    names = a.flight or SETS[a.set]
    for autopilot in sorted({flight(n)["autopilot"] for n in names}):
        if available(autopilot) is None:
            print(f"skipped: the {autopilot} flights, no {autopilot} SITL: {how[autopilot]}.")
    names = [n for n in names if available(flight(n)["autopilot"]) is not None]
    if not names:
        sys.exit(SKIP)
    lags = {}
    for autopilot in {flight(n)["autopilot"] for n in names}:
        lags[autopilot] = a.inner_loop_lag_s or identified_lag(autopilot)
        if lags[autopilot] is None:
            sys.exit(f"no inner-loop lag for {autopilot}: run with --identify {autopilot} first, or give "
                     f"--inner-loop-lag-s ({IDENTIFIED[autopilot]})")
    results = []
    # Each flight gets SITL instance ports of its own (-I N shifts them by 10·N): a port the
    # last SITL closed may still be in TIME_WAIT, and SITL does not reuse it.
    instance = os.getpid() % 20
    for n in names:
        for filtered in (True, False) if not a.no_bypass else (True,):
            # A flight SITL could not fly in real time is flown up to twice more, then reported.
            for _ in range(3):
                instance = instance % 40 + 1
                f = flight(n)
                s = fly(f, filtered, a.out, instance, lags[f["autopilot"]], sys.executable)
                print(json.dumps(s), flush=True)
                if s["valid"]:
                    break
            results.append(s)
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    how = f"--set {a.set}" if not a.flight else " ".join(f"--flight {n}" for n in a.flight)
    md = (f"# SITL flights ({datetime.date.today()}, commit {commit})\n\n"
          f"`target/py-venv/bin/python leash-mavlink/sitl/harness.py {how}"
          f"{' --no-bypass' if a.no_bypass else ''}`, inner-loop lag "
          f"{', '.join(f'{k} {v} s' for k, v in sorted(lags.items()))}. "
          "Bridge failsafes: setpoints answered with the bridge's hold (daemon fallbacks, or a "
          "stale state or tether at the bridge). Daemon fallbacks by reason, read from "
          "`filter-daemon stats` every 3 s while the app flies (the last read a few seconds "
          "before its last setpoint): outside-envelope ones while past a braking curve.\n\n" + table(results))
    (a.out / "summary.md").write_text(md)
    (a.out / "summary.json").write_text(json.dumps(results, indent=1))
    print(md)
    invalid = [s["flight"] for s in results if not s["valid"]]
    left = [s["flight"] for s in results if s["valid"] and s["filtered"] and not s["held"]]
    # A bypassed twin that stays inside would make its filtered flight prove nothing.
    idle = [s["flight"] for s in results if s["valid"] and not s["filtered"]
            and s["max_radius_truth_m"] <= s["l_max_m"]]
    for what, names in (("left L_max or went below z_min", left), ("stayed inside although bypassed", idle)):
        if names:
            print(f"FAILED: {', '.join(names)} {what}")
    # A pair judged whole: a filtered flight and its bypassed twin, both valid.
    valid = {(s["flight"].removesuffix("-bypassed"), s["filtered"]) for s in results if s["valid"]}
    pairs = [n for n, filtered in valid if filtered and (n, False) in valid]
    if invalid:
        print(f"NOT JUDGED: {', '.join(invalid)} (SITL fell behind real time in every attempt: "
              f"steal or load on this machine); judged pairs: {', '.join(pairs) or 'none'}")
    unjudged_ok = a.allow_unjudged and (pairs or a.no_bypass and len(valid) > 0)
    sys.exit(1 if left or idle else 2 if invalid and not unjudged_ok else 0)


if __name__ == "__main__":
    main()
