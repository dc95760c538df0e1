"""Leash for Python autopilots: the wire contract as ctypes structs and the client."""

from .client import Client, ClientError, DaemonUnavailable, WriterTaken, monotonic_ns
from .contract import (
    CONTRACT_VERSION,
    CommandStatus,
    DaemonState,
    Diagnostics,
    FallbackReason,
    FilteredCommand,
    LatencySummary,
    NominalCommand,
    VehicleState,
    command_flags,
    state_flags,
)

__all__ = [
    "CONTRACT_VERSION",
    "Client",
    "ClientError",
    "CommandStatus",
    "DaemonState",
    "DaemonUnavailable",
    "Diagnostics",
    "FallbackReason",
    "FilteredCommand",
    "LatencySummary",
    "NominalCommand",
    "VehicleState",
    "WriterTaken",
    "command_flags",
    "monotonic_ns",
    "state_flags",
]
