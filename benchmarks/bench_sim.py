"""Simulator throughput: our Warp solver against MuJoCo flex, same scene, same run, one core.

Standard scene (issue 3): the paper's array from ``assets/array.toml``, d/2 membrane mesh,
one 50 mm box of 50 g resting near the centre, a travelling wave of 10 mm amplitude
(``waves sim``'s: tips circle in the x-z plane, wavelength 0.1 m along +x, 1 Hz, ramped
in over 0.2 s), tip targets updated every ``--control-dt`` s (10 ms, ``waves sim``'s control
period; 0.2 s is the paper's 5 Hz policy rate) after the span projection
(``control.projection.SpanProjection``, computed outside the timed loop, identical for both
sides). Both simulators run from
rest after a short untimed warm-up (which also JIT-compiles Warp's kernels); their timed
control steps are interleaved in blocks of ``--block`` steps (ours x block, MuJoCo x block,
ours x block, ...) so that load changes on a shared machine hit both sides alike, while
each side mostly runs with its own data in cache, as in a loop that only simulates.
(``--block 1`` alternates every control step: each step then starts with the other
simulator's data in the caches, which costs ours ~20 us per 0.5 ms at a 10 ms control
period.)

Our side: ``membrane_sim.sim.MembraneArraySim`` with the full default model (the
nylon-spandex fabric from ``load_fabric()``, default ``SimConfig`` - its production time
step, locks, domes, contact), ``device="cpu"``. MuJoCo side:
``membrane_sim.mujoco_flex.MujocoFlexBatch`` (flex at 21.65 mm, lagged servo tips, 0.5 ms,
``integrator="discrete"``, one ``MjData`` per env stepped in turn).

One core: the process pins itself to one CPU core (``sched_setaffinity``) and sets
OMP/OpenBLAS/MKL thread counts to 1 before numpy is imported; Warp's CPU kernels and
``mj_step`` are single-threaded anyway.

Figures per configuration (n_envs in ``--envs``, with and without the object):
  us/0.5ms     wall microseconds per 0.5 ms of simulated time for the whole batch: the
               median over the timed control steps (each ``control_dt`` of simulated time),
               the same statistic for both sides, so a burst of load from a neighbour on a
               shared machine does not decide the figure; ``mean`` is the plain total
               wall time over simulated time
  us/0.5ms/env the same divided by n_envs (the per-core cost of one env)
  RTF          simulated seconds per wall second for each env (batch advances together)
  env-RTF      n_envs x RTF (env-seconds per wall second on this core)
  ratio        MuJoCo's us/0.5ms divided by ours (how many times faster ours is)
plus ours on the d/4 mesh (object, one env) and its cost relative to d/2, the two meshes
timed interleaved in the same loop.

Run: python benchmarks/bench_sim.py [--quick] [--sim-seconds 2] [--envs 1 8 64]
Last line: RESULT {"us_per_sim_step": ..., "rtf": ..., "mujoco_us_per_sim_step": ...,
"ratio_vs_mujoco": ..., "us_per_sim_step_d4": ...} for the standard scene with the object,
one env, one core (null where a side could not run; the reason is printed above).
"""

from __future__ import annotations

import _common

_common.limit_threads(1)

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import numpy as np  # noqa: E402

from control.kinematics import ArrayGeometry  # noqa: E402

STEP = 5e-4  # the unit of simulated time the figures are quoted per (s): 2 kHz


# --------------------------------------------------------------------------------------
# The two simulators behind one small interface
# --------------------------------------------------------------------------------------
class _Runner:
    """What both sides share: ``sim`` with ``reset()`` and ``step(targets, duration)``."""

    divisor = None  # mesh divisor of our side (None for MuJoCo's fixed 21.65 mm flex)

    def reset(self):
        self.sim.reset()

    def step(self, targets, duration):
        self.sim.step(targets, duration)


