"""What the MAVLink tests share: the workspace's binaries and free UDP ports."""

import os
import pathlib
import socket
import time

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def binary(name):
    """A binary of the workspace's target/debug (cargo test --workspace builds them), or of
    LEASH_BIN_DIR; a missing one fails the test, naming the build."""
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = pathlib.Path(os.environ.get("LEASH_BIN_DIR", target / "debug")) / name
    if not path.exists():
        pytest.fail(f"{path} missing: cargo build -p plant-sim -p leash-mavlink -p filter-daemon")
    return path


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bridge_counters(log_path):
    """The counters the bridge printed last (it prints them once a second), as integers."""
    time.sleep(1.1)
    last = [ln for ln in log_path.read_text().splitlines() if "=" in ln][-1]
    return {k: int(v) for k, v in (kv.split("=") for kv in last.split(": ", 1)[1].split())}
