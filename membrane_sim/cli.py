"""``waves sim``: the simulator demo on the embedded default scene.

Runs the standard scene (the paper's array from ``assets/array.toml``, d/2 mesh, the
nylon-spandex fabric, one 50 mm box of 50 g at the array centre) under a travelling
wave for a few seconds of simulated time on the CPU, prints the object's travel and the
real-time factor, and writes a PNG of the membrane strain. No files or network needed.

The travelling wave (``travelling_wave``): each tip moves on a circle in the vertical
plane containing the heading ``h`` (unit vector at angle ``heading`` from +x),

    tip_k(t) = neutral_k + A [cos(phi_k) h + sin(phi_k) z],
    phi_k = 2 pi (u_k / lambda - f t),   u_k = (x_k, y_k) . h,

amplitude ``A`` (m), wavelength ``lambda`` (m), frequency ``f`` (Hz). Targets are sent
through ``MembraneArraySim.command`` (span projection and workspace clamp) at
``control_period`` intervals.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

__all__ = ["add_arguments", "run", "travelling_wave", "standard_scene"]


def travelling_wave(geometry, t: float | np.ndarray, *, amplitude: float = 0.01,
                    wavelength: float = 0.1, heading: float = 0.0, frequency: float = 2.0
                    ) -> np.ndarray:
    """Tip targets ``(..., n_tips, 3)`` m (array frame) of the travelling wave at time(s)
    ``t`` s. amplitude m, wavelength m, heading rad from +x, frequency Hz."""
    if not wavelength > 0:
        raise ValueError(f"wavelength must be > 0 m, got {wavelength}")
    t = np.asarray(t, dtype=float)[..., None]
    h = np.array([math.cos(heading), math.sin(heading)])
    u = geometry.lattice_xy @ h
    phi = 2 * np.pi * (u / wavelength - frequency * t)  # (..., n_tips)
    disp = np.zeros(phi.shape + (3,))
    disp[..., 0] = amplitude * np.cos(phi) * h[0]
    disp[..., 1] = amplitude * np.cos(phi) * h[1]
    disp[..., 2] = amplitude * np.sin(phi)
    return geometry.neutral_tips + disp


def standard_scene(*, n_envs: int = 1, divisor: int = 2, device: str = "cpu", fabric=None,
                   with_object: bool = True, config=None, geometry=None,
                   object_edge: float = 0.05, object_mass: float = 0.05):
    """The benchmark/demo scene: paper geometry (or ``geometry``), nylon-spandex fabric,
    one box of ``object_edge`` m and ``object_mass`` kg (50 mm, 50 g) resting at the
    array centre. Returns a ``MembraneArraySim``."""
    from control.kinematics import ArrayGeometry
    from membrane_sim.bodies import RigidObject
    from membrane_sim.sim import MembraneArraySim

    geometry = ArrayGeometry.default() if geometry is None else geometry
    objects = [RigidObject.box(object_edge, mass_kg=object_mass)] if with_object else []
    return MembraneArraySim(geometry, fabric, objects=objects, n_envs=n_envs, device=device,
                            config=config, divisor=divisor)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=3.0,
                        help="simulated time (s), default 3")
    parser.add_argument("--n-envs", type=int, default=1,
                        help="number of parallel environments (count), default 1")
    parser.add_argument("--divisor", type=int, default=2,
                        help="mesh spacing d/divisor (even count; 2 = 21.65 mm), default 2")
    parser.add_argument("--device", default="cpu", help="Warp device: cpu (default) or cuda")
    parser.add_argument("--amplitude", type=float, default=0.01,
                        help="wave amplitude (m), default 0.01")
    parser.add_argument("--wavelength", type=float, default=0.1,
                        help="wavelength (m), default 0.1")
    parser.add_argument("--frequency", type=float, default=1.0,
                        help="wave frequency (Hz), default 1")
    parser.add_argument("--heading", type=float, default=0.0,
                        help="wave heading from the array's +x axis (deg), default 0")
    parser.add_argument("--control-period", type=float, default=0.01,
                        help="interval between tip commands (s), default 0.01")
    parser.add_argument("--out", default="out",
                        help="output folder for sim_strain.png (path), default ./out")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed for the objects' start offsets (integer), default 0; "
                             "env 0 always starts at the array centre")
    parser.add_argument("--fabric", default=None, metavar="PATH",
                        help="fabric TOML (path); default assets/fabric/nylon_spandex_80_20.toml")
    parser.add_argument("--substeps", type=int, default=None,
                        help="substeps per 0.5 ms physics step (count); default derived from "
                             "the fabric's stability bound (1 with --mass-scaling)")
    parser.add_argument("--bending-every", type=int, default=None,
                        help="substeps per bending impulse (count, must divide the substeps); "
                             "default derived (once per physics step at d/2 and d/4)")
    parser.add_argument("--mass-scaling", action="store_true",
                        help="selective mass scaling: one substep at any mesh, extra inertia "
                             "on nodes that would be unstable (not the default model)")


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from membrane_sim.fabric import load_fabric

    from membrane_sim.sim import SimConfig

    if args.duration <= 0:
        raise SystemExit("--duration must be > 0 s")
    if args.substeps is not None and args.substeps < 1:
        raise SystemExit("--substeps must be >= 1 (count)")
    if args.bending_every is not None and args.bending_every < 1:
        raise SystemExit("--bending-every must be >= 1 (count)")
    fabric = load_fabric(args.fabric)
    try:
        sim = standard_scene(n_envs=args.n_envs, divisor=args.divisor, device=args.device,
                             fabric=fabric, config=SimConfig(substeps=args.substeps,
                                                             mass_scaling=args.mass_scaling,
                                                             bending_every=args.bending_every))
    except ValueError as err:
        raise SystemExit(f"waves sim: {err}") from None
    geometry = sim.geometry
    rng = np.random.default_rng(args.seed)
    poses = np.broadcast_to(sim.default_object_poses(), (sim.n_envs, 1, 7)).copy()
    poses[1:, 0, :2] += rng.uniform(-0.02, 0.02, size=(sim.n_envs - 1, 2))
    sim.reset(object_poses=poses)
    period = sim._n_steps(args.control_period) * sim.physics_dt
    n_cmd = max(1, int(round(args.duration / period)))
    start = sim.state().object_pos[:, 0].copy()
    print(f"waves sim: {sim.mesh.summary()}")
    print(f"  fabric {fabric.source}; physics dt {sim.physics_dt * 1e3:.2f} ms with "
          f"{sim.substeps} substeps{' (mass scaling)' if args.mass_scaling else ''}, a "
          f"bending impulse every {sim.bending_every}; {sim.n_envs} env(s) on {sim.device}")
    print(f"  wave: amplitude {args.amplitude * 1e3:.1f} mm, wavelength "
          f"{args.wavelength * 1e3:.1f} mm, {args.frequency:g} Hz, heading {args.heading:g} deg")
    heading = math.radians(args.heading)
    # Warm-up step so the one-off kernel compilation is not timed.
    sim.step(sim.read_tips(), 0.0)
    wall = 0.0
    for k in range(n_cmd):
        targets = travelling_wave(geometry, k * period, amplitude=args.amplitude,
                                  wavelength=args.wavelength, heading=heading,
                                  frequency=args.frequency)
        sim.command(np.broadcast_to(targets, (sim.n_envs,) + targets.shape).copy())
        t0 = time.perf_counter()
        sim.wait(period)
        wall += time.perf_counter() - t0
    st = sim.state()
    travel = st.object_pos[:, 0] - start
    simulated = n_cmd * period
    rtf = simulated * sim.n_envs / wall
    per_step = wall / (simulated / sim.physics_dt) * 1e6
    print(f"  simulated {simulated:.2f} s in {wall:.2f} s wall: real-time factor "
          f"{rtf:.1f} (summed over {sim.n_envs} env(s)), {per_step / sim.n_envs:.1f} us per "
          f"{sim.physics_dt * 1e3:.1f} ms step per env")
    for e in range(min(sim.n_envs, 4)):
        d = travel[e] * 1e3
        print(f"  env {e}: object travel dx {d[0]:+.1f} mm, dy {d[1]:+.1f} mm "
              f"(|d| {np.linalg.norm(d[:2]):.1f} mm){'  LOST' if st.lost[e, 0] else ''}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sim_strain.png"
    plot_strain(sim, st, path)
    print(f"  wrote {path}")
    return 0


def plot_strain(sim, st, path) -> None:
    """PNG of env 0's largest fibre strain per triangle (%), tips and the object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    nodes = st.nodes[0]
    strain = np.max(st.triangle_strain[0, :, :2], axis=1) * 100.0
    tri = Triangulation(nodes[:, 0] * 1e3, nodes[:, 1] * 1e3, sim.mesh.triangles)
    fig, ax = plt.subplots(figsize=(7, 6))
    pc = ax.tripcolor(tri, facecolors=strain, cmap="viridis", vmin=min(0.0, strain.min()))
    fig.colorbar(pc, ax=ax, label="largest fibre strain (%)")
    ax.plot(st.tips[0, :, 0] * 1e3, st.tips[0, :, 1] * 1e3, "w.", ms=3)
    if st.object_pos.shape[1]:
        ax.plot(st.object_pos[0, :, 0] * 1e3, st.object_pos[0, :, 1] * 1e3, "r*", ms=12,
                label="object")
        ax.legend(loc="upper right")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"membrane strain at t = {st.time[0]:.2f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
