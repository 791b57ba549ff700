"""Where the simulator's time goes: each part of a substep timed alone on a frozen state.

Standard scene (paper geometry, nylon-spandex fabric, one 50 mm box of 50 g) after 0.5 s of
the 10 mm travelling wave; then each part of the fused CPU kernel's substep runs
``--reps`` times inside one kernel launch (so launch overhead is out), best of
``--repeat`` launches, on one env and one core:

  fabric      the 8-lane SIMD fabric routine over every deformable triangle (its lane
              results; the nodes gather them in their pass: ``fabric_pass_fused``)
  bending     the CSR bending rows of every free node (one impulse: it runs on one
              substep in ``bending_every``)
  nodes       the fused kernel's own tip servo (with each tip's lock nodes) and node
              pass: gravity, drag, the gather of the fabric lanes, the contact
              accumulators and the integration (``servo_tips_fused``, ``node_pass_fused``)
  contact     the fused kernel's own contact code: the candidate triangles' frames, then
              every surface sample of the box against its grid cell's triangles and domes
              (``object_contacts_fused``, frames computed on first use)
  broadphase  one rebuild of the box's contact lists (amortised: it runs only when the
              motion bound reaches the margin; ``rebuilds_per_step`` says how often)

Figures are microseconds per substep (per rebuild for broadphase), and the fused step's
own time per 0.5 ms for comparison (``substeps`` substeps of the parts plus amortised
rebuilds and the launch). The parts run on a copy of the state, restored before each
launch (the node pass advances it), so the scene is not advanced. Last line:
RESULT {"fabric_us", "bending_us", "nodes_us", "contact_us",
"broadphase_us", "rebuilds_per_step", "substeps", "bending_every", "step_us"}.
"""

from __future__ import annotations

import _common

_common.limit_threads(1)

# Warp needs typed constructors (float(0.0)) for variables mutated in loops.
# ruff: noqa: UP018
import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

from membrane_sim import kernels as K  # noqa: E402
from membrane_sim.cli import standard_scene, travelling_wave  # noqa: E402

# the parts compile like the simulator's own module
wp.set_module_options({"cpu_compiler_flags": K.CPU_COMPILER_FLAGS})


@wp.kernel
def _fabric(model: K.Model, state: K.State, fab: K.Fabric, p: K.Params, reps: int):
    e = wp.tid()
    for _r in range(reps):  # as on every substep but a launch's first: rates from the edges
        K.fabric_pass_fused(e, model, state, 0, fab, 1, 1.0 / p.dt)


@wp.kernel
def _bending(model: K.Model, state: K.State, p: K.Params, reps: int):
    e = wp.tid()
    for _r in range(reps):
        for k in range(model.free_nodes.shape[0]):
            n = model.free_nodes[k]
            state.f[e, n] = state.f[e, n] - K.bending_row(e, k, model, state.x,
                                                          state.tips) * p.bending_stiffness


@wp.kernel
def _nodes(model: K.Model, state: K.State, p: K.Params, fab: K.Fabric, reps: int):
    e = wp.tid()
    for _r in range(reps):
        vmax = K.servo_tips_fused(e, model, state, p, fab)
        v2 = K.node_pass_fused(e, model, state, p, fab, 0, 0)
        state.speed_max[e] = wp.max(vmax, wp.sqrt(v2))


@wp.kernel
def _contact(model: K.Model, state: K.State, p: K.Params, reps: int):
    e = wp.tid()
    for _r in range(reps):
        for o in range(state.obj_pos.shape[1]):  # a fresh stamp per rep: frames recomputed
            K.object_contacts_fused(e, o, model, state, p, (1 << 20) + _r)


@wp.kernel
def _broadphase(model: K.Model, state: K.State, p: K.Params, reps: int):
    e = wp.tid()
    for _r in range(reps):
        for o in range(state.obj_pos.shape[1]):
            K.broadphase(e, o, model, state, p)


