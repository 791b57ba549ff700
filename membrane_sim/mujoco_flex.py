"""The paper's training scene in MuJoCo flex, for side-by-side comparison with our solver.

The paper trained its policies on "a MuJoCo flex element at 21.65 mm inter-node distance,
attached to actuated tips modelled as servos with first-order lag ... integrated at 2 kHz"
(paper section 'Training Environment'). This module rebuilds that scene so that
``benchmarks/bench_sim.py`` and ``benchmarks/bench_surface_diff.py`` can compare it with
``membrane_sim.sim.MembraneArraySim`` on the same geometry. ``mujoco`` is an optional
dependency (``pip install making-waves[mujoco]``); it is imported only when a scene is built.

Scene (array frame: x along a row, y across rows, z up; SI units)
-----------------------------------------------------------------
Membrane
    One 2D ``flex``. The mesh is the tip lattice refined by midpoint subdivision: the
    lattice cells (``ArrayGeometry.cells``), plus boundary triangles that square the
    jagged odd-row ends off to the tips' bounding box, are split ``log2(divisor)`` times,
    so the node spacing is ``d / divisor`` (21.65 mm at the default ``divisor=2``) and every
    tip coincides with a node. The footprint is the tips' bounding box, 325 x 263 mm for
    the paper's array (``[membrane].footprint_margin`` is not used: the paper's sheet ends
    at the outermost tips). Each free node is a point-mass body with three world-axis slide
    joints; its mass is a third of the area of each triangle it touches times the areal
    density (lumped mass).
Elasticity
    MuJoCo's continuum flex elasticity (Saint Venant-Kirchhoff, isotropic, linear in the
    Green strain): Young's modulus ``E`` (Pa), Poisson's ratio ``nu``, shell thickness ``t``
    (m), Rayleigh damping (s), ``elastic2d="stretch"`` (a pure membrane of in-plane
    stiffness ``E t``; ``bending=True`` adds Kirchhoff bending ``D = E t^3 / (12 (1 -
    nu^2))``, ``elastic2d="both"``). This is the isotropic linear special case of our
    fabric model: no anisotropy, no stiffening curve, and it resists compression (no
    tension-only rule). Values come from
    ``assets/fabric/nylon_spandex_80_20.toml`` when that file can be read
    (``load_flex_material``), else from ``FlexMaterial``'s defaults (see there).
Tips
    One body per tip with three world-axis slide joints (zero at the neutral tip, so a
    joint position is the tip's displacement from neutral) and one ``position`` actuator per
    joint with ``timeconst = servo_time_constant``: MuJoCo's ``filterexact`` actuator state
    ``act`` follows the command as a first-order lag, ``act(t) = c + (act0 - c) e^{-t/tau}``,
    and a stiff critically damped position servo (``kp`` = ``servo_stiffness``) holds the
    tip on ``act``. The servo adds about ``2 sqrt(m / kp)`` (0.2 ms at the defaults) plus
    one physics step of delay, against ``tau`` = 50 ms; the measured step response stays
    within 3 % of ``1 - exp(-t / tau)`` (tests). The tips are gravity-compensated; the flex vertex
    at each tip is pinned to (lies at the origin of) its tip body, so the membrane's
    reaction loads the servo.
Object
    Optionally one rigid box (edge ``object_edge`` m, mass ``object_mass`` kg) on a free
    joint, starting at rest just above the centre of the footprint, touching the flex
    with Coulomb friction ``friction`` (condim 3).
Physics
    ``timestep`` 0.5 ms (2 kHz, the paper's rate), ``integrator="discrete"``, CG solver
    (the faster of the two MuJoCo allows with flex here; ``solver="Newton"`` selectable),
    elliptic friction cones. MuJoCo 4.0.1's documentation (modeling.rst, 'Deformables')
    says flex elasticity *requires* ``discrete``: ``implicit`` and ``implicitfast`` raise
    an error with it, ``Euler`` integrates it explicitly and "needs sub-millisecond
    timesteps", while under ``discrete`` "1-4 ms is typical". Measured on this scene
    (MuJoCo 4.0.1, 1 s of the benchmark wave with the box): ``implicitfast`` is rejected
    at build; ``Euler`` diverges within 10 ms at 0.5 ms (even with a 500x softer servo)
    and is stable at 0.1 ms; ``discrete`` is stable at 0.5, 1, 2 and 4 ms, the box ending
    within 0.13 mm of the 0.5 ms run at 1 and 2 ms but 8 mm off (sunk into the softened
    contact) at 4 ms. So ``discrete`` is the integrator that makes 2 kHz work, but it is
    not limited to 2 kHz; we run 2 kHz because the paper did.

Public API
----------
``MujocoFlexScene(geometry, *, with_object=True, ...)``: one scene (one ``MjData``), with
``reset()``, ``step(tip_targets (n_tips, 3) m, duration s)``, ``tips()``,
``surface_nodes() -> (n_nodes, 3)``, ``object_pose() -> (pos (3,), quat wxyz (4,))``,
``object_lost()``, ``static_surface(tip_targets, settle_time)``.
``MujocoFlexBatch(geometry, n_envs, ...)``: ``n_envs`` scenes sharing one ``MjModel``, each
with its own ``MjData``, stepped one after the other (MuJoCo's way of batching on the CPU;
``mj_step`` runs single-threaded), with the same methods over a leading ``n_envs`` axis.
``MujocoFlexArray(batch)``: the batch behind ``control.array.Array`` (span projection on
``command``), so fields, primitives and the controller can drive MuJoCo too.
``flex_mesh(geometry, divisor)``: the membrane triangulation used here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from control.array import Array, ObjectStates
from control.kinematics import ArrayGeometry

__all__ = [
    "FlexMaterial",
    "FlexMesh",
    "MujocoFlexArray",
    "MujocoFlexBatch",
    "MujocoFlexScene",
    "MujocoNotInstalled",
    "SimulationDiverged",
    "flex_mesh",
    "import_mujoco",
    "load_flex_material",
]

FABRIC_FILE = "nylon_spandex_80_20.toml"


class MujocoNotInstalled(ImportError):
    """``mujoco`` is an optional dependency and is not importable."""


class SimulationDiverged(FloatingPointError):
    """The MuJoCo state went non-finite or MuJoCo flagged a bad acceleration."""


def import_mujoco():
    """Import ``mujoco`` or raise ``MujocoNotInstalled`` with the install command."""
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MujocoNotInstalled(
            "membrane_sim.mujoco_flex needs the optional 'mujoco' package: "
            "pip install 'making-waves[mujoco]' (or pip install mujoco)"
        ) from exc
    return mujoco


# --------------------------------------------------------------------------------------
# Material
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlexMaterial:
    """Isotropic linear membrane parameters for MuJoCo's flex elasticity (SI units).

    The defaults are what ``load_flex_material`` derives from the embedded
    ``nylon_spandex_80_20.toml`` (so the scene still builds if that file or
    ``membrane_sim.fabric`` is unavailable):

    youngs_modulus: E (Pa). 125 kPa: E t = 50 N/m at 0.4 mm, the mean of the fabric's
        warp and weft initial moduli (60 and 40 N/m, *assumed until calibrated*).
    poisson_ratio: nu (fraction, [0, 0.5)). 0: the fabric model's warp and weft fibre
        families carry independent tensions (no lateral coupling).
    thickness: t (m). 0.4 mm, paper section 'Materials and Methods'.
    areal_density: mass per area (kg/m^2). 200 g/m^2, paper.
    damping: MuJoCo's Rayleigh coefficient (s): damping stress = damping x E t x strain
        rate, so the fabric's fibre strain-rate damping c_d = 0.02 N s/m maps to
        c_d / (E t) = 0.4 ms.
    source: where the numbers came from (printed by the benchmarks).
    """

    youngs_modulus: float = 1.25e5
    poisson_ratio: float = 0.0
    thickness: float = 4.0e-4
    areal_density: float = 0.2
    damping: float = 4.0e-4
    source: str = "FlexMaterial defaults (equivalent of nylon_spandex_80_20.toml)"

    def __post_init__(self) -> None:
        checks = [
            ("youngs_modulus", self.youngs_modulus > 0, "Pa, > 0"),
            ("poisson_ratio", 0 <= self.poisson_ratio < 0.5, "fraction, in [0, 0.5)"),
            ("thickness", self.thickness > 0, "m, > 0"),
            ("areal_density", self.areal_density > 0, "kg/m^2, > 0"),
            ("damping", self.damping >= 0, "s, >= 0"),
        ]
        for name, ok, unit in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f"FlexMaterial.{name}: expected a number in {unit}, got {value!r}")

    @property
    def membrane_stiffness(self) -> float:
        """E t (N/m): the in-plane stiffness of the sheet."""
        return self.youngs_modulus * self.thickness

    @classmethod
    def from_fabric(cls, fabric) -> "FlexMaterial":
        """The isotropic equivalent of a ``membrane_sim.fabric.FabricModel``.

        Isotropic fabrics map exactly (E t, nu). Orthotropic ones take E t = the mean
        of the warp and weft initial (small-strain) moduli and nu = 0; their stiffening
        curve, shear response and tension-only rule have no MuJoCo counterpart. Damping:
        c_d / (E t) (s). Bending is not carried over (see ``MujocoFlexBatch(bending=...)``).
        """
        if fabric.kind == "isotropic":
            et, nu = fabric.youngs_modulus_times_thickness, fabric.poisson_ratio
        else:
            et = 0.5 * (fabric.warp.initial_modulus + fabric.weft.initial_modulus)
            nu = 0.0
        return cls(youngs_modulus=et / fabric.thickness, poisson_ratio=max(0.0, nu),
                   thickness=fabric.thickness, areal_density=fabric.areal_density,
                   damping=fabric.strain_rate_damping / et,
                   source=f"isotropic equivalent of {fabric.source} ({fabric.kind})")

    def to_fabric(self):
        """The same material as our solver's isotropic linear ``FabricModel`` (no
        pretension, no air drag, no bending), for like-for-like comparisons."""
        from membrane_sim.fabric import FabricModel

        et = self.membrane_stiffness
        return FabricModel.isotropic_linear(
            et, poisson_ratio=self.poisson_ratio, areal_density=self.areal_density,
            thickness=self.thickness, strain_rate_damping=self.damping * et,
            air_damping=0.0, bending_stiffness=0.0)


def load_flex_material(path: str | Path | None = None) -> FlexMaterial:
    """Isotropic flex parameters matching a fabric file (default: the embedded nylon-spandex).

    Loads the file with ``membrane_sim.fabric.load_fabric`` (errors name key and unit) and
    converts it with ``FlexMaterial.from_fabric``. With ``path=None`` and the fabric
    module or file unavailable, returns ``FlexMaterial()`` (the same numbers, with
    ``source`` saying why).
    """
    try:
        from membrane_sim.fabric import load_fabric
    except ImportError as exc:
        if path is not None:
            raise
        return FlexMaterial(source=f"FlexMaterial defaults (membrane_sim.fabric: {exc})")
    if path is None:
        from control.config import asset_path

        if not asset_path("fabric", FABRIC_FILE).is_file():
            return FlexMaterial(source=f"FlexMaterial defaults ({FABRIC_FILE} not found)")
    return FlexMaterial.from_fabric(load_fabric(path))


# --------------------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlexMesh:
    """Membrane triangulation over the tips' bounding box (array frame, m).

    rest_xy: ``(n_nodes, 2)`` m, node positions in the flat rest sheet.
    triangles: ``(n_triangles, 3)`` int, counter-clockwise seen from +z.
    tip_nodes: ``(n_tips,)`` int, the node each tip is bonded to.
    node_mass: ``(n_nodes,)`` kg per unit areal density (i.e. lumped area, m^2).
    spacing: nominal node spacing (m), ``pitch / divisor``.
    """

    rest_xy: np.ndarray
    triangles: np.ndarray
    tip_nodes: np.ndarray
    node_area: np.ndarray
    spacing: float

    @property
    def n_nodes(self) -> int:
        return int(self.rest_xy.shape[0])

    @property
    def free_nodes(self) -> np.ndarray:
        """Indices of nodes not bonded to a tip."""
        mask = np.ones(self.n_nodes, dtype=bool)
        mask[self.tip_nodes] = False
        return np.flatnonzero(mask)


def _zip_rows(lower: np.ndarray, upper: np.ndarray, points: np.ndarray
              ) -> list[tuple[int, int, int]]:
    """Triangulate the strip between two rows of point indices sorted by x (ccw triangles).

    At each step the shorter of the two candidate diagonals is taken, which reproduces
    the lattice cells between two tip rows and squares off the ends of the strip.
    """
    tris = []
    i, j = 0, 0
    while i < len(lower) - 1 or j < len(upper) - 1:
        advance_lower = j == len(upper) - 1
        if not advance_lower and i < len(lower) - 1:
            d_lower = np.linalg.norm(points[lower[i + 1]] - points[upper[j]])
            d_upper = np.linalg.norm(points[upper[j + 1]] - points[lower[i]])
            advance_lower = d_lower < d_upper
        if advance_lower:
            tris.append((lower[i], lower[i + 1], upper[j]))
            i += 1
        else:
            tris.append((lower[i], upper[j + 1], upper[j]))
            j += 1
    return tris


def flex_mesh(geometry: ArrayGeometry, divisor: int = 2) -> FlexMesh:
    """Tip lattice refined to spacing ``pitch / divisor`` over the tips' bounding box.

    ``divisor`` is a power of two (1, 2, 4, 8). Coarse points are the tips plus, on rows
    that stop short of the bounding box (odd-row offset), one boundary point at the box
    edge; consecutive rows are zipped into triangles, and each triangle is split into four
    at its edge midpoints ``log2(divisor)`` times (shared midpoints are merged).
    """
    if divisor < 1 or divisor & (divisor - 1):
        raise ValueError(f"divisor must be a power of two (1, 2, 4, 8), got {divisor!r}")
    xy = geometry.lattice_xy
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    tol = 1e-9 * geometry.pitch
    points = [p for p in xy]
    rows = []
    for r in range(geometry.n_rows):
        idx = list(np.flatnonzero(geometry.col_row[:, 1] == r))
        idx.sort(key=lambda k: xy[k, 0])
        y = xy[idx[0], 1]
        if xy[idx[0], 0] > lo[0] + tol:
            points.append(np.array([lo[0], y]))
            idx.insert(0, len(points) - 1)
        if xy[idx[-1], 0] < hi[0] - tol:
            points.append(np.array([hi[0], y]))
            idx.append(len(points) - 1)
        rows.append(np.array(idx))
    pts = np.array(points, dtype=float)
    tris = []
    for r in range(geometry.n_rows - 1):
        tris.extend(_zip_rows(rows[r], rows[r + 1], pts))
    tris = np.array(tris, dtype=np.int64).reshape(-1, 3)

    levels = int(round(math.log2(divisor)))
    for _ in range(levels):
        pts, tris = _subdivide(pts, tris)

    area = _triangle_areas(pts, tris)
    if np.any(area <= 0):
        raise ValueError("flex_mesh: degenerate or clockwise triangle (bad lattice config)")
    node_area = np.zeros(len(pts))
    np.add.at(node_area, tris.reshape(-1), np.repeat(area / 3.0, 3))
    return FlexMesh(rest_xy=pts, triangles=tris, tip_nodes=np.arange(geometry.n_tips),
                    node_area=node_area, spacing=geometry.pitch / divisor)


def _subdivide(pts: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at its edge midpoints (midpoints shared by edges)."""
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    unique, inverse = np.unique(key, axis=0, return_inverse=True)
    mid_index = len(pts) + inverse.reshape(3, -1).T  # (n_tri, 3): midpoints of e01, e12, e20
    new_pts = np.concatenate([pts, 0.5 * (pts[unique[:, 0]] + pts[unique[:, 1]])])
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    m01, m12, m20 = mid_index[:, 0], mid_index[:, 1], mid_index[:, 2]
    new_tris = np.concatenate([
        np.stack([a, m01, m20], 1), np.stack([m01, b, m12], 1),
        np.stack([m20, m12, c], 1), np.stack([m01, m12, m20], 1),
    ])
    return new_pts, new_tris


