"""Every row of the bridge's table (`leash-mavlink table`, which README.md holds), tested with
pymavlink: this test plays the application and an ArduCopter in GUIDED, with a real
filter-daemon behind the bridge.

- a message or command the table passes reaches the autopilot byte for byte;
- one it refuses never reaches it, and the application is told why: a `STATUSTEXT` naming it
  and the table's reason, and for a command a `COMMAND_ACK` `DENIED`;
- one it checks passes with safe content and is refused with unsafe content;
- one it filters comes out as the filtered acceleration: a push out of the sphere, braked.

pymavlink 2.4's common dialect lacks some of the messages the bridge's dialect has; those rows
are listed here and covered by `tests/bridge.rs`, which sends every message of the dialect.
"""

import math
import os
import subprocess
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from mavtest import binary  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from test_bridge import ACC_ONLY, ARDUCOPTER_GUIDED, POS_ONLY, rig  # noqa: E402,F401

M = mavutil.mavlink
APP_ID = 255
# Messages of the bridge's dialect that pymavlink 2.4 cannot build.
NOT_IN_PYMAVLINK = {
    "LINK_NODE_STATUS", "COMMAND_CANCEL", "ESC_INFO", "ESC_STATUS", "PROTOCOL_VERSION",
    "CELLULAR_STATUS", "CELLULAR_CONFIG", "FIGURE_EIGHT_EXECUTION_STATUS", "FUEL_STATUS",
    "BATTERY_INFO", "TIME_ESTIMATE_TO_TARGET", "COMPONENT_INFORMATION",
    "COMPONENT_INFORMATION_BASIC", "COMPONENT_METADATA", "PLAY_TUNE_V2", "SUPPORTED_TUNES",
    "EVENT", "CURRENT_EVENT_SEQUENCE", "REQUEST_EVENT", "RESPONSE_EVENT_ERROR",
    "ILLUMINATOR_STATUS",
}
# For each checked command: parameters it passes with, and ones it is refused with
# (COMMAND_LONG param1..param7). The ArduCopter here reads a takeoff's altitude above home.
CHECKS = {
    "MAV_CMD_NAV_LOITER_UNLIM": ([0] * 7, [0, 0, 0, 0, 47.4, 8.5, 0]),
    "MAV_CMD_NAV_LAND": ([0] * 7, [0, 0, 0, 0, 47.4, 8.5, 0]),
    "MAV_CMD_NAV_TAKEOFF": ([0, 0, 0, 0, 0, 0, 3.0], [0, 0, 0, 0, 0, 0, 60.0]),
    "MAV_CMD_DO_SET_MODE": ([1, ARDUCOPTER_GUIDED, 0, 0, 0, 0, 0], [1, 3, 0, 0, 0, 0, 0]),
    "MAV_CMD_DO_PAUSE_CONTINUE": ([0] * 7, [1, 0, 0, 0, 0, 0, 0]),
    "MAV_CMD_COMPONENT_ARM_DISARM": ([1, 0, 0, 0, 0, 0, 0], [0, 21196, 0, 0, 0, 0, 0]),
    "MAV_CMD_SET_MESSAGE_INTERVAL": ([33, 1e5, 0, 0, 0, 0, 0], [32, 1e6, 0, 0, 0, 0, 0]),
}


def table():
    """The table's message rows (id, name, class, why) and command rows (name, class, why)."""
    out = subprocess.run([binary("leash-mavlink"), "table"], capture_output=True, text=True,
                         check=True).stdout
    messages, commands = [], []
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[1].startswith("`"):
            messages.append((int(cells[0]), cells[1].strip("`"), cells[2], cells[3]))
        elif len(cells) == 3 and cells[0].startswith("`MAV_CMD"):
            commands.append((cells[0].strip("`"), cells[1], cells[2]))
    return messages, commands


def default_message(name):
    """The message with every field zero (empty strings, zero arrays), addressed to the
    autopilot (1, 1) where it has a target; None where pymavlink cannot build it."""
    cls = getattr(M, f"MAVLink_{name.lower()}_message", None)
    if cls is None:
        return None
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    fields = {}
    for f, kind in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths.get(f, 0)
        fields[f] = b"" if kind == "char" else ([0] * n if n else 0)
    # An enum field holds its enum's first value (0 is not one of every enum's, and a frame
    # with a value outside its enum does not parse: the bridge drops it as malformed).
    for f, enum in getattr(cls, "fieldenums_by_name", {}).items():
        if not lengths.get(f, 0):
            entries = M.enums.get(enum, {})
            valid = [k for k, e in entries.items() if not e.name.endswith("ENUM_END")]
            fields[f] = min(valid) if valid and 0 not in valid else 0
    for f in ("target_system", "target_component", "target"):
        if f in fields:
            fields[f] = 1
    return cls(**fields)


