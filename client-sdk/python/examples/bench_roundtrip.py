#!/usr/bin/env python3
"""Round-trip latency of the Python client: N hover round trips (after 2000 of warm-up),
free-running or at RATE_HZ, each latency printed in ns on its own line (for leash-bench).

    python3 bench_roundtrip.py VEHICLE N [RATE_HZ]
"""

import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from leash import Client, NominalCommand, VehicleState  # noqa: E402


def main() -> int:
    vehicle, n = sys.argv[1], int(sys.argv[2])
    rate = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
    period = 1.0 / rate if rate > 0 else 0.0
    with Client(vehicle, deadline_s=0.05) as client:
        if not client.wait_connected(15.0):
            print(f"no daemon serves {vehicle}", file=sys.stderr)
            return 1
        state = VehicleState(tether_length_m=5.5)
        state.position_m[2] = 5.0
        nominal = NominalCommand()
        out = []
        nxt = time.perf_counter()
        for k in range(-2000, n):
            if period:
                nxt += period
                while time.perf_counter() < nxt:
                    if nxt - time.perf_counter() > 2e-4:
                        time.sleep(5e-5)
            state.stamp_ns = nominal.stamp_ns = 0  # the client stamps them
            t0 = time.perf_counter_ns()
            client.filter(state, nominal)
            dt = time.perf_counter_ns() - t0
            if k >= 0:
                out.append(dt)
        sys.stdout.write("\n".join(map(str, out)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
