"""Python reference peer: the same CBF-QP as Leash, written as the paper's authors would
(numpy + cvxpy, parametrised, Clarabel backend), timed per tick on the same inputs.

Usage: cvxpy_ref.py PARAMS.json INPUTS.csv OUT.json
  PARAMS.json: the filter's derived constants (written by leash-bench);
  INPUTS.csv : px,py,pz,vx,vy,vz,tension,ux_nom,uy_nom,uz_nom,ux_leash,uy_leash,uz_leash.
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
    drag = np.array(params["drag_coeff_nspm"])
    l_eff, k_t, k_g, z_min = params["l_eff_m"], params["tether_gain_per_s"], params["ground_gain_per_s"], params["z_min_m"]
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
        p, v, tension, nominal = np.array(r[0:3]), np.array(r[3:6]), r[6], np.array(r[7:10])
        dist = np.linalg.norm(p)
        t_hat = p / dist if dist > 1e-9 else np.zeros(3)
        f = -(max(tension, 0.0) * t_hat + drag * v) / m
        h = l_eff * l_eff - p @ p
        hdot = -2.0 * p @ v
        scale = max(dist, 0.1)
        tether_b = (-(v @ v) - p @ f + k_t * hdot + 0.5 * k_t * k_t * h) / scale
        ground_b = f[2] + 2.0 * k_g * v[2] + k_g * k_g * (p[2] - z_min)
        a.value = np.array([p / scale, [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
        b.value = np.array([tether_b, ground_b, g * (1.0 - min_tw)])
        u0.value = nominal
        problem.solve(solver=cp.CLARABEL)
        t1 = time.perf_counter_ns()
        times.append((t1 - t0) / 1000.0)
        if u.value is not None:
            diffs.append(float(np.max(np.abs(u.value - np.array(r[10:13])))))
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