class Link:
    """The rig, with what each side has received kept for the checks."""

    def __init__(self, rig):
        self.r = rig

    def send(self, msg):
        buf = msg.pack(self.r.app.mav)
        self.r.app.write(buf)
        return buf

    def collect(self, within):
        """(at the autopilot: from the application, at the application: from the bridge)."""
        at_ap = [m for m in self.r.drain(self.r.ap, within) if m.get_srcSystem() == APP_ID]
        at_app = [m for m in self.r.drain(self.r.app, 0.05) if m.get_srcComponent() == 191]
        return at_ap, at_app


def refusal_text(name, why):
    # STATUSTEXT holds 50 characters.
    return f"leash: {name} refused: {why}"[:50]


@pytest.fixture
def link(rig, tmp_path):
    # The rig's daemon configuration (the shipped filter: L_max 13 m) is the bridge's too, for
    # the sphere a takeoff must stay inside.
    r = rig("--max-command-hz", "1000", "--max-setpoint-hz", "1000", "--outer-max-jerk-mps3",
            "1e6", "--daemon-config", str(tmp_path / "daemon.toml"))
    r.heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ARDUCOPTER_GUIDED)
    time.sleep(0.2)
    r.drain(r.ap, 0.1)
    r.drain(r.app, 0.1)
    return Link(r)


def test_every_message_row(link):
    messages, _ = table()
    assert len(messages) > 200
    built = [(i, n, c, w, default_message(n)) for i, n, c, w in messages]
    lacking = {n for _, n, _, _, m in built if m is None}
    assert lacking == NOT_IN_PYMAVLINK, lacking ^ NOT_IN_PYMAVLINK
    sent = {}
    for _, name, kind, why, msg in built:
        if msg is None or kind not in ("passes", "refused"):
            continue
        sent[name] = (kind, why, link.send(msg))
        time.sleep(0.003)
    at_ap, at_app = link.collect(1.0)
    arrived = {m.get_type(): m.get_msgbuf() for m in at_ap}
    told = [m.text for m in at_app if m.get_type() == "STATUSTEXT"]
    wrong = []
    for name, (kind, why, buf) in sent.items():
        if kind == "passes" and arrived.get(name) != bytes(buf):
            wrong.append(f"{name} passes, yet it did not arrive byte for byte")
        if kind == "refused" and name in arrived:
            wrong.append(f"{name} refused, yet it reached the autopilot")
        if kind == "refused" and refusal_text(name, why) not in told:
            wrong.append(f"{name} refused without '{refusal_text(name, why)}'")
    assert not wrong, "\n".join(wrong)
    counts = {k: sum(v[0] == k for v in sent.values()) for k in ("passes", "refused")}
    assert counts["refused"] > 150 and counts["passes"] > 30, counts


def test_every_command_row_and_every_other_command(link):
    _, commands = table()
    assert len(commands) > 50
    known = {name for name, _, _ in commands}
    # A command the table does not name: refused as every other command is.
    # (Of the common dialect: a command id the bridge's dialect does not know does not parse.)
    other = next(n for n in ("MAV_CMD_DO_PARACHUTE", "MAV_CMD_DO_SET_ACTUATOR",
                             "MAV_CMD_NAV_VTOL_TAKEOFF") if n not in known)
    rows = commands + [(other, "refused", "not in Leash's table")]
    cases = []  # (name, params, expect: "pass" or the reason refused)
    for name, kind, why in rows:
        if kind == "passes":
            cases.append((name, [0] * 7, "pass"))
        elif kind == "refused":
            cases.append((name, [0] * 7, why))
        elif kind == "checked":
            assert name in CHECKS, f"{name} is checked: give this test a safe and an unsafe case"
            ok, bad = CHECKS[name]
            cases += [(name, ok, "pass"), (name, bad, None)]
    # A takeoff within --max-takeoff-m (5 m) from 11 m out, whose top leaves the sphere.
    cases.append(("MAV_CMD_NAV_TAKEOFF", [0, 0, 0, 0, 0, 0, 4.9, (11.0, 0.0, -2.0)],
                  "above the tether's sphere"))
    for name, params, expect in cases:
        command = getattr(M, name)
        # The autopilot's state: at home on the ground, or where the case puts it.
        where = params[7] if len(params) > 7 else (0.0, 0.0, 0.0)
        link.r.state(where, (0.0, 0.0, 0.0))
        time.sleep(0.005)
        link.r.app.mav.command_long_send(1, 1, command, 0, *params[:7])
        at_ap, at_app = link.collect(0.08)
        forwarded = [m for m in at_ap if m.get_type() == "COMMAND_LONG" and m.command == command]
        acks = [m.result for m in at_app if m.get_type() == "COMMAND_ACK" and m.command == command]
        told = [m.text for m in at_app if m.get_type() == "STATUSTEXT"]
        if expect == "pass":
            assert forwarded and not acks, f"{name} {params} passes: {acks} {told}"
        else:
            assert not forwarded, f"{name} {params} refused, yet it reached the autopilot"
            assert acks == [M.MAV_RESULT_DENIED], f"{name} {params}: {acks}"
            short = name.removeprefix("MAV_CMD_")
            assert any(t.startswith(f"leash: {short} refused"[:50]) for t in told), told
            if expect:
                assert refusal_text(short, expect) in told, (name, told)
    # The same verdicts through COMMAND_INT, for what passes and what is refused.
    for name, params, expect in cases:
        if name in CHECKS or len(params) > 7:
            continue
        command = getattr(M, name)
        link.r.app.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 0,
                                        0, 0, 0, 0, 0, 0, 0)
        at_ap, at_app = link.collect(0.08)
        forwarded = [m for m in at_ap if m.get_type() == "COMMAND_INT" and m.command == command]
        acks = [m.result for m in at_app if m.get_type() == "COMMAND_ACK" and m.command == command]
        assert bool(forwarded) == (expect == "pass"), f"COMMAND_INT {name}: {acks}"
        assert acks == ([] if expect == "pass" else [M.MAV_RESULT_DENIED]), name


