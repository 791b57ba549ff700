"""Benchmark the connected-workspace analysis (issue 2 targets).

Figures:
  autocorr_s  voxelise W at 1 mm + FFT autocorrelation + all span statistics (target < 5 s)
  mc_1e6_s    the 21-DoF Monte Carlo over 1e6 configurations (target < 10 s)
Baselines measured in the same run:
  * direct pair enumeration (the O(N^2) method the autocorrelation replaces), timed on a
    random subset of pairs and extrapolated to all N^2 pairs;
  * the issue's time budgets.
Run: python benchmarks/bench_workspace.py [--repeat 3] [--samples 1e6]
Last line: RESULT {"autocorr_s": ..., "mc_1e6_s": ...}
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from control.kinematics import load_array_config
from control.workspace import monte_carlo, span_statistics, voxelise


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="repetitions, best taken (count)")
    ap.add_argument("--samples", type=float, default=1e6, help="Monte Carlo samples (count)")
    ap.add_argument("--resolution", type=float, default=1e-3, help="voxel edge (m)")
    args = ap.parse_args()
    cfg = load_array_config()

    def analysis():
        ws = voxelise(cfg, resolution=args.resolution)
        return ws, span_statistics(ws, cfg.pitch)

    autocorr_s, (ws, stats) = best_of(analysis, args.repeat)
    print(f"1 mm workspace: N = {ws.n_voxels:,} voxels, {stats.pose_pairs:.3g} pose pairs, "
          f"admissible {100 * stats.admissible_fraction:.2f} %")
    print(f"autocorrelation + statistics: {autocorr_s:.3f} s (budget 5 s: "
          f"{autocorr_s / 5.0:.2f} of it)")

    # Baseline: direct enumeration of pose pairs, on a subset, extrapolated.
    rng = np.random.default_rng(0)
    centres = ws.centres()
    m = 4_000_000
    a = np.array([cfg.pitch, 0.0, 0.0])

    def direct():
        i = rng.integers(0, len(centres), m)
        j = rng.integers(0, len(centres), m)
        span = np.linalg.norm(a + centres[j] - centres[i], axis=-1)
        return np.count_nonzero(span <= 1.7 * cfg.pitch) / m

    direct_s, frac = best_of(direct, 1)
    direct_full_s = direct_s * stats.pose_pairs / m
    print(f"direct pair enumeration baseline: {direct_s:.3f} s for {m:.1e} pairs "
          f"(admissible {100 * frac:.2f} %), extrapolated {direct_full_s:.3g} s for all pairs; "
          f"autocorrelation is {direct_full_s / autocorr_s:.3g}x faster")

    samples = int(args.samples)
    mc_s, mc = best_of(lambda: monte_carlo(cfg, samples=samples, seed=0), args.repeat)
    print(f"Monte Carlo {samples:.1e} samples: {mc_s:.3f} s (budget 10 s: {mc_s / 10.0:.2f} of "
          f"it), admissible {100 * mc.admissible_fraction:.3f} +/- "
          f"{100 * mc.standard_error:.3f} %, p^12 = {100 * mc.independent_prediction:.3f} %")
    result = {
        "autocorr_s": round(autocorr_s, 4),
        "mc_1e6_s": round(mc_s, 4),
        "autocorr_speedup_vs_direct": round(direct_full_s / autocorr_s, 1),
        "autocorr_budget_ratio": round(autocorr_s / 5.0, 3),
        "mc_budget_ratio": round(mc_s / 10.0, 3),
    }
    print("RESULT " + json.dumps(result))


if __name__ == "__main__":
    main()