class OursRunner(_Runner):
    """``membrane_sim.sim.MembraneArraySim``, full default model (``config`` None), CPU."""

    label = "ours"
    divisor = 2

    def __init__(self, geometry, n_envs, with_object, *, config=None, edge=0.05, mass=0.05):
        from membrane_sim.cli import standard_scene

        self.sim = standard_scene(geometry=geometry, n_envs=n_envs, divisor=self.divisor,
                                  with_object=with_object, object_edge=edge, object_mass=mass,
                                  config=config)
        self.with_object = with_object
        self.physics_dt = float(self.sim.physics_dt)

    def describe(self) -> str:
        cfg = getattr(self.sim, "config", None)
        sub = getattr(self.sim, "substeps", "?")
        return (f"physics_dt {self.physics_dt * 1e3:.3g} ms, {sub} substeps, "
                f"{self.sim.mesh.n_nodes} nodes, fabric {self.sim.fabric.kind} "
                f"({self.sim.fabric.source}), {cfg}")

    def object_xy(self):
        if not self.with_object:
            return None
        return np.asarray(self.sim.state().object_pos)[:, 0, :2].copy()


class MujocoRunner(_Runner):
    """``membrane_sim.mujoco_flex.MujocoFlexBatch``."""

    label = "mujoco"

    def __init__(self, geometry, n_envs, with_object, *, edge=0.05, mass=0.05):
        from membrane_sim.mujoco_flex import MujocoFlexBatch

        self.sim = MujocoFlexBatch(geometry, n_envs, with_object=with_object,
                                   object_edge=edge, object_mass=mass, timestep=STEP)
        self.with_object = with_object
        self.physics_dt = self.sim.timestep

    def describe(self) -> str:
        m = self.sim.material
        return (f"timestep {self.sim.timestep * 1e3:.3g} ms, integrator {self.sim.integrator}, "
                f"{self.sim.mesh.n_nodes} nodes, E t = {m.membrane_stiffness:.3g} N/m, "
                f"nu = {m.poisson_ratio:g} ({m.source})")

    def object_xy(self):
        if not self.with_object:
            return None
        return self.sim.object_pose()[0][:, :2].copy()


class OursD4Runner(OursRunner):
    """Ours on the d/4 mesh (same scene), for the refinement cost."""

    label = "ours_d4"
    divisor = 4


RUNNERS = {"ours": OursRunner, "mujoco": MujocoRunner, "ours_d4": OursD4Runner}


# --------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------
def run_configs(kinds, geometry, n_envs, with_object, sim_seconds, control_dt, warmup, *,
                block=10, ours_config=None):
    """Build each simulator in ``kinds``, warm them up, then time ``sim_seconds`` of the
    wave with their control steps *interleaved* (ours, MuJoCo, ours, ...), so a change in
    machine load during the run hits both sides alike. Returns ({kind: figures},
    {kind: error text}) - a side that fails to build or step is dropped and reported."""
    runners, build_s, errors = {}, {}, {}
    for kind in kinds:
        kwargs = {"config": ours_config} if kind.startswith("ours") else {}
        t0 = time.perf_counter()
        try:
            runners[kind] = RUNNERS[kind](geometry, n_envs, with_object, **kwargs)
            runners[kind].reset()
        except Exception as exc:
            errors[kind] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc(limit=3)
            continue
        build_s[kind] = time.perf_counter() - t0
    n_ctrl_warm = max(1, int(round(warmup / control_dt)))
    n_ctrl = max(1, int(round(sim_seconds / control_dt)))

    from control.projection import SpanProjection

    projection = SpanProjection(geometry)

    def targets_at(t):
        one = projection(_common.travelling_wave(geometry, t)).tips
        return np.broadcast_to(one, (n_envs,) + one.shape).copy()

    def guarded(kind, fn):
        try:
            fn()
        except Exception as exc:
            errors[kind] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc(limit=3)
            runners.pop(kind, None)

    t = 0.0
    for _ in range(n_ctrl_warm):  # untimed: settles the object, compiles kernels
        c = targets_at(t)
        for kind, r in list(runners.items()):
            guarded(kind, lambda r=r, c=c: r.step(c, control_dt))
        t += control_dt
    start_xy = {k: r.object_xy() for k, r in runners.items()}
    commands = [targets_at(t + i * control_dt) for i in range(n_ctrl)]
    watches = {k: _common.Stopwatch() for k in runners}
    for b0 in range(0, len(commands), block):
        for kind, r in list(runners.items()):
            for c in commands[b0:b0 + block]:
                if kind not in runners:
                    break

                def timed(r=r, w=watches[kind], c=c):
                    with w:
                        r.step(c, control_dt)
                guarded(kind, timed)
    simulated = n_ctrl * control_dt
    out = {}
    for kind, r in runners.items():
        wall = watches[kind].elapsed
        end_xy = r.object_xy()
        travel = (float(np.linalg.norm(end_xy - start_xy[kind], axis=-1).mean())
                  if start_xy[kind] is not None else math.nan)
        us = watches[kind].median / (control_dt / STEP) * 1e6
        out[kind] = {
            "kind": kind, "n_envs": n_envs, "object": with_object, "divisor": r.divisor,
            "simulated_s": simulated, "wall_s": wall, "build_s": build_s[kind],
            "us_per_sim_step": us, "us_per_sim_step_per_env": us / n_envs,
            "us_per_sim_step_mean": wall / (simulated / STEP) * 1e6,
            "rtf": STEP / (us * 1e-6), "env_rtf": n_envs * STEP / (us * 1e-6),
            "travel_mm": travel * 1e3, "describe": r.describe(),
        }
    return out, errors


