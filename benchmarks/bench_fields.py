"""Perpendicular vs parallel translation of a 70 mm disc (paper Fig. 'perpendicular translation').

An elliptical gait strokes every tip along d_hat; the travelling wave's vector k sets only
how support is sequenced. Each configuration uses the shortest wavelength available at
its heading, lambda_min(theta) (paper eq. lambda_min). The paper finds k perpendicular to
d_hat translates the disc faster than k parallel to it: the disc (3d/2 < 70 mm < sqrt(3) d)
is supported by more than one crest only at the shorter of the two wavelengths.

Frames. The paper's d_hat = [1, 0] is its x axis, which runs *across* the lattice rows
(its "x axis span of the array", 263 mm, is this project's y span). In this project's
array frame (x along a row) that is d_hat = (0, 1): k parallel has heading 90 deg and
lambda_min = sqrt(3) d = 75 mm, k perpendicular heading 0 deg and 1.5 d = 65 mm, exactly
the paper's pair. The RESULT line reports that configuration; the same measurement with
d_hat along this frame's x axis (where the two wavelengths swap) is printed too.

Five trials per configuration (random start offsets of up to 5 mm and random yaw, seeded),
all run as environments of one batched simulator on the CPU. Speeds are the mean velocity
along d_hat after the ramp-in; the heading error is the angle between each disc's
displacement and d_hat. Last line: RESULT {"v_perp_mm_s", "v_par_mm_s", "heading_err_deg_max",
...}.

    python benchmarks/bench_fields.py [--trials 5] [--duration 6] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from control import fields as F
from control.field_cli import build_scene, make_object, play
from control.kinematics import ArrayGeometry


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=5, help="trials per configuration (count)")
    p.add_argument("--duration", type=float, default=6.0, help="gait time per trial (s)")
    p.add_argument("--settle", type=float, default=1.0,
                   help="time excluded from the speed at the start (s)")
    p.add_argument("--stroke", type=float, default=0.012,
                   help="per-cycle displacement of the elliptical stroke (m)")
    p.add_argument("--height", type=float, default=0.012, help="stroke height (m)")
    p.add_argument("--frequency", type=float, default=1.5, help="stroke frequency (Hz)")
    p.add_argument("--control-dt", type=float, default=0.02, help="command interval (s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start offsets (integer)")
    p.add_argument("--device", default="cpu", help="Warp device (cpu or cuda)")
    args = p.parse_args(argv)

    geometry = ArrayGeometry.default()
    centre = 0.5 * (geometry.bounds[0] + geometry.bounds[1])
    rng = np.random.default_rng(args.seed)
    stroke = F.EllipticalStroke(args.stroke, args.height)
    # (label, d_hat heading, k heading) in this project's array frame.
    configs = []
    for frame, d_heading in (("paper", np.pi / 2), ("array_x", 0.0)):
        configs.append((frame, "perp", d_heading, d_heading - np.pi / 2))
        configs.append((frame, "par", d_heading, d_heading))
    fields, rows = [], []
    for frame, rel, d_heading, k_heading in configs:
        lam = float(F.lambda_min(k_heading, geometry))
        field = F.CyclicField(
            stroke, F.DirectionField("uniform", direction=(np.cos(d_heading), np.sin(d_heading))),
            F.PhaseField.travelling_wave(geometry, heading=k_heading, wavelength=lam),
            frequency=args.frequency, ramp=0.5)
        for trial in range(args.trials):
            fields.append(field)
            rows.append((frame, rel, d_heading, k_heading, lam, trial))
    n_envs = len(fields)
    starts = centre + rng.uniform(-0.005, 0.005, size=(n_envs, 1, 2))
    # Start the disc behind the centre so it has room to travel along d_hat.
    for e, (_, _, d_heading, _, _, _) in enumerate(rows):
        starts[e, 0] -= 0.06 * np.array([np.cos(d_heading), np.sin(d_heading)])
    yaw = rng.uniform(0, 2 * np.pi, size=(n_envs, 1))
    disc = make_object("disc", 0.070)
    t0 = time.perf_counter()
    sim = build_scene(geometry, [disc], starts, n_envs=n_envs, device=args.device, yaw=yaw)
    traj = play(sim, lambda t: np.stack([f.displacement(geometry, t) for f in fields]),
                duration=args.duration, control_dt=args.control_dt)
    wall = time.perf_counter() - t0

    i0 = int(np.searchsorted(traj.times, args.settle))
    span = traj.times[-1] - traj.times[i0]
    print(f"disc 70 mm, elliptical stroke {args.stroke * 1e3:.0f} x {args.height * 1e3:.0f} mm "
          f"at {args.frequency:g} Hz, {args.trials} trials, {args.duration:g} s each, "
          f"{n_envs} envs in {wall:.1f} s wall")
    print(f"{'frame':8s} {'k':5s} {'d_hat deg':>9s} {'k deg':>6s} {'lambda mm':>9s} "
          f"{'v_along mm/s':>12s} {'sd':>5s} {'heading err deg (max)':>22s} {'lost':>4s}")
    summary = {}
    for frame, rel, d_heading, k_heading in configs:
        idx = [e for e, r in enumerate(rows) if r[0] == frame and r[1] == rel]
        d_hat = np.array([np.cos(d_heading), np.sin(d_heading)])
        move = traj.positions[-1, idx, 0, :2] - traj.positions[i0, idx, 0, :2]
        v = move @ d_hat / span
        total = traj.displacement[idx, 0, :2]
        err = np.degrees(np.abs(np.arctan2(total[:, 1] * d_hat[0] - total[:, 0] * d_hat[1],
                                           total @ d_hat)))
        lost = int(traj.lost[idx, 0].sum())
        summary[(frame, rel)] = (v, err, lost)
        print(f"{frame:8s} {rel:5s} {np.degrees(d_heading):9.0f} {np.degrees(k_heading):6.0f} "
              f"{rows[idx[0]][4] * 1e3:9.1f} {v.mean() * 1e3:12.2f} {v.std() * 1e3:5.2f} "
              f"{err.max():22.1f} {lost:4d}")
    v_perp, err_perp, _ = summary[("paper", "perp")]
    v_par, err_par, _ = summary[("paper", "par")]
    ratio = v_perp.mean() / v_par.mean() if v_par.mean() != 0 else float("inf")
    ax_perp = summary[("array_x", "perp")][0].mean()
    ax_par = summary[("array_x", "par")][0].mean()
    print(f"paper configuration: v_perp / v_par = {ratio:.2f} (baseline: k parallel, same run; "
          f"paper: perpendicular faster)")
    print(f"d_hat along this frame's x: v_perp {ax_perp * 1e3:.2f} mm/s, v_par "
          f"{ax_par * 1e3:.2f} mm/s")
    result = {
        "v_perp_mm_s": round(float(v_perp.mean() * 1e3), 3),
        "v_par_mm_s": round(float(v_par.mean() * 1e3), 3),
        "heading_err_deg_max": round(float(max(err_perp.max(), err_par.max())), 2),
        "perp_over_par": round(float(ratio), 3),
        "v_perp_mm_s_array_x": round(float(ax_perp * 1e3), 3),
        "v_par_mm_s_array_x": round(float(ax_par * 1e3), 3),
        "trials": args.trials,
    }
    print("RESULT " + json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