def test_set_mode_is_checked(link):
    for custom, passes in ((ARDUCOPTER_GUIDED, True), (3, False)):  # GUIDED; AUTO, a mission
        link.r.app.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
        at_ap, at_app = link.collect(0.15)
        forwarded = [m for m in at_ap if m.get_type() == "SET_MODE"]
        told = [m.text for m in at_app if m.get_type() == "STATUSTEXT"]
        assert bool(forwarded) == passes, (custom, told)
        if not passes:
            assert any(t.startswith("leash: SET_MODE refused") for t in told), told


def outward_brake(link, send):
    """The vehicle 11 m north and 2 m up, moving out at 1 m/s; `send` the application's push:
    the setpoint that reaches the autopilot."""
    link.r.state((11.0, 0.0, -2.0), (1.0, 0.0, 0.0))
    time.sleep(0.01)
    send()
    return link.r.forwarded(0.3)


def test_the_filtered_rows_come_out_braked(link):
    r = link.r
    # SET_POSITION_TARGET_LOCAL_NED, 4 m/s² outward.
    sp = outward_brake(link, lambda: r.setpoint(ACC_ONLY, a=(4.0, 0.0, 0.0)))
    assert sp is not None and sp.afx < 0.0, sp
    # SET_POSITION_TARGET_GLOBAL_INT 40 m north (about the origin the autopilot reports).
    lat0, lon0 = 473977418, 85455938
    r.ap.mav.gps_global_origin_send(lat0, lon0, 500_000)
    time.sleep(0.05)
    north = round(math.degrees(40.0 / 6_371_000.0) * 1e7)
    sp = outward_brake(link, lambda: r.app.mav.set_position_target_global_int_send(
        0, 1, 1, M.MAV_FRAME_GLOBAL_INT, POS_ONLY, lat0 + north, lon0, 502.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    assert sp is not None and sp.afx < 0.0, sp
    # DO_REPOSITION 40 m north, then a guided "fly to here" (MISSION_ITEM_INT, current 2):
    # each accepted in GUIDED, flown (not forwarded) at the next state, braked.
    goto = (
        (lambda: r.app.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION,
                                            0, 0, -1, 0, 0, 0, lat0 + north, lon0, 502.0),
         "COMMAND_ACK", "result", M.MAV_RESULT_ACCEPTED, "COMMAND_INT"),
        (lambda: r.app.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL,
                                                 M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                                 lat0 + north, lon0, 502.0),
         "MISSION_ACK", "type", M.MAV_MISSION_ACCEPTED, "MISSION_ITEM_INT"),
    )
    for send, ack, field, accepted, kind in goto:
        r.setpoint(ACC_ONLY)  # the application flies its own again: a go-to ends
        link.collect(0.1)
        send()
        at_ap, at_app = link.collect(0.1)
        acks = [getattr(m, field) for m in at_app if m.get_type() == ack]
        assert acks == [accepted], (kind, acks)
        assert not [m for m in at_ap if m.get_type() == kind], f"{kind} flown, not forwarded"
        sp = outward_brake(link, lambda: None)
        assert sp is not None and sp.afx < 0.0, (kind, sp)
    # Any other mission item is an upload: refused and told.
    r.app.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                    0, 0, 0, 0, lat0 + north, lon0, 502.0)
    at_ap, at_app = link.collect(0.1)
    assert not [m for m in at_ap if m.get_type() == "MISSION_ITEM_INT"]
    told = [m.text for m in at_app if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("leash: MISSION_ITEM_INT refused") for t in told), told