def seconds_for(n_envs, sim_seconds, control_dt):
    """Simulated time for a batch: ``sim_seconds`` for one env, less for big batches
    (the per-env cost is what is compared), never under two control periods."""
    s = sim_seconds * min(1.0, 8.0 / n_envs) if n_envs > 1 else sim_seconds
    return max(2 * control_dt, control_dt * math.ceil(s / control_dt - 1e-9))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 0.4 s simulated, n_envs 1 and 8")
    ap.add_argument("--sim-seconds", type=float, default=2.0,
                    help="simulated time timed per configuration for one env (s); batches "
                         "above 8 envs run 8/n_envs of it")
    ap.add_argument("--envs", type=int, nargs="+", default=None,
                    help="batch sizes to time (count); default 1 8 64")
    ap.add_argument("--control-dt", type=float, default=0.01,
                    help="time between tip-target updates (s); default 0.01 (waves sim's "
                         "control period); 0.2 = the paper's 5 Hz policy rate")
    ap.add_argument("--warmup", type=float, default=0.4,
                    help="untimed simulated time before timing (s)")
    ap.add_argument("--block", type=int, default=10,
                    help="control steps each side runs in turn (count); default 10")
    ap.add_argument("--core", type=int, default=None,
                    help="CPU core to pin to (index); default the last allowed core")
    ap.add_argument("--skip-mujoco", action="store_true", help="time our simulator only")
    ap.add_argument("--mass-scaling", action="store_true",
                    help="our side with SimConfig(mass_scaling=True) (one substep; not the "
                         "default model, so not the issue's headline figure)")
    ap.add_argument("--skip-ours", action="store_true", help="time MuJoCo flex only")
    args = ap.parse_args()
    if args.quick:
        args.sim_seconds = min(args.sim_seconds, 0.4)
        envs = args.envs or [1, 8]
    else:
        envs = args.envs or [1, 8, 64]
    if args.control_dt <= 0 or args.sim_seconds <= 0 or args.warmup < 0:
        ap.error("--control-dt and --sim-seconds must be > 0 s, --warmup >= 0 s")
    if args.block < 1:
        ap.error("--block must be >= 1 (control steps)")

    ours_config = None
    if args.mass_scaling:
        from membrane_sim.sim import SimConfig

        ours_config = SimConfig(mass_scaling=True)
    print(_common.pin_to_one_core(args.core) + "; thread pools set to 1")
    geometry = ArrayGeometry.default()
    print(f"scene: {geometry.n_cols} x {geometry.n_rows} tips, "
          f"pitch {geometry.pitch * 1e3:.2f} mm, "
          f"d/2 mesh, box 50 mm / 50 g, wave 10 mm amplitude, 0.1 m wavelength, 1 Hz, "
          f"targets every {args.control_dt * 1e3:.0f} ms; figures per 0.5 ms simulated")

    kinds = [k for k in ("ours", "mujoco")
             if not (k == "ours" and args.skip_ours) and not (k == "mujoco" and args.skip_mujoco)]
    results, failed = [], {}
    for with_object in (True, False):
        for n in envs:
            live = [k for k in kinds if k not in failed]
            if not live:
                break
            secs = seconds_for(n, args.sim_seconds, args.control_dt)
            out, errors = run_configs(live, geometry, n, with_object, secs, args.control_dt,
                                      args.warmup, block=args.block, ours_config=ours_config)
            for kind, why in errors.items():
                failed[kind] = why
                print(f"{kind}: could not run ({why})")
            for kind in live:
                if kind not in out:
                    continue
                r = out[kind]
                results.append(r)
                print(f"  {kind:6s} n_envs={n:3d} object={with_object!s:5s} "
                      f"{r['us_per_sim_step']:10.1f} us/0.5ms (median; mean "
                      f"{r['us_per_sim_step_mean']:.1f})  RTF {r['rtf']:8.3f}  "
                      f"({r['simulated_s']:.2f} s simulated in {r['wall_s']:.2f} s)", flush=True)
    d4 = d2_same_run = None
    if "ours" in kinds and "ours" not in failed:
        out, errors = run_configs(["ours", "ours_d4"], geometry, 1, True,
                                  seconds_for(1, args.sim_seconds, args.control_dt),
                                  args.control_dt, args.warmup, block=args.block,
                                  ours_config=ours_config)
        d4, d2_same_run = out.get("ours_d4"), out.get("ours")
        if d4 and d2_same_run:
            print(f"  ours   d/4 mesh, object, 1 env: {d4['us_per_sim_step']:.1f} us/0.5ms "
                  f"(d/2 in the same loop: {d2_same_run['us_per_sim_step']:.1f})")
        else:
            print(f"ours d/4: could not run ({errors.get('ours_d4') or errors.get('ours')})")

    for kind in kinds:
        first = next((r for r in results if r["kind"] == kind), None)
        if first:
            print(f"{kind}: {first['describe']}")

    def find(kind, n, obj):
        return next((r for r in results
                     if r["kind"] == kind and r["n_envs"] == n and r["object"] == obj), None)

    rows = []
    for obj in (True, False):
        for n in envs:
            ours, mj = find("ours", n, obj), find("mujoco", n, obj)
            for r in (ours, mj):
                if r is None:
                    continue
                ratio = (mj["us_per_sim_step"] / ours["us_per_sim_step"]
                         if ours and mj else math.nan)
                rows.append([r["kind"], n, "box" if obj else "none",
                             f"{r['us_per_sim_step']:.1f}", f"{r['us_per_sim_step_per_env']:.1f}",
                             f"{r['rtf']:.3f}", f"{r['env_rtf']:.3f}",
                             f"{ratio:.1f}x" if r is ours and mj else "",
                             f"{r['travel_mm']:.1f}" if obj else ""])
    print()
    print("per CPU core (one pinned core):")
    print(_common.table(rows, ["sim", "n_envs", "object", "us/0.5ms", "us/0.5ms/env", "RTF",
                               "env-RTF", "ratio", "box travel mm"]))

    ours1, mj1 = find("ours", 1, True), find("mujoco", 1, True)
    if d4 is not None and d2_same_run is not None:
        print(f"d/4 mesh: {d4['us_per_sim_step']:.1f} us/0.5ms = "
              f"{d4['us_per_sim_step'] / d2_same_run['us_per_sim_step']:.2f} x the d/2 cost "
              f"timed in the same loop (target <= 4.5 x)")
    if ours1 and mj1:
        print(f"targets: ours <= 30 us/0.5ms (RTF >= 16): {ours1['us_per_sim_step']:.1f} us, "
              f"RTF {ours1['rtf']:.1f}; >= 40 x faster than MuJoCo flex: "
              f"{mj1['us_per_sim_step'] / ours1['us_per_sim_step']:.1f} x")
    for kind, why in failed.items():
        print(f"note: {kind} unavailable: {why}")
    _common.print_result({
        "us_per_sim_step": ours1["us_per_sim_step"] if ours1 else None,
        "rtf": ours1["rtf"] if ours1 else None,
        "mujoco_us_per_sim_step": mj1["us_per_sim_step"] if mj1 else None,
        "ratio_vs_mujoco": (mj1["us_per_sim_step"] / ours1["us_per_sim_step"]
                            if ours1 and mj1 else None),
        "us_per_sim_step_d4": d4["us_per_sim_step"] if d4 else None,
        "d4_over_d2": (d4["us_per_sim_step"] / d2_same_run["us_per_sim_step"]
                       if d4 and d2_same_run else None),
    })


if __name__ == "__main__":
    main()