def _triangle_areas(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Signed areas (m^2), positive for counter-clockwise triangles."""
    p0, p1, p2 = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    u, v = p1 - p0, p2 - p0
    return 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


# --------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------
def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


class MujocoFlexBatch:
    """``n_envs`` copies of the MuJoCo flex scene: one ``MjModel``, one ``MjData`` each.

    Arguments (SI units; ``None`` takes the value from ``geometry.config`` or the fabric):
      geometry: the array (default ``ArrayGeometry.default()``, the paper's 8 x 8).
      n_envs: number of independent scenes.
      with_object: add the rigid box.
      object_edge: box edge (m); object_mass: box mass (kg); friction: Coulomb coefficient
        between box and membrane (fraction).
      youngs (Pa), thickness (m), density (areal, kg/m^2), poisson (fraction),
        damping (Rayleigh, s): override ``material`` (default ``load_flex_material()``).
      timestep: physics step (s), 0.5 ms = the paper's 2 kHz.
      integrator: MuJoCo integrator name; only "discrete" and "Euler" accept flex
        elasticity.
      divisor: mesh spacing pitch / divisor (2 -> 21.65 mm, the paper's).
      servo_time_constant: first-order lag of each tip (s), default the array config's.
      servo_stiffness: position servo gain holding a tip on its filtered target (N/m).
      tip_mass: mass of each tip body (kg).
      flex_radius: collision radius of the membrane triangles (m); the contact surface is
        this far above the mid-surface the nodes describe.
      solver: MuJoCo constraint solver, "CG" (default) or "Newton". On this scene CG
        steps the box-on-membrane case about twice as fast as Newton (box at rest:
        0.8-0.95 ms against 1.5-2.4 ms per step, MuJoCo 4.0.1, one core; the 2 s wave
        trajectories agree to 0.13 mm) and equally fast without the box, so the
        comparison uses MuJoCo's faster setting.
      solver_tolerance, solver_iterations: the solver's tolerance and iteration cap.
      bending: add MuJoCo's Kirchhoff shell bending (``elastic2d="both"``); off by default
        (``"stretch"``, a pure membrane): at 0.4 mm the plate rigidity is negligible next to
        the membrane tension, and the hinge terms more than double MuJoCo's step cost.
    """

    def __init__(
        self,
        geometry: ArrayGeometry | None = None,
        n_envs: int = 1,
        *,
        with_object: bool = True,
        object_edge: float = 0.05,
        object_mass: float = 0.05,
        friction: float = 0.4,
        material: FlexMaterial | None = None,
        youngs: float | None = None,
        thickness: float | None = None,
        density: float | None = None,
        poisson: float | None = None,
        damping: float | None = None,
        timestep: float = 5e-4,
        integrator: str = "discrete",
        divisor: int = 2,
        servo_time_constant: float | None = None,
        servo_stiffness: float = 1.0e6,
        tip_mass: float = 0.01,
        flex_radius: float = 1.0e-3,
        solver: str = "CG",
        solver_tolerance: float = 1e-6,
        solver_iterations: int = 100,
        bending: bool = False,
    ):
        mujoco = import_mujoco()
        self._mujoco = mujoco
        self.geometry = geometry if geometry is not None else ArrayGeometry.default()
        if not (isinstance(n_envs, int) and n_envs >= 1):
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        for name, value in [("object_edge (m)", object_edge), ("object_mass (kg)", object_mass),
                            ("timestep (s)", timestep), ("servo_stiffness (N/m)", servo_stiffness),
                            ("tip_mass (kg)", tip_mass), ("flex_radius (m)", flex_radius)]:
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value!r}")
        if not (math.isfinite(friction) and friction >= 0):
            raise ValueError(f"friction must be >= 0, got {friction!r}")
        material = material if material is not None else load_flex_material()
        overrides = {k: v for k, v in [("youngs_modulus", youngs), ("thickness", thickness),
                                       ("areal_density", density), ("poisson_ratio", poisson),
                                       ("damping", damping)] if v is not None}
        if overrides:
            material = replace(material, **overrides,
                               source=material.source + f"; overridden: {', '.join(overrides)}")
        self.material = material
        self.n_envs = n_envs
        self.with_object = with_object
        self.object_edge = float(object_edge)
        self.object_mass = float(object_mass)
        self.friction = float(friction)
        self.timestep = float(timestep)
        self.integrator = integrator
        if solver not in ("CG", "Newton"):
            raise ValueError(f"solver must be 'CG' or 'Newton' (flex supports no other), "
                             f"got {solver!r}")
        self.solver = solver
        self.servo_time_constant = float(servo_time_constant if servo_time_constant is not None
                                         else self.geometry.config.servo_time_constant)
        if not (math.isfinite(self.servo_time_constant) and self.servo_time_constant > 0):
            raise ValueError("servo_time_constant must be positive (s)")
        self.servo_stiffness = float(servo_stiffness)
        self.tip_mass = float(tip_mass)
        self.flex_radius = float(flex_radius)
        self.bending = bool(bending)
        self.mesh = flex_mesh(self.geometry, divisor)
        self.neutral_tips = self.geometry.neutral_tips.copy()
        self.z_neutral = float(self.geometry.z_neutral)

        self.xml = self._build_xml(solver_tolerance, solver_iterations)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as exc:
            raise ValueError(f"MuJoCo rejected the flex scene: {exc}") from exc
        self._index_model()
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        self.reset()

    # --- model construction -----------------------------------------------------------
    def _build_xml(self, tolerance: float, iterations: int) -> str:
        mesh, mat, geo = self.mesh, self.material, self.geometry
        n_tips = geo.n_tips
        lines = [
            '<mujoco model="making_waves_flex">',
            '  <compiler autolimits="true"/>',
            f'  <option timestep="{self.timestep:.9g}" integrator="{self.integrator}" '
            f'solver="{self.solver}" cone="elliptic" tolerance="{tolerance:.3g}" '
            f'iterations="{int(iterations)}" gravity="0 0 -9.81"/>',
            '  <worldbody>',
        ]
        # Tip bodies: three world-axis slides, gravity compensated, zero at neutral.
        for k in range(n_tips):
            p = self.neutral_tips[k]
            lines += [
                f'    <body name="tip{k}" pos="{_fmt(p)}" gravcomp="1">',
                f'      <inertial pos="0 0 0" mass="{self.tip_mass:.9g}" '
                f'diaginertia="1e-6 1e-6 1e-6"/>',
                f'      <joint name="tip{k}_x" type="slide" axis="1 0 0"/>',
                f'      <joint name="tip{k}_y" type="slide" axis="0 1 0"/>',
                f'      <joint name="tip{k}_z" type="slide" axis="0 0 1"/>',
                '    </body>',
            ]
        free = mesh.free_nodes
        for n in free:
            m = max(mesh.node_area[n] * mat.areal_density, 1e-9)
            inertia = m * 1e-6
            lines += [
                f'    <body name="node{n}" pos="{_fmt([*mesh.rest_xy[n], self.z_neutral])}">',
                f'      <inertial pos="0 0 0" mass="{m:.9g}" '
                f'diaginertia="{inertia:.3g} {inertia:.3g} {inertia:.3g}"/>',
                '      <joint type="slide" axis="1 0 0"/>',
                '      <joint type="slide" axis="0 1 0"/>',
                '      <joint type="slide" axis="0 0 1"/>',
                '    </body>',
            ]
        if self.with_object:
            half = 0.5 * self.object_edge
            centre = self._object_start()
            lines += [
                f'    <body name="object" pos="{_fmt(centre)}">',
                '      <freejoint name="object_free"/>',
                f'      <geom name="object_geom" type="box" size="{_fmt([half] * 3)}" '
                f'mass="{self.object_mass:.9g}" friction="{self.friction:.6g} 0.005 0.0001" '
                'contype="1" conaffinity="1" condim="3"/>',
                '    </body>',
            ]
        lines.append('  </worldbody>')
        # The flex: vertex v lives at the origin of its body (tip body or node body).
        bodies = [f"node{n}" for n in range(mesh.n_nodes)]
        for k, n in enumerate(mesh.tip_nodes):
            bodies[n] = f"tip{k}"
        elements = " ".join(str(int(i)) for i in mesh.triangles.ravel())
        lines += [
            '  <deformable>',
            f'    <flex name="membrane" dim="2" radius="{self.flex_radius:.9g}" '
            f'body="{" ".join(bodies)}" element="{elements}">',
            f'      <contact selfcollide="none" contype="1" conaffinity="1" '
            f'condim="3" friction="{self.friction:.6g} 0.005 0.0001"/>',
            f'      <elasticity young="{mat.youngs_modulus:.9g}" poisson="{mat.poisson_ratio:.9g}" '
            f'thickness="{mat.thickness:.9g}" damping="{mat.damping:.9g}" '
            f'elastic2d="{"both" if self.bending else "stretch"}"/>',
            '    </flex>',
            '  </deformable>',
            '  <actuator>',
        ]
        for k in range(n_tips):
            for axis in "xyz":
                lines.append(
                    f'    <position name="servo{k}_{axis}" joint="tip{k}_{axis}" '
                    f'kp="{self.servo_stiffness:.9g}" dampratio="1" '
                    f'timeconst="{self.servo_time_constant:.9g}"/>')
        lines += ['  </actuator>', '</mujoco>']
        return "\n".join(lines)

    def _object_start(self) -> np.ndarray:
        """Box centre at rest start (m): centre of the footprint, 2 mm above the fabric."""
        lo, hi = self.mesh.rest_xy.min(axis=0), self.mesh.rest_xy.max(axis=0)
        z = self.z_neutral + self.flex_radius + 0.5 * self.object_edge + 0.002
        return np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), z])

    def _index_model(self) -> None:
        mujoco, m = self._mujoco, self.model
        n_tips = self.geometry.n_tips
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"tip{k}_{a}")
               for k in range(n_tips) for a in "xyz"]
        self._tip_qpos = np.array([m.jnt_qposadr[j] for j in jid]).reshape(n_tips, 3)
        self._tip_dof = np.array([m.jnt_dofadr[j] for j in jid]).reshape(n_tips, 3)
        self._tip_body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"tip{k}")
                                   for k in range(n_tips)])
        aid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo{k}_{a}")
               for k in range(n_tips) for a in "xyz"]
        self._ctrl = np.array(aid).reshape(n_tips, 3)
        self._act = np.array([m.actuator_actadr[a] for a in aid]).reshape(n_tips, 3)
        free = self.mesh.free_nodes
        node_bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"node{n}") for n in free]
        node_joint = np.array([m.body_jntadr[b] for b in node_bodies])
        self._node_qpos = (np.array([m.jnt_qposadr[j] for j in node_joint])[:, None]
                           + np.arange(3))  # (n_free, 3): the three slides of each node
        self._node_dof = (np.array([m.jnt_dofadr[j] for j in node_joint])[:, None]
                          + np.arange(3))
        self._free_nodes = free
        flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "membrane")
        self._vert_adr = int(m.flex_vertadr[flex])
        if int(m.flex_vertnum[flex]) != self.mesh.n_nodes:
            raise RuntimeError("MuJoCo flex vertex count differs from the mesh")
        if self.with_object:
            self._object_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")
            self._object_qpos = int(m.jnt_qposadr[j])
            self._object_dof = int(m.jnt_dofadr[j])
        self._bad_warnings = [int(mujoco.mjtWarning.mjWARN_BADQACC),
                              int(mujoco.mjtWarning.mjWARN_BADQPOS),
                              int(mujoco.mjtWarning.mjWARN_BADQVEL)]

    # --- properties ---------------------------------------------------------------------
    @property
    def n_tips(self) -> int:
        return self.geometry.n_tips

    @property
    def n_nodes(self) -> int:
        return self.mesh.n_nodes

    @property
    def time(self) -> np.ndarray:
        """``(n_envs,)`` s, simulated time of each env since its reset."""
        return np.array([d.time for d in self.datas])

    # --- state setting --------------------------------------------------------------------
    def _check_env_ids(self, env_ids) -> list[int]:
        if env_ids is None:
            return list(range(self.n_envs))
        ids = [int(e) for e in np.atleast_1d(env_ids)]
        for e in ids:
            if not 0 <= e < self.n_envs:
                raise IndexError(f"env id {e} outside [0, {self.n_envs})")
        return ids

    def _tip_array(self, tip_targets, name: str = "tip_targets") -> np.ndarray:
        t = np.asarray(tip_targets, dtype=float)
        if t.shape == (self.n_tips, 3):
            t = np.broadcast_to(t, (self.n_envs, self.n_tips, 3))
        if t.shape != (self.n_envs, self.n_tips, 3):
            raise ValueError(f"{name} must have shape ({self.n_envs}, {self.n_tips}, 3) or "
                             f"({self.n_tips}, 3) (m, array frame), got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"{name} contains NaN or inf")
        return t

    def reset(self, env_ids=None, *, tip_positions=None, object_position=None) -> None:
        """Reset envs (default all) to rest: tips at ``tip_positions`` (default neutral;
        ``(n_tips, 3)`` or ``(n_envs, n_tips, 3)`` m), servos settled there (no lag
        transient), membrane nodes interpolated between the tips, object at rest at
        ``object_position`` (3,) m (default just above the footprint centre)."""
        mujoco = self._mujoco
        ids = self._check_env_ids(env_ids)
        tips = self._tip_array(self.neutral_tips if tip_positions is None else tip_positions,
                               "tip_positions")
        for e in ids:
            d = self.datas[e]
            mujoco.mj_resetData(self.model, d)
            self._place(d, tips[e])
            if self.with_object:
                pos = self._object_start() if object_position is None else np.asarray(
                    object_position, dtype=float)
                if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                    raise ValueError("object_position must be a finite (3,) vector (m)")
                d.qpos[self._object_qpos:self._object_qpos + 3] = pos
                d.qpos[self._object_qpos + 3:self._object_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
            mujoco.mj_forward(self.model, d)

    def _place(self, d, tips: np.ndarray) -> None:
        """Put the tips at ``tips`` (n_tips, 3) with settled servos, nodes interpolated."""
        disp = tips - self.neutral_tips
        d.qpos[self._tip_qpos] = disp
        d.act[self._act] = disp
        d.ctrl[self._ctrl] = disp
        d.qvel[self._tip_dof] = 0.0
        # Free nodes: displacement interpolated linearly over the tip lattice (nearest tip
        # outside it), a smooth start for static settles.
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        xy = self.geometry.lattice_xy
        free_xy = self.mesh.rest_xy[self._free_nodes]
        lin = LinearNDInterpolator(xy, disp)(free_xy)
        near = NearestNDInterpolator(xy, disp)(free_xy)
        node_disp = np.where(np.isfinite(lin), lin, near)
        d.qpos[self._node_qpos] = node_disp
        d.qvel[self._node_dof] = 0.0

    # --- stepping ---------------------------------------------------------------------
    def n_steps(self, duration: float) -> int:
        """Physics steps in ``duration`` s; it must be a whole number of timesteps."""
        n = int(round(duration / self.timestep))
        if n < 0 or abs(n * self.timestep - duration) > 1e-9 * max(1.0, duration):
            raise ValueError(f"duration {duration!r} s is not a non-negative multiple of the "
                             f"timestep {self.timestep} s")
        return n

    def step(self, tip_targets, duration: float) -> None:
        """Hold tip targets ``(n_envs, n_tips, 3)`` (or ``(n_tips, 3)``, shared) m, array
        frame, for ``duration`` s (a multiple of ``timestep``). Each tip lags toward its
        target with the servo time constant. Raises ``SimulationDiverged`` naming the env
        and time if the state goes non-finite or MuJoCo flags a bad acceleration."""
        targets = self._tip_array(tip_targets)
        n = self.n_steps(duration)
        mujoco, m = self._mujoco, self.model
        disp = targets - self.neutral_tips
        for e, d in enumerate(self.datas):
            d.ctrl[self._ctrl] = disp[e]
            before = [int(d.warning[w].number) for w in self._bad_warnings]
            if n:
                mujoco.mj_step(m, d, nstep=n)
            after = [int(d.warning[w].number) for w in self._bad_warnings]
            if after != before or not np.all(np.isfinite(d.qpos)):
                raise SimulationDiverged(
                    f"MuJoCo flex scene diverged in env {e} before t = {d.time:.4f} s "
                    f"(step {int(round(d.time / self.timestep))}): bad qacc/qpos/qvel")

    def static_surface(self, tip_targets, settle_time: float = 2.0, *,
                       env_ids=None) -> np.ndarray:
        """Settle the membrane with tips held at ``tip_targets`` and return its nodes.

        Tips are placed at the targets directly (no servo transient), nodes start
        interpolated between them, the object (if any) at its start pose, and the scene
        runs ``settle_time`` s. Returns ``(n_envs, n_nodes, 3)`` m, array frame.
        """
        targets = self._tip_array(tip_targets)
        self.reset(env_ids, tip_positions=targets)
        self.step(targets, settle_time)
        return self.surface_nodes()

    # --- reading --------------------------------------------------------------------------
    def surface_nodes(self) -> np.ndarray:
        """``(n_envs, n_nodes, 3)`` m, membrane node positions (mid-surface), array frame;
        node order is ``self.mesh``'s (tips first: node k is tip k)."""
        a, b = self._vert_adr, self._vert_adr + self.n_nodes
        return np.stack([d.flexvert_xpos[a:b].copy() for d in self.datas])

    def tips(self) -> np.ndarray:
        """``(n_envs, n_tips, 3)`` m, tip positions, array frame."""
        return np.stack([d.xpos[self._tip_body].copy() for d in self.datas])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position ``(n_envs, 3)`` m, quaternion ``(n_envs, 4)`` wxyz), array frame."""
        if not self.with_object:
            raise RuntimeError("this scene was built with with_object=False")
        b = self._object_body
        pos = np.stack([d.xpos[b].copy() for d in self.datas])
        quat = np.stack([d.xquat[b].copy() for d in self.datas])
        return pos, quat

    def object_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """(linear ``(n_envs, 3)`` m/s, angular ``(n_envs, 3)`` rad/s) of the object."""
        if not self.with_object:
            raise RuntimeError("this scene was built with with_object=False")
        a = self._object_dof
        lin = np.stack([d.qvel[a:a + 3].copy() for d in self.datas])
        ang = np.stack([d.qvel[a + 3:a + 6].copy() for d in self.datas])
        return lin, ang

    def object_lost(self) -> np.ndarray:
        """``(n_envs,)`` bool: the object's centre left the footprint (in plane) or fell
        more than one object edge below the lowest tip."""
        pos, _ = self.object_pose()
        lo, hi = self.mesh.rest_xy.min(axis=0), self.mesh.rest_xy.max(axis=0)
        outside = np.any((pos[:, :2] < lo) | (pos[:, :2] > hi), axis=1)
        floor = self.tips()[..., 2].min(axis=1) - self.object_edge
        return outside | (pos[:, 2] < floor)


class MujocoFlexScene:
    """One MuJoCo flex scene (the paper's training scene): see the module docstring.

    ``MujocoFlexScene(geometry, *, with_object=True, object_edge=0.05, object_mass=0.05,
    youngs=..., thickness=..., density=..., timestep=5e-4, ...)``: all keyword arguments
    of ``MujocoFlexBatch`` are accepted; ``density`` is the areal density (kg/m^2).
    Arrays have no env axis here: tips ``(n_tips, 3)``, nodes ``(n_nodes, 3)``.
    """

    def __init__(self, geometry: ArrayGeometry | None = None, **kwargs):
        if "n_envs" in kwargs:
            raise TypeError("MujocoFlexScene is one env; use MujocoFlexBatch for n_envs")
        self.batch = MujocoFlexBatch(geometry, 1, **kwargs)

    def __getattr__(self, name):  # geometry, mesh, material, model, timestep, ...
        if name == "batch":
            raise AttributeError(name)
        return getattr(self.batch, name)

    @property
    def data(self):
        """The scene's ``mujoco.MjData``."""
        return self.batch.datas[0]

    def reset(self, *, tip_positions=None, object_position=None) -> None:
        """Back to rest (see ``MujocoFlexBatch.reset``)."""
        self.batch.reset(tip_positions=tip_positions, object_position=object_position)

    def step(self, tip_targets, duration: float) -> None:
        """Hold ``tip_targets (n_tips, 3)`` m for ``duration`` s (multiple of timestep)."""
        self.batch.step(np.asarray(tip_targets, dtype=float)[None], duration)

    def static_surface(self, tip_targets, settle_time: float = 2.0) -> np.ndarray:
        """``(n_nodes, 3)`` m: nodes after settling ``settle_time`` s at ``tip_targets``."""
        return self.batch.static_surface(np.asarray(tip_targets, dtype=float)[None],
                                         settle_time)[0]

    def surface_nodes(self) -> np.ndarray:
        """``(n_nodes, 3)`` m, membrane nodes, array frame (node k < n_tips is tip k)."""
        return self.batch.surface_nodes()[0]

    def tips(self) -> np.ndarray:
        """``(n_tips, 3)`` m, tip positions."""
        return self.batch.tips()[0]

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position ``(3,)`` m, quaternion ``(4,)`` wxyz) of the box."""
        pos, quat = self.batch.object_pose()
        return pos[0], quat[0]

    def object_lost(self) -> bool:
        return bool(self.batch.object_lost()[0])

    @property
    def time(self) -> float:
        return float(self.batch.time[0])


class MujocoFlexArray(Array):
    """The MuJoCo flex scene behind ``control.array.Array``, so the same controllers,
    fields and primitives that drive our simulator and the hardware can drive it.

    ``command`` passes targets through ``control.projection.SpanProjection`` (workspace
    clamp + span scaling, as on the hardware) and holds them; ``wait(duration)`` steps
    every env for ``duration`` s (a multiple of the timestep). One tracked object (the
    box) when the batch was built with it, none otherwise; yaw is the rotation of the
    box's x axis about +z (rad).
    """

    def __init__(self, batch: MujocoFlexBatch):
        from control.projection import SpanProjection

        self.batch = batch
        self.geometry = batch.geometry
        self._projection = SpanProjection(batch.geometry)
        self._targets = self.neutral_targets()

    @property
    def n_envs(self) -> int:
        return self.batch.n_envs

    def command(self, tip_targets: np.ndarray) -> np.ndarray:
        """Project and hold ``tip_targets (n_envs, n_tips, 3)`` m; returns rho ``(n_envs,)``."""
        t = np.asarray(tip_targets, dtype=float)
        if t.shape != (self.n_envs, self.geometry.n_tips, 3):
            raise ValueError(f"tip_targets must be ({self.n_envs}, {self.geometry.n_tips}, 3) "
                             f"m, got {t.shape}")
        result = self._projection(t)
        self._targets = np.array(result.tips, dtype=float)
        return np.asarray(result.rho, dtype=float)

    def wait(self, duration: float) -> None:
        self.batch.step(self._targets, duration)

    def read_tips(self) -> np.ndarray:
        return self.batch.tips()

    def read_objects(self) -> ObjectStates:
        n = self.n_envs
        if not self.batch.with_object:
            return ObjectStates(position=np.zeros((n, 0, 3)), yaw=np.zeros((n, 0)),
                                lost=np.zeros((n, 0), dtype=bool))
        pos, quat = self.batch.object_pose()
        w, x, y, z = quat.T
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return ObjectStates(position=pos[:, None, :], yaw=yaw[:, None],
                            lost=self.batch.object_lost()[:, None])

    def stop(self) -> None:
        """Hold the tips where they are now."""
        self._targets = self.batch.tips()
