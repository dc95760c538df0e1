"""Python reference peer: the same CBF-QP as Leash, written as the paper's authors would
(numpy + cvxpy, parametrised, Clarabel backend), timed per tick on the same inputs.

Usage: cvxpy_ref.py PARAMS.json INPUTS.csv OUT.json
  PARAMS.json: the filter's derived constants (written by leash-bench);
  INPUTS.csv : tether row normal (3), tether bound, ground bound, u_nom (3), u_leash (3): the
               rows Leash built on that tick (they depend on its disturbance observer's state).
Writes per-tick latency percentiles and the largest difference from Leash's answers.
"""
import csv
import json
import sys
import time

import cvxpy as cp
import numpy as np


def main():
    params = json.load(open(sys.argv[1]))
    rows = [[float(x) for x in r] for r in csv.reader(open(sys.argv[2]))]
    g, m = params["gravity_mps2"], params["mass_kg"]
    a_max, tan_tilt, min_tw = params["thrust_max_mps2"], params["tan_tilt"], params["min_thrust_to_weight"]

    u = cp.Variable(3)
    u0 = cp.Parameter(3)
    a = cp.Parameter((3, 3))
    b = cp.Parameter(3)
    e3 = np.array([0.0, 0.0, 1.0])
    problem = cp.Problem(
        cp.Minimize(0.5 * cp.sum_squares(u - u0)),
        [a @ u <= b, cp.norm(u + g * e3) <= a_max, cp.norm(u[:2]) <= tan_tilt * (u[2] + g)],
    )
    times, diffs = [], []
    for r in rows:
        t0 = time.perf_counter_ns()
        n_t, tether_b, ground_b, nominal = np.array(r[0:3]), r[3], r[4], np.array(r[5:8])
        a.value = np.array([n_t, [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
        b.value = np.array([tether_b, ground_b, g * (1.0 - min_tw)])
        u0.value = nominal
        problem.solve(solver=cp.CLARABEL)
        t1 = time.perf_counter_ns()
        times.append((t1 - t0) / 1000.0)
        if u.value is not None:
            diffs.append(float(np.max(np.abs(u.value - np.array(r[8:11])))))
    times = np.array(times[min(50, len(times) // 10):])  # first solves compile the problem
    out = {
        "ticks": int(len(times)),
        "p50_us": float(np.percentile(times, 50)),
        "p99_us": float(np.percentile(times, 99)),
        "p999_us": float(np.percentile(times, 99.9)),
        "p9999_us": float(np.percentile(times, 99.99)),
        "max_us": float(times.max()),
        "max_abs_diff_mps2": max(diffs) if diffs else None,
        "cvxpy": cp.__version__,
    }
    json.dump(out, open(sys.argv[3], "w"), indent=2)


if __name__ == "__main__":
    main()
