"""Quick timing of the in-house simulator alone (the side-by-side with MuJoCo flex is
benchmarks/bench_sim.py).

Standard scene (paper geometry, nylon-spandex fabric with every default term on, one
50 mm box of 50 g, 10 mm travelling wave commanded every 10 ms), one CPU core (Warp's
CPU kernels are single-threaded). Prints microseconds of wall time per 0.5 ms of
simulated time per environment (the median 10 ms control step) and the real-time factor
for d/2 and d/4, with and without the box, for n_envs = 1 and 8. The baseline of the
ratio is the d/2 scene in the same run (run before it, not interleaved: bench_sim.py
interleaves the two meshes).
Last line: RESULT {"us_per_sim_step": ..., "rtf": ..., "us_per_sim_step_d4": ...,
"d4_over_d2": ...}.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from membrane_sim.cli import standard_scene, travelling_wave


def measure(divisor: int, with_object: bool, n_envs: int, seconds: float) -> float:
    sim = standard_scene(n_envs=n_envs, divisor=divisor, with_object=with_object)
    control = 0.01
    n_cmd = int(round(seconds / control))
    sim.step(sim.read_tips(), sim.physics_dt)  # compile / warm up
    laps = []
    for k in range(n_cmd):
        tips = travelling_wave(sim.geometry, k * control, amplitude=0.01, wavelength=0.1,
                               frequency=1.0)
        targets = np.broadcast_to(tips, (n_envs,) + tips.shape)
        t0 = time.perf_counter()
        sim.step(targets, control)
        laps.append(time.perf_counter() - t0)
    # the median control step: a burst of load from a neighbour does not decide it
    return float(np.median(laps)) / (control / sim.physics_dt) / n_envs * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=2.0,
                        help="simulated time per measurement (s), default 2")
    parser.add_argument("--quick", action="store_true", help="0.3 s per measurement")
    args = parser.parse_args()
    seconds = 0.3 if args.quick else args.sim_seconds
    rows = {}
    for divisor in (2, 4):
        for with_object in (True, False):
            for n_envs in (1, 8):
                us = measure(divisor, with_object, n_envs, seconds)
                rows[(divisor, with_object, n_envs)] = us
                print(f"d/{divisor} {'box ' if with_object else 'none'} n_envs={n_envs:2d}: "
                      f"{us:8.1f} us per 0.5 ms step per env, real-time factor {500.0 / us:6.2f}")
    base = rows[(2, True, 1)]
    d4 = rows[(4, True, 1)]
    print(f"d/4 over d/2 (box, 1 env): {d4 / base:.2f}x")
    print("RESULT " + json.dumps({"us_per_sim_step": round(base, 2),
                                  "rtf": round(500.0 / base, 3),
                                  "us_per_sim_step_d4": round(d4, 2),
                                  "d4_over_d2": round(d4 / base, 3)}))


if __name__ == "__main__":
    main()
