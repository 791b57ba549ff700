"""``waves field``: apply a field or primitive to the simulated array, print the object's motion.

Also the small open-loop driver the behaviour tests and benchmarks use: ``play`` evaluates
a displacement field of time at a fixed control rate and sends it to any
``control.array.Array`` (simulated or real), recording the tracked objects.

Examples::

    waves field --mode wave --heading 0 --duration 4             # travelling wave, disc
    waves field --mode tilt_x --amplitude 0.1 --object sphere --object-size 0.03
    waves field --mode P0 --heading 30 --object cube --object-size 0.015

The simulator (``membrane_sim``) is imported only inside ``run`` and ``build_scene``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control.fields import (
    MODE_UNITS,
    MODES,
    CyclicField,
    DirectionField,
    EllipticalStroke,
    FourPhaseStroke,
    PhaseField,
    QuasiStaticField,
    lambda_min,
)
from control.kinematics import ArrayGeometry
from control.primitives import CellPrimitives, ring_parabola, ring_tilt

__all__ = ["Trajectory", "add_arguments", "build_field", "build_scene", "play", "resting_pose",
           "run"]

CYCLIC = ("wave", "gait")
RING = ("ring-tilt", "ring-parabola")
CELL = ("P0", "P1", "P2")
ALL_MODES = MODES + CYCLIC + RING + CELL


# --- open-loop driver ------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """What ``play`` recorded.

    times ``(T,)`` s from the start; positions ``(T, n_envs, n_objects, 3)`` m, array frame
    (the first row is before anything was commanded); rho ``(T-1, n_envs)``: the span
    projection's scale per command; lost ``(n_envs, n_objects)`` at the end.
    """

    times: np.ndarray
    positions: np.ndarray
    rho: np.ndarray
    lost: np.ndarray

    @property
    def displacement(self) -> np.ndarray:
        """``(n_envs, n_objects, 3)`` m: end minus start."""
        return self.positions[-1] - self.positions[0]

    def heading(self) -> np.ndarray:
        """``(n_envs, n_objects)`` rad: direction of the in-plane displacement."""
        d = self.displacement
        return np.arctan2(d[..., 1], d[..., 0])

    def speed(self, *, after: float = 0.0) -> np.ndarray:
        """``(n_envs, n_objects)`` m/s: mean in-plane speed from ``after`` s to the end."""
        i = int(np.searchsorted(self.times, after))
        i = min(i, len(self.times) - 2)
        d = self.positions[-1, ..., :2] - self.positions[i, ..., :2]
        return np.linalg.norm(d, axis=-1) / (self.times[-1] - self.times[i])


def play(array, displacement_at: Callable[[float], np.ndarray], *, duration: float,
         control_dt: float = 0.02) -> Trajectory:
    """Send ``neutral + displacement_at(t)`` every ``control_dt`` s for ``duration`` s.

    array: a ``control.array.Array``. displacement_at(t) returns ``(n_tips, 3)`` or
    ``(n_envs, n_tips, 3)`` m, array frame; the array projects every command into the
    connected workspace (``SpanProjection``) before executing it.
    """
    if not (np.isfinite(duration) and duration > 0 and np.isfinite(control_dt)
            and control_dt > 0):
        raise ValueError(f"duration and control_dt must be > 0 (s), got {duration}, "
                         f"{control_dt}")
    n_steps = max(1, int(round(duration / control_dt)))
    neutral = array.neutral_targets()
    objects = array.read_objects()
    positions = [objects.position.copy()]
    times = [0.0]
    rhos = []
    for step in range(n_steps):
        t = step * control_dt
        disp = np.asarray(displacement_at(t), dtype=float)
        rhos.append(np.asarray(array.command(neutral + disp), dtype=float))
        array.wait(control_dt)
        objects = array.read_objects()
        positions.append(objects.position.copy())
        times.append((step + 1) * control_dt)
    return Trajectory(np.array(times), np.stack(positions), np.stack(rhos),
                      np.asarray(objects.lost, dtype=bool))


# --- scene ---------------------------------------------------------------------------
def resting_pose(geometry: ArrayGeometry, half_height: float, xy, *, clearance: float = 0.001,
                 yaw: float = 0.0) -> np.ndarray:
    """``(7,)`` pose (x, y, z m; quaternion w, x, y, z) placing an object of ``half_height``
    (m, lowest point below its centre) just above the neutral surface and dome caps at
    ``xy`` (m, array frame), yawed by ``yaw`` rad."""
    z = geometry.z_neutral + geometry.config.dome_height + half_height + clearance
    return np.array([xy[0], xy[1], z, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def make_object(kind: str, size: float, *, mass: float | None = None):
    """A ``membrane_sim.bodies.RigidObject``: "disc" (diameter ``size`` m, 10 mm thick),
    "cube" (edge ``size``), "sphere" (diameter ``size``). ``mass`` kg (default: a
    density of 500 kg/m^3 for the disc and cube, 300 kg/m^3 for the sphere)."""
    from membrane_sim.bodies import RigidObject

    if kind == "disc":
        return RigidObject.cylinder(size, 0.01, mass_kg=mass, density=None if mass else 500.0,
                                    name="disc")
    if kind == "cube":
        return RigidObject.box(size, mass_kg=mass, density=None if mass else 500.0, name="cube")
    if kind == "sphere":
        return RigidObject.sphere(size, mass_kg=mass, density=None if mass else 300.0,
                                  name="sphere")
    raise ValueError(f"unknown object kind {kind!r}; expected disc, cube or sphere")


def build_scene(geometry: ArrayGeometry, objects, starts, *, n_envs: int = 1,
                device: str = "cpu", divisor: int = 2, settle: float = 0.5, yaw=None,
                config=None):
    """A ``MembraneArraySim`` with ``objects`` resting at ``starts`` and settled.

    objects: list of ``RigidObject``. starts: ``(n_envs, n_objects, 2)`` m (or
    ``(n_objects, 2)`` for every env). settle: seconds held at neutral before returning.
    yaw: optional ``(n_envs, n_objects)`` rad. config: a ``membrane_sim.sim.SimConfig``
    (default: the production settings).
    """
    from membrane_sim.fabric import load_fabric
    from membrane_sim.sim import MembraneArraySim

    starts = np.broadcast_to(np.asarray(starts, dtype=float), (n_envs, len(objects), 2))
    yaw = np.zeros(starts.shape[:2]) if yaw is None else np.broadcast_to(yaw, starts.shape[:2])
    poses = np.stack([np.stack([resting_pose(geometry, obj.half_height, starts[e, j],
                                             yaw=float(yaw[e, j]))
                                for j, obj in enumerate(objects)]) for e in range(n_envs)])
    sim = MembraneArraySim(geometry, load_fabric(), objects=list(objects), n_envs=n_envs,
                           device=device, divisor=divisor, config=config)
    sim.reset(object_poses=poses)
    if settle > 0:
        sim.command(sim.neutral_targets())
        sim.wait(settle)
    return sim


# --- fields from the command line ----------------------------------------------------------
def _default_amplitude(mode: str) -> float:
    return {"heave": 0.01, "tilt_x": 0.1, "tilt_y": 0.1, "parabola": 2.0, "saddle": 2.0,
            "saddle_xy": 2.0, "translation_x": 0.01, "translation_y": 0.01, "dilation": 0.05,
            "rotation": 0.05, "shear": 0.05, "shear_xy": 0.05, "wave": 0.01, "gait": 0.01,
            "ring-tilt": 0.2, "ring-parabola": 10.0}.get(mode, 1.0)


def build_field(args: argparse.Namespace, geometry: ArrayGeometry
                ) -> tuple[Callable[[float], np.ndarray], str]:
    """Turn parsed options into ``displacement_at(t) -> (n_tips, 3)`` m and a description."""
    mode = args.mode
    amp = _default_amplitude(mode) if args.amplitude is None else float(args.amplitude)
    centre = np.asarray(args.centre, dtype=float)
    heading = np.radians(args.heading)
    d_hat = np.array([np.cos(heading), np.sin(heading)])
    if mode in MODES:
        field = QuasiStaticField.from_modes({mode: amp}, centre=centre, direction=d_hat)
        disp = field.displacement(geometry)
        return (lambda t: disp), f"{mode} = {amp:g} {MODE_UNITS[mode]} about {centre} m"
    if mode in CYCLIC:
        stroke_heading = np.radians(args.heading if args.direction is None else args.direction)
        wavelength = (float(lambda_min(heading, geometry)) if args.wavelength is None
                      else float(args.wavelength))
        stroke = (EllipticalStroke(amp, args.height, duty=args.duty) if mode == "wave"
                  else FourPhaseStroke(amp, args.height, duty=args.duty))
        field = CyclicField(stroke, DirectionField("uniform", direction=(
            np.cos(stroke_heading), np.sin(stroke_heading))),
            PhaseField.travelling_wave(geometry, heading=heading, wavelength=wavelength,
                                       fold=args.fold),
            frequency=args.frequency, ramp=args.ramp)
        return ((lambda t: field.displacement(geometry, t)),
                f"{mode}: stroke {amp * 1e3:.1f} x {args.height * 1e3:.1f} mm along "
                f"{np.degrees(stroke_heading):.1f} deg, k at {args.heading:.1f} deg, wavelength "
                f"{wavelength * 1e3:.1f} mm, {args.frequency:g} Hz")
    if mode in RING:
        tip = int(geometry.nearest_tip(centre))
        if mode == "ring-tilt":
            nbrs = geometry.neighbours(tip)
            rel = geometry.lattice_xy[nbrs] - geometry.lattice_xy[tip]
            toward = int(nbrs[np.argmax(rel @ d_hat / np.linalg.norm(rel, axis=1))])
            field = ring_tilt(geometry, tip, toward, slope=amp, ring=args.ring)
            text = f"R_{args.ring}({tip}) tilt {amp:g} m/m toward tip {toward}"
        else:
            field = ring_parabola(geometry, tip, curvature=amp, ring=args.ring)
            text = f"R_{args.ring}({tip}) parabola {amp:g} 1/m"
        disp = field.displacement(geometry)
        return (lambda t: disp), text
    if mode in CELL:
        prims = CellPrimitives(geometry, table=args.primitives)
        cell = int(geometry.cell_at(centre))
        if cell < 0:
            raise SystemExit(f"--centre {centre} m is not inside a cell")
        best, best_cos = None, -2.0
        for key, slot, variant, _target in prims.moves(cell):
            if key != mode:
                continue
            p = prims.get(key, cell, slot, variant)
            if p.a_hat @ d_hat > best_cos + 1e-9:
                best, best_cos = p, float(p.a_hat @ d_hat)
        if best is None:
            raise SystemExit(f"{mode} has no target from cell {cell}")
        disp = best.displacement(geometry, scale=amp)
        return (lambda t: disp), (f"{mode} from cell {cell} to cell {best.target_cell} "
                                  f"({args.primitives} table, scale {amp:g})")
    raise SystemExit(f"unknown --mode {mode!r}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    units = ", ".join(f"{m} {u}" for m, u in MODE_UNITS.items())
    p.add_argument("--mode", choices=ALL_MODES, default="wave",
                   help="field or primitive: a Table I mode, 'wave' (elliptical stroke) or "
                        "'gait' (four-phase stroke) travelling wave, 'ring-tilt', "
                        "'ring-parabola', or a cell primitive P0/P1/P2 (default wave)")
    p.add_argument("--amplitude", type=float, default=None,
                   help=f"mode amplitude: {units}; wave/gait: per-cycle displacement (m); "
                        "ring-tilt: slope (m/m); ring-parabola: curvature (1/m); P0-P2: scale "
                        "of the Table II offsets (fraction, default 1)")
    p.add_argument("--centre", type=float, nargs=2, default=None, metavar=("X", "Y"),
                   help="field centre and object start (m, array frame; default the array "
                        "centre)")
    p.add_argument("--heading", type=float, default=0.0,
                   help="field direction d_hat / wave vector heading / primitive travel "
                        "direction (deg, array frame, default 0)")
    p.add_argument("--direction", type=float, default=None,
                   help="wave/gait: stroke direction d_hat if different from the heading of k "
                        "(deg)")
    p.add_argument("--wavelength", type=float, default=None,
                   help="wave/gait wavelength (m, default lambda_min at the heading)")
    p.add_argument("--fold", action="store_true",
                   help="accept an aliasing wave vector by folding it into the lattice's "
                        "reciprocal hexagon instead of refusing it")
    p.add_argument("--height", type=float, default=0.01,
                   help="wave/gait stroke height, peak to peak (m, default 0.01)")
    p.add_argument("--duty", type=float, default=0.5,
                   help="wave/gait duty ratio, loaded fraction of the cycle (fraction, 0.5)")
    p.add_argument("--frequency", type=float, default=1.0,
                   help="wave/gait stroke frequency (Hz, default 1)")
    p.add_argument("--ramp", type=float, default=0.5,
                   help="wave/gait amplitude ramp-in time (s, default 0.5)")
    p.add_argument("--primitives", choices=("sim", "paper"), default="sim",
                   help="cell primitive table for P0-P2: 'sim' (P2 retuned for this "
                        "simulator, assets/primitives_sim.toml) or 'paper' (Table II as printed)")
    p.add_argument("--ring", type=int, default=1,
                   help="ring order n of ring primitives (count, default 1)")
    p.add_argument("--duration", type=float, default=3.0,
                   help="simulated time the field is applied (s, default 3)")
    p.add_argument("--control-dt", type=float, default=0.02,
                   help="interval between commands (s, default 0.02 = 50 Hz)")
    p.add_argument("--object", choices=("disc", "cube", "sphere"), default="disc",
                   help="object placed at the centre (default disc)")
    p.add_argument("--object-size", type=float, default=0.07,
                   help="object diameter or edge (m, default 0.07)")
    p.add_argument("--object-mass", type=float, default=None,
                   help="object mass (kg, default from a density of 500 kg/m^3)")
    p.add_argument("--n-envs", type=int, default=1, help="parallel environments (count)")
    p.add_argument("--device", default="cpu", help="Warp device: cpu or cuda (default cpu)")
    p.add_argument("--divisor", type=int, default=2,
                   help="membrane node spacing d/divisor (count: 2, 4 or 8; default 2)")
    p.add_argument("--view", action="store_true",
                   help="watch the membrane live in a browser (meshcat), if the visualiser "
                        "is available")


def run(args: argparse.Namespace) -> int:
    geometry = ArrayGeometry.default()
    if args.centre is None:
        args.centre = list(0.5 * (geometry.bounds[0] + geometry.bounds[1]))
    displacement_at, text = build_field(args, geometry)
    obj = make_object(args.object, args.object_size, mass=args.object_mass)
    sim = build_scene(geometry, [obj], np.asarray(args.centre)[None], n_envs=args.n_envs,
                      device=args.device, divisor=args.divisor)
    viewer = None
    if args.view:
        try:
            from membrane_sim import viz
        except ImportError:
            print("--view: the visualiser (membrane_sim.viz) is not available in this build")
        else:
            viewer = getattr(viz, "attach", None)
            viewer = viewer(sim) if callable(viewer) else None
            if viewer is None:
                print("--view: membrane_sim.viz has no attach(sim); running without a view")
    print(f"field: {text}")
    print(f"object: {args.object} {args.object_size * 1e3:.1f} mm at "
          f"({args.centre[0] * 1e3:.1f}, {args.centre[1] * 1e3:.1f}) mm")
    traj = play(sim, displacement_at, duration=args.duration, control_dt=args.control_dt)
    for e in range(args.n_envs):
        d = traj.displacement[e, 0]
        print(f"env {e}: displacement ({d[0] * 1e3:+.1f}, {d[1] * 1e3:+.1f}, "
              f"{d[2] * 1e3:+.1f}) mm, {np.linalg.norm(d[:2]) * 1e3:.1f} mm at "
              f"{np.degrees(traj.heading()[e, 0]):.1f} deg, mean speed "
              f"{traj.speed()[e, 0] * 1e3:.1f} mm/s, ends in cell "
              f"{int(geometry.cell_at(traj.positions[-1, e, 0, :2]))}, min rho "
              f"{traj.rho[:, e].min():.3f}"
              f"{', LOST' if traj.lost[e, 0] else ''}")
    return 0