def _time(kernel, inputs, reps: int, repeat: int, restore) -> float:
    """Best per-rep time (us) of ``repeat`` launches of ``reps`` reps, each launch on the
    frozen state (``restore()`` puts it back: the node pass advances it)."""
    restore()
    wp.launch(kernel, dim=1, inputs=inputs + [1])
    wp.synchronize()
    best = float("inf")
    for _ in range(repeat):
        restore()
        t0 = time.perf_counter()
        wp.launch(kernel, dim=1, inputs=inputs + [reps])
        wp.synchronize()
        best = min(best, (time.perf_counter() - t0) / reps)
    return best * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=200, help="repetitions per launch (count)")
    ap.add_argument("--repeat", type=int, default=7, help="launches per part, best taken")
    ap.add_argument("--settle", type=float, default=0.5,
                    help="simulated time of the wave before freezing the state (s)")
    ap.add_argument("--divisor", type=int, default=2,
                    help="membrane mesh spacing d/divisor (2 = the standard scene, 4, 8)")
    args = ap.parse_args()
    if args.reps < 1 or args.repeat < 1 or args.settle < 0 or args.divisor < 1:
        ap.error("--reps, --repeat and --divisor must be >= 1, --settle >= 0 s")
    print(_common.pin_to_one_core(None))

    sim = standard_scene(divisor=args.divisor)
    control = 0.01
    n_settle = int(round(args.settle / control))
    for k in range(n_settle):
        sim.step(travelling_wave(sim.geometry, k * control, amplitude=0.01, wavelength=0.1,
                                 frequency=1.0)[None], control)
    rebuilds0 = int(sim._state.rebuilds.numpy()[0])
    # the fused step itself, for comparison (median over 10 ms commands)
    laps = []
    for k in range(n_settle, n_settle + 30):
        tips = travelling_wave(sim.geometry, k * control, amplitude=0.01, wavelength=0.1,
                               frequency=1.0)
        t0 = time.perf_counter()
        sim.step(tips[None], control)
        laps.append(time.perf_counter() - t0)
    steps = 30 * control / sim.physics_dt
    per_step_rebuilds = (int(sim._state.rebuilds.numpy()[0]) - rebuilds0) / steps
    step_us = float(np.median(laps)) / (control / sim.physics_dt) * 1e6

    m, s, p, fab = sim._model, sim._state, sim._params, sim._fabric_struct
    saved = {name: getattr(s, name).numpy().copy()
             for name in ("x", "v", "f", "damp", "stiff", "tip_vel", "status", "speed_max",
                          "f_extra", "d_extra", "k_extra", "cand_plane", "cand_box", "tips",
                          "tri8_edge",
                          "obj_force", "obj_torque", "obj_damp", "obj_damp_ang")}

    def restore():  # the parts write scratch and the node pass moves nodes: undo both
        for name, value in saved.items():
            getattr(s, name).assign(value)
        wp.synchronize()

    parts = {
        "fabric_us": _time(_fabric, [m, s, fab, p], args.reps, args.repeat, restore),
        "bending_us": _time(_bending, [m, s, p], args.reps, args.repeat, restore),
        "nodes_us": _time(_nodes, [m, s, p, fab], args.reps, args.repeat, restore),
        "contact_us": _time(_contact, [m, s, p], args.reps, args.repeat, restore),
        "broadphase_us": _time(_broadphase, [m, s, p], max(1, args.reps // 10), args.repeat,
                               restore),
    }
    restore()  # leave the scene as it was

    sub, every = sim.substeps, sim.bending_every
    print(f"standard scene, d/{args.divisor} mesh ({sim.mesh.n_nodes} nodes, "
          f"{m.act_idx.shape[0]} deformable triangles, {int(sim.free_mask.sum())} free), "
          f"box of {sim.objects[0].n_samples} samples; {sub} substeps per 0.5 ms, "
          f"a bending impulse every {every}")
    units = {"broadphase_us": "per rebuild", "bending_us": "per impulse"}
    for name, us in parts.items():
        print(f"  {name[:-3]:10s} {us:7.2f} us {units.get(name, 'per substep')}")
    accounted = (sub * (parts["fabric_us"] + parts["nodes_us"] + parts["contact_us"])
                 + sub / every * parts["bending_us"] + per_step_rebuilds * parts["broadphase_us"])
    print(f"  contact-list rebuilds: {per_step_rebuilds:.3f} per physics step")
    print(f"fused step: {step_us:.1f} us per 0.5 ms; the parts account for {accounted:.1f} us")
    _common.print_result({**{k: round(v, 2) for k, v in parts.items()},
                          "rebuilds_per_step": round(per_step_rebuilds, 4), "substeps": sub,
                          "bending_every": every,
                          "step_us": round(step_us, 2)})


if __name__ == "__main__":
    main()
