"""ctypes mirrors of the Leash wire contract (leash-contract/src/contract.rs), field for field.

Same type names as the Rust structs; `type_name()` gives the pinned iceoryx2 type names, so a
Python peer and the daemon open the same services. `tests/test_layout.py` pins every size and
offset against the Rust layout.
"""

import ctypes
import enum

CONTRACT_VERSION = 2
MAX_CONSTRAINT_BITS = 64


class state_flags:  # noqa: N801 - mirrors the Rust module name
    ACCEL_VALID = 1 << 0
    TETHER_RATE_VALID = 1 << 1
    KNOWN = ACCEL_VALID | TETHER_RATE_VALID


class command_flags:  # noqa: N801
    BOUND_EXCEEDED = 1 << 0
    OBSERVER_TRANSIENT = 1 << 1
    PERIOD_WIDENED = 1 << 2
    MAX_BRAKE = 1 << 3
    SPEED_RELAXED = 1 << 4
    TENSION_RELAXED = 1 << 5
    SLACK_DROPPED = 1 << 6


class CommandStatus(enum.IntEnum):
    PASSTHROUGH = 0
    MODIFIED = 1
    FALLBACK = 2


class FallbackReason(enum.IntEnum):
    NONE = 0
    NON_FINITE_STATE = 1
    STATE_OUT_OF_ENVELOPE = 2
    NEGATIVE_TETHER_LENGTH = 3
    NON_FINITE_NOMINAL = 4
    NOMINAL_OUT_OF_RANGE = 5
    STALE_STATE = 6
    INFEASIBLE = 7
    SOLVER_FAILURE = 8
    WATCHDOG = 9
    CONTRACT_MISMATCH = 10
    OUT_OF_ORDER = 11
    OUTSIDE_ENVELOPE = 12
    DRUM_RATE_MISSING = 13


class DaemonState(enum.IntEnum):
    RUNNING = 0
    STOPPING = 1


_vec3 = ctypes.c_double * 3


class VehicleState(ctypes.Structure):
    """The autopilot's estimate: inertial frame, z up, the winch at the origin (m, m/s, rad)."""

    _fields_ = [
        ("contract_version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("position_m", _vec3),
        ("velocity_mps", _vec3),
        ("attitude_rad", _vec3),
        ("body_rates_radps", _vec3),
        ("tether_length_m", ctypes.c_double),
        ("tether_tension_n", ctypes.c_double),
        ("accel_mps2", _vec3),
        ("tether_rate_mps", ctypes.c_double),
    ]

    def __init__(self, **fields):
        super().__init__(contract_version=CONTRACT_VERSION, **fields)

    @staticmethod
    def type_name() -> str:
        return "leash::VehicleState::v3"


class NominalCommand(ctypes.Structure):
    """The autopilot's command: u is the thrust acceleration less gravity (hover is u = 0)."""

    _fields_ = [
        ("contract_version", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("accel_mps2", _vec3),
        ("yaw_rad", ctypes.c_double),
        ("winch_torque_nm", ctypes.c_double),
    ]

    def __init__(self, **fields):
        super().__init__(contract_version=CONTRACT_VERSION, **fields)

    @staticmethod
    def type_name() -> str:
        return "leash::NominalCommand::v2"


class FilteredCommand(ctypes.Structure):
    """The safe command closest to the nominal one, or a flagged fallback."""

    _fields_ = [
        ("contract_version", ctypes.c_uint32),
        ("status", ctypes.c_uint8),
        ("reason", ctypes.c_uint8),
        ("flags", ctypes.c_uint16),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("state_seq", ctypes.c_uint64),
        ("state_stamp_ns", ctypes.c_uint64),
        ("nominal_seq", ctypes.c_uint64),
        ("nominal_stamp_ns", ctypes.c_uint64),
        ("accel_mps2", _vec3),
        ("yaw_rad", ctypes.c_double),
        ("winch_torque_nm", ctypes.c_double),
        ("active_constraints", ctypes.c_uint64),
        ("tether_barrier_m2", ctypes.c_double),
        ("ground_barrier_m", ctypes.c_double),
        ("tether_curve_m2ps", ctypes.c_double),
        ("solve_ns", ctypes.c_uint64),
        ("iterations", ctypes.c_uint32),
        ("reserved2", ctypes.c_uint32),
        ("disturbance_mps2", _vec3),
        ("observer_error_mps2", ctypes.c_double),
        ("command_period_s", ctypes.c_double),
    ]

    @staticmethod
    def type_name() -> str:
        return "leash::FilteredCommand::v2"

    def is_fallback(self) -> bool:
        return self.status == CommandStatus.FALLBACK

    def reason_name(self) -> str:
        try:
            return FallbackReason(self.reason).name.lower().replace("_", "-")
        except ValueError:
            return f"unknown({self.reason})"


class LatencySummary(ctypes.Structure):
    _fields_ = [
        ("count", ctypes.c_uint64),
        ("p50_ns", ctypes.c_uint64),
        ("p99_ns", ctypes.c_uint64),
        ("p999_ns", ctypes.c_uint64),
        ("max_ns", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "leash::LatencySummary::v2"


class Diagnostics(ctypes.Structure):
    _fields_ = [
        ("contract_version", ctypes.c_uint32),
        ("daemon_state", ctypes.c_uint8),
        ("wait_mode", ctypes.c_uint8),
        ("reserved", ctypes.c_uint8 * 2),
        ("seq", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("uptime_ns", ctypes.c_uint64),
        ("ticks", ctypes.c_uint64),
        ("passthrough", ctypes.c_uint64),
        ("modified", ctypes.c_uint64),
        ("fallback", ctypes.c_uint64),
        ("fallback_by_reason", ctypes.c_uint64 * 16),
        ("deadline_misses", ctypes.c_uint64),
        ("rejected_samples", ctypes.c_uint64),
        ("solve", LatencySummary),
        ("tick", LatencySummary),
        ("end_to_end", LatencySummary),
        ("bound_exceeded", ctypes.c_uint64),
        ("max_brake", ctypes.c_uint64),
        ("command_period_s", ctypes.c_double),
        ("margin_m", ctypes.c_double),
        ("disturbance_mps2", _vec3),
        ("learned_period_s", ctypes.c_double),
        ("arrival_jitter_s", ctypes.c_double),
        ("spin_hits", ctypes.c_uint64),
        ("spin_misses", ctypes.c_uint64),
        ("spin_preempted", ctypes.c_uint64),
        ("wait_degradations", ctypes.c_uint64),
        ("spin_ns", ctypes.c_uint64),
        ("speed_relaxed", ctypes.c_uint64),
        ("tension_relaxed", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "leash::Diagnostics::v4"
