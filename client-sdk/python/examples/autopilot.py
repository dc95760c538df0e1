#!/usr/bin/env python3
"""A Python autopilot through Leash: 1000 ticks at 500 Hz pushing outward from near the tether
limit; prints how the filter answered and the round-trip percentiles.

    python3 client-sdk/python/examples/autopilot.py VEHICLE   (a daemon serves VEHICLE)
"""

import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from leash import Client, CommandStatus, DaemonUnavailable, NominalCommand, VehicleState  # noqa: E402


def main(vehicle: str) -> int:
    with Client(vehicle, deadline_s=0.02) as client:
        if not client.wait_connected(10.0):
            print(f"no daemon serves {vehicle}", file=sys.stderr)
            return 1
        x, vx, counts, round_trips = 10.0, 0.0, {s: 0 for s in CommandStatus}, []
        for _ in range(1000):
            state = VehicleState(tether_length_m=x + 0.5)
            state.position_m[0], state.position_m[2] = x, 2.0
            state.velocity_mps[0] = vx
            nominal = NominalCommand()
            nominal.accel_mps2[0] = 2.0  # the operator keeps pushing outward
            t0 = time.perf_counter()
            try:
                cmd = client.filter(state, nominal)
            except DaemonUnavailable:
                print("daemon unavailable: brake and hold")
                return 3
            round_trips.append(time.perf_counter() - t0)
            counts[CommandStatus(cmd.status)] += 1
            vx += cmd.accel_mps2[0] * 0.002  # a point mass, for the example
            x += vx * 0.002
            time.sleep(0.002)
        round_trips.sort()
        p = lambda q: round_trips[int(q * (len(round_trips) - 1))] * 1e6  # noqa: E731
        print({s.name.lower(): n for s, n in counts.items()}, f"final x {x:.2f} m")
        print(f"round trip p50 {p(0.5):.0f} us, p99 {p(0.99):.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "uav1"))
