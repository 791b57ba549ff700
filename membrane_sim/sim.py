"""The batched membrane-array scene: ``n_envs`` identical arrays in one set of Warp arrays.

Data flow per ``step(tip_targets, duration)``::

    tip targets (n_envs, n_tips, 3) m --> held targets (device)
      --> [kernels.simulate_fused: one thread per env, all substeps]   (CPU)
          or [per-substep parallel kernels, one CUDA graph per step]    (CUDA)
      --> status check (raise on a non-finite / runaway env)
      --> state(): numpy snapshot (tips, nodes, strains, objects, lost, time)

Time stepping: ``physics_dt`` (0.5 ms = 2 kHz, the paper's rate) is split into
``substeps`` substeps (``SimConfig.substeps``; ``None`` derives the smallest count that
satisfies the explicit stability bound ``dt_sub <= safety * 2 / omega_max`` for the
stiffest fabric state, the sheet stretched to the 70 % strain limit everywhere, with
``omega_max`` from a power iteration on the simulator's own forces, plus contact
stiffness; see ``_stability_dt``; for the default fabric this gives 2 substeps at d/2,
4 at d/4 and 9 at d/8, checked stable up to ~80 % local strain). ``duration``
of a ``step`` must be a whole number of physics steps.

``SimConfig(mass_scaling=True)`` instead takes one substep per physics step at any mesh and
raises the inertia of each node whose Gershgorin stiffness bound would make that step
unstable (see ``kernels``). It is not the default: in the standard scene it touches about
40 % of the nodes (mean inertia 1.3x the mass), because a power iteration shows one
explicit 0.5 ms step is genuinely unstable there (lambda_max(M^-1 K) = 3.6e7 1/s^2 >
(2/0.5 ms)^2); ``SimState.node_inertia_scale`` reports what it did.

Frames and units: array frame, SI. Object orientation quaternions are ``(w, x, y, z)``
at this API (Warp stores ``(x, y, z, w)`` internally).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np

from control.array import Array, ObjectStates
from control.kinematics import ArrayGeometry
from membrane_sim.bodies import RigidObject
from membrane_sim.fabric import FabricModel, load_fabric
from membrane_sim.mesh import MembraneMesh

__all__ = ["MembraneArraySim", "SimConfig", "SimState", "SimulationError", "membrane_forces"]


class SimulationError(RuntimeError):
    """The simulation went non-finite or exploded; the message names env and step."""


@dataclass(frozen=True)
class SimConfig:
    """Solver settings (SI). Defaults are the production settings every demo and
    benchmark uses.

    physics_dt: s, the physics (control-visible) step; 0.5 ms is the paper's 2 kHz.
    substeps: substeps per physics step; None = 1 with mass scaling, else derived from
        the explicit stability bound.
    mass_scaling: selective mass scaling (see the module docstring): a free node whose
        Gershgorin stiffness bound makes the explicit update unstable at the substep
        gets the smallest extra inertia that restores stability, so the integrator is
        stable at any strain. False: the plain explicit update at derived substeps.
    stability_safety: fraction of the explicit stability limit used (derived substeps,
        and the mass-scaling threshold ``dt^2 K / (4 safety^2)``).
    bending_every: substeps per bending impulse (the soft, linear bending force is applied
        as ``bending_every`` times its value on one substep in that many, see
        ``kernels``); None derives the largest divisor of ``substeps`` with
        ``omega_b * bending_every * dt <= bending_interval_bound``, ``omega_b^2`` the largest
        Gershgorin bound of the bending stiffness over the node mass (1 = every substep).
    bending_interval_bound: rad, the bound on ``omega_b`` times the impulse interval (derived
        ``bending_every``).
    gravity: m/s^2, array frame.
    contact_stiffness: N/m^3, contact pressure per metre of penetration.
    contact_damping: N s/m^3, contact pressure per m/s of approach speed.
    friction: Coulomb coefficient between objects and the membrane, caps, each other.
    friction_velocity: m/s, regularisation speed of Coulomb friction.
    depth_max: m, deepest a sample may sit under a triangle and still be pushed up.
    lost_margin: m, an object whose centre leaves the footprint by more is lost.
    max_speed: m/s, any node or object faster than this is an explosion.
    broadphase_every: most physics steps between contact candidate-list rebuilds; they
        are also rebuilt whenever the bound on relative motion since the last one
        reaches ``broadphase_margin`` (so no contact is missed).
    broadphase_margin: m, slack added to the candidate search (the motion of objects
        and membrane allowed between rebuilds). A speed knob only: the contacts found
        are the same for any value (the culls are exact); smaller means shorter
        candidate lists and more rebuilds. 2.5 mm measured fastest on the standard
        scene at d/2 and d/4 (3 % faster than 4 mm, with 1.6x the rebuilds).
    max_drift: m, bound on how far a membrane triangle moves in-plane from rest (the
        delta workspace); used to skip far triangles cheaply.
    pinned_boundary: hold the footprint's outer edge at rest (a framed sheet) instead
        of the free edge of the real array; used by the harmonic-surface check.
    fused: None = fused kernel on CPU, parallel kernels + graphs on CUDA.
    """

    physics_dt: float = 5e-4
    substeps: int | None = None
    mass_scaling: bool = False
    stability_safety: float = 0.95
    bending_every: int | None = None
    bending_interval_bound: float = 0.5
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    contact_stiffness: float = 1.5e6
    contact_damping: float = 3.0e3
    friction: float = 0.4
    friction_velocity: float = 2e-3
    depth_max: float = 0.01
    lost_margin: float = 0.02
    max_speed: float = 500.0
    broadphase_every: int = 40
    broadphase_margin: float = 0.0025
    max_drift: float = 0.06
    pinned_boundary: bool = False
    fused: bool | None = None

    def __post_init__(self) -> None:
        if not self.physics_dt > 0:
            raise ValueError(f"physics_dt must be > 0 s, got {self.physics_dt}")
        if self.substeps is not None and (int(self.substeps) != self.substeps
                                          or self.substeps < 1):
            raise ValueError(f"substeps must be a positive integer or None, got {self.substeps}")
        if not 0 < self.stability_safety <= 1:
            raise ValueError("stability_safety must be in (0, 1]")
        if self.bending_every is not None and (int(self.bending_every) != self.bending_every
                                               or self.bending_every < 1):
            raise ValueError("bending_every must be a positive integer (substeps) or None, "
                             f"got {self.bending_every}")
        if not self.bending_interval_bound >= 0:
            raise ValueError("bending_interval_bound must be >= 0 (rad)")
        if self.broadphase_every < 1:
            raise ValueError("broadphase_every must be >= 1 (physics steps)")
        for name in ("contact_stiffness", "contact_damping", "friction", "friction_velocity",
                     "depth_max", "max_speed", "broadphase_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 (SI)")


@dataclass
class SimState:
    """A numpy snapshot of every environment (SI, array frame).

    tips: ``(n_envs, n_tips, 3)`` m. nodes: ``(n_envs, n_nodes, 3)`` m.
    triangle_strain: ``(n_envs, n_tri, 3)``: warp strain, weft strain (engineering,
        fraction) and shear gamma (see ``membrane_sim.fabric``).
    object_pos: ``(n_envs, n_obj, 3)`` m, centre of mass. object_quat: ``(n_envs, n_obj,
        4)`` (w, x, y, z), body -> array frame. object_vel: m/s. object_angvel: rad/s.
    lost: ``(n_envs, n_obj)`` bool. time: ``(n_envs,)`` s since the env's last reset.
    node_inertia_scale: ``(n_envs, n_nodes)``: inertia / mass of each node in the last
        substep (1 everywhere unless ``SimConfig.mass_scaling``).
    """

    tips: np.ndarray
    nodes: np.ndarray
    triangle_strain: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    object_vel: np.ndarray
    object_angvel: np.ndarray
    lost: np.ndarray
    time: np.ndarray
    node_inertia_scale: np.ndarray

    @property
    def object_yaw(self) -> np.ndarray:
        """``(n_envs, n_obj)`` rad, rotation of the body x axis about +z."""
        w, x, y, z = np.moveaxis(self.object_quat, -1, 0)
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _stability_dt(mesh: MembraneMesh, fabric: FabricModel, free: np.ndarray,
                  mass: np.ndarray, contact_stiffness: float, *, iterations: int = 40) -> float:
    """Largest stable substep (s) of the explicit elastic update, ``2 / omega_max``.

    ``omega_max^2`` is the largest eigenvalue of ``M^-1 K`` (free nodes) with ``K`` the
    tangent stiffness of the fabric and bending in the stiffest state the fabric is meant
    for: the whole sheet stretched uniformly to the strain limit (70 %) in every
    direction. It is found by power iteration on finite differences of the simulator's
    own force routine; the contact stiffness adds ``k_contact / rho_A`` (node on a fully
    covered patch). Damping is integrated implicitly and does not limit the step.
    """
    x0 = mesh.rest_positions.copy()
    centre = x0[:, :2].mean(axis=0)
    x0[:, :2] = centre + (1.0 + fabric.strain_limit) * (x0[:, :2] - centre)
    undamped = fabric.undamped()
    f0 = membrane_forces(mesh, undamped, x0)[0]
    rng = np.random.default_rng(0)
    v = np.zeros_like(x0)
    v[free] = rng.normal(size=(int(free.sum()), 3))
    v /= np.linalg.norm(v)
    h = 1e-5  # m
    lam = 0.0
    for _ in range(iterations):
        kv = -(membrane_forces(mesh, undamped, x0 + h * v)[0] - f0) / h
        w = np.zeros_like(v)
        w[free] = kv[free] / mass[free, None]
        norm = float(np.linalg.norm(w))
        if not norm > 0:
            break
        lam, v = norm, w / norm
    omega2 = 1.05 * lam + contact_stiffness / fabric.areal_density  # 5 % for the iteration
    return 2.0 / math.sqrt(omega2) if omega2 > 0 else math.inf


def _quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def _quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


class MembraneArraySim(Array):
    """``n_envs`` simulated membrane-coupled delta arrays (implements ``control.array.Array``).

    geometry: the array (``ArrayGeometry``). fabric: ``FabricModel`` (default: the
    nylon-spandex file). objects: rigid objects present in every env (same list).
    device: "cpu" (default) or "cuda[:i]". config: ``SimConfig``. divisor: mesh spacing
    d/divisor (2, 4, 8, ...).
    """

    def __init__(self, geometry: ArrayGeometry, fabric: FabricModel | None = None,
                 objects: Sequence[RigidObject] = (), n_envs: int = 1, device: str = "cpu",
                 config: SimConfig | None = None, divisor: int = 2,
                 mesh: MembraneMesh | None = None):
        import warp as wp

        from membrane_sim import kernels as K

        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
        self.geometry = geometry
        self.fabric = fabric if fabric is not None else load_fabric()
        self.objects = list(objects)
        self.config = config if config is not None else SimConfig()
        self.mesh = mesh if mesh is not None else MembraneMesh.build(geometry, divisor)
        if self.mesh.n_tips != geometry.n_tips:
            raise ValueError("mesh and geometry disagree on the number of tips")
        self._n_envs = int(n_envs)
        wp.init()
        self.device = wp.get_device(device)
        self._wp, self._K = wp, K
        cfg, fab, mesh = self.config, self.fabric, self.mesh
        self.fused = (not self.device.is_cuda) if cfg.fused is None else bool(cfg.fused)

        # --- static membrane data ---
        free = ~mesh.is_lock_node
        if cfg.pinned_boundary:
            free &= ~mesh.boundary
        self.free_mask = free
        self.node_mass = fab.areal_density * mesh.node_area
        a, b = _material_axes(fab)
        dminv = mesh.inverse_rest
        ca, cb = dminv @ a, dminv @ b
        self._stable_dt = _stability_dt(mesh, fab, free, self.node_mass,
                                        cfg.contact_stiffness)
        if cfg.substeps is None and cfg.mass_scaling:
            self.substeps = 1
        elif cfg.substeps is None:
            self.substeps = max(1, int(math.ceil(cfg.physics_dt
                                                 / (cfg.stability_safety * self._stable_dt))))
        else:
            self.substeps = int(cfg.substeps)
        self.dt = cfg.physics_dt / self.substeps

        dev = self.device
        f32 = np.float32

        def arr(x, dtype):
            return wp.array(np.ascontiguousarray(x), dtype=dtype, device=dev)

        m = K.Model()
        m.tri = arr(mesh.triangles.astype(np.int32), wp.int32)
        m.tri_ca = arr(ca.astype(f32), wp.vec2)
        m.tri_cb = arr(cb.astype(f32), wp.vec2)
        m.tri_area = arr(mesh.rest_area.astype(f32), float)
        active = np.flatnonzero(~mesh.lock_triangles)
        m.active_tri = arr(active.astype(np.int32), wp.int32)
        m.act_idx = arr(mesh.triangles[active].astype(np.int32), wp.vec3i)
        m.act_coef = arr(np.concatenate([ca[active], cb[active]], axis=1).astype(f32), wp.vec4)
        m.act_area = arr(mesh.rest_area[active].astype(f32), float)
        node8, coef8 = _triangle_groups(mesh.triangles[active], ca[active], cb[active],
                                        mesh.rest_area[active], K.LANES)
        m.tri8_node = arr(node8, K.vec8i)
        m.tri8_coef = arr(coef8, K.vec8f)
        frow, foff, fkoff = _fabric_gather_rows(node8, len(active), np.flatnonzero(free),
                                                K.LANES)
        m.fab_row = arr(frow, wp.int32)
        m.fab_off = arr(foff, wp.int32)
        m.fab_koff = arr(fkoff, wp.int32)
        m.node_mass = arr(self.node_mass.astype(f32), float)
        drag = fab.air_damping * mesh.node_area
        m.node_drag = arr(drag.astype(f32), float)
        m.node_damp = arr((drag + _strain_rate_damping_diagonal(mesh, fab, ca, cb)).astype(f32),
                          float)
        m.free_nodes = arr(np.flatnonzero(free).astype(np.int32), wp.int32)
        m.lock_nodes = arr(np.flatnonzero(mesh.is_lock_node).astype(np.int32), wp.int32)
        m.lock_tip = arr(mesh.lock_tip.astype(np.int32), wp.int32)
        m.lock_offset = arr(mesh.lock_offset.astype(f32), wp.vec3)
        lock = np.flatnonzero(mesh.is_lock_node)
        lock = lock[np.argsort(mesh.lock_tip[lock], kind="stable")]
        m.tip_lock_row = arr(np.concatenate([[0], np.cumsum(np.bincount(
            mesh.lock_tip[lock], minlength=geometry.n_tips))]).astype(np.int32), wp.int32)
        m.tip_lock_node = arr(lock.astype(np.int32), wp.int32)
        m.tip_lock_offset = arr(mesh.lock_offset[lock].astype(f32), wp.vec3)
        bn, bw, bc = mesh.bending_stencils
        if len(bn) == 0:
            bn, bw, bc = np.zeros((0, 4), np.int64), np.zeros((0, 4)), np.zeros(0)
        m.bend_nodes = arr(bn.astype(np.int32).reshape(-1, 4), wp.int32)
        m.bend_w = arr(bw.astype(f32).reshape(-1, 4), wp.vec4)
        m.bend_c = arr(bc.astype(f32), float)
        row, col, val, trow, tcol, tval, const = _bending_rows_folded(mesh, free)
        m.bend_row = arr(row, wp.int32)
        m.bend_col = arr(col, wp.int32)
        m.bend_val = arr(val.astype(f32), float)
        m.bend_trow = arr(trow, wp.int32)
        m.bend_tcol = arr(tcol, wp.int32)
        m.bend_tval = arr(tval.astype(f32), float)
        m.bend_const = arr(const.astype(f32).reshape(-1, 3), wp.vec3)
        # Gershgorin row bound of the (constant) bending stiffness B Q, free-node rows.
        kbend = np.zeros(mesh.n_nodes)
        kbend[free] = fab.bending_stiffness * np.bincount(
            np.repeat(np.arange(len(row) - 1), np.diff(row)), weights=np.abs(val),
            minlength=len(row) - 1)
        m.node_kbend = arr(kbend.astype(f32), float)
        self.bending_every = _bending_every(cfg, self.substeps, self.dt, kbend[free],
                                            self.node_mass[free])
        # Objects touch every triangle, except lock triangles under a dome cap (the cap
        # covers the lock patch: dome base radius >= lock radius).
        gcfg = geometry.config
        dome_base = math.sqrt(max(2 * gcfg.dome_radius * gcfg.dome_height
                                  - gcfg.dome_height ** 2, 0.0))
        touch = ~mesh.lock_triangles if (gcfg.dome_height > 0 and dome_base >= gcfg.lock_radius) \
            else np.ones(mesh.n_triangles, dtype=bool)
        m.contact_tri = arr(np.flatnonzero(touch).astype(np.int32), wp.int32)
        m.contact_tri_rest = arr(mesh.triangle_centroids()[touch, :2].astype(f32), wp.vec2)
        objs = self.objects
        n_obj = len(objs)
        counts = np.array([o.n_samples for o in objs], dtype=np.int32)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32) if n_obj else \
            np.zeros(0, np.int32)
        samples = (np.concatenate([o.samples for o in objs]) if n_obj else np.zeros((0, 3)))
        m.obj_mass = arr(np.array([o.mass for o in objs], dtype=f32), float)
        m.obj_inertia = arr(np.array([o.inertia for o in objs], dtype=f32).reshape(-1, 3, 3),
                            wp.mat33)
        m.obj_inv_inertia = arr(np.array([np.linalg.inv(o.inertia) for o in objs],
                                         dtype=f32).reshape(-1, 3, 3), wp.mat33)
        m.obj_sample_start = arr(starts, wp.int32)
        m.obj_sample_count = arr(counts, wp.int32)
        m.obj_sample_radius = arr(np.array([o.sample_radius for o in objs], dtype=f32), float)
        m.obj_contact_k = arr(np.array([cfg.contact_stiffness * o.sample_area for o in objs],
                                       dtype=f32), float)
        m.obj_contact_c = arr(np.array([cfg.contact_damping * o.sample_area for o in objs],
                                       dtype=f32), float)
        m.obj_bound_radius = arr(np.array([o.bounding_radius for o in objs], dtype=f32), float)
        m.samples = arr(samples.astype(f32).reshape(-1, 3), wp.vec3)
        self._model = m

        # --- parameters ---
        self._fabric_struct = _fabric_struct(K, fab)
        p = K.Params()
        p.dt = self.dt
        p.gravity = wp.vec3(*cfg.gravity)
        p.servo_alpha = 1.0 - math.exp(-self.dt / geometry.config.servo_time_constant)
        p.bending_stiffness = fab.bending_stiffness
        p.friction, p.friction_velocity = cfg.friction, cfg.friction_velocity
        p.skin = 0.5 * fab.thickness
        p.depth_max = cfg.depth_max
        gc = geometry.config
        p.dome_radius, p.dome_height = gc.dome_radius, gc.dome_height
        p.lost_margin = cfg.lost_margin
        p.x_min, p.x_max, p.y_min, p.y_max = mesh.footprint
        p.z_lost = geometry.z_neutral - 0.15
        p.max_speed = cfg.max_speed
        p.broadphase_margin = cfg.broadphase_margin
        p.max_drift = cfg.max_drift
        p.bending_every = int(self.bending_every)
        p.mass_scale = (self.dt ** 2 / (4.0 * cfg.stability_safety ** 2)
                        if cfg.mass_scaling else 0.0)
        self._params = p

        # --- dynamic state ---
        E, N, T = self._n_envs, mesh.n_nodes, geometry.n_tips
        s = K.State()
        s.x = wp.zeros((E, N), dtype=wp.vec3, device=dev)
        s.v = wp.zeros((E, N), dtype=wp.vec3, device=dev)
        s.f = wp.zeros((E, N), dtype=wp.vec3, device=dev)
        s.damp = wp.zeros((E, N), dtype=float, device=dev)
        s.stiff = wp.zeros((E, N), dtype=float, device=dev)
        n_extra = N if self.fused else 0
        s.f_extra = wp.zeros((E, n_extra), dtype=wp.vec3, device=dev)
        s.d_extra = wp.zeros((E, n_extra), dtype=float, device=dev)
        s.k_extra = wp.zeros((E, n_extra), dtype=float, device=dev)
        groups = m.tri8_node.shape[0] if self.fused else 0
        s.tri8_out = wp.zeros((E, groups, K.TRI8_SLOTS), dtype=K.vec8f, device=dev)
        s.tri8_flat = (wp.array(ptr=s.tri8_out.ptr, dtype=float,
                                shape=(E, groups * K.TRI8_SLOTS * K.LANES), device=dev)
                       if groups else wp.zeros((E, 0), dtype=float, device=dev))
        s.tri8_edge = wp.zeros((E, groups, 6), dtype=K.vec8f, device=dev)
        s.tips = wp.zeros((E, T), dtype=wp.vec3, device=dev)
        s.tip_vel = wp.zeros((E, T), dtype=wp.vec3, device=dev)
        s.targets = wp.zeros((E, T), dtype=wp.vec3, device=dev)
        n_o = max(n_obj, 0)
        s.obj_pos = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.obj_rot = wp.zeros((E, n_o), dtype=wp.quat, device=dev)
        s.obj_vel = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.obj_angvel = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.obj_force = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.obj_torque = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.obj_damp = wp.zeros((E, n_o), dtype=wp.mat33, device=dev)
        s.obj_damp_ang = wp.zeros((E, n_o), dtype=float, device=dev)
        s.lost = wp.zeros((E, n_o), dtype=wp.int32, device=dev)
        G2 = K.GRID * K.GRID
        s.grid_origin = wp.zeros((E, n_o), dtype=wp.vec3, device=dev)
        s.grid_count = wp.zeros((E, n_o, G2), dtype=wp.int32, device=dev)
        s.grid_zmax = wp.zeros((E, n_o, G2), dtype=float, device=dev)
        s.grid_cand = wp.zeros((E, n_o, G2 * K.GRID_SLOTS), dtype=wp.int32, device=dev)
        s.grid_overflow = wp.zeros(E, dtype=wp.int32, device=dev)
        n_cand = mesh.n_triangles if n_obj else 0
        s.cand_tri = wp.zeros((E, n_o, n_cand), dtype=wp.int32, device=dev)
        s.cand_plane = wp.zeros((E, n_o, n_cand), dtype=wp.vec4, device=dev)
        s.cand_box = wp.zeros((E, n_o, n_cand), dtype=wp.vec4, device=dev)
        s.cand_stamp = wp.full((E, n_o, n_cand), -1, dtype=wp.int32, device=dev)
        s.cand_count = wp.zeros((E, n_o), dtype=wp.int32, device=dev)
        s.near_zmax = wp.zeros((E, n_o), dtype=float, device=dev)
        s.near_tip = wp.zeros((E, n_o, G2 * K.TIP_SLOTS), dtype=wp.int32, device=dev)
        s.near_tip_count = wp.zeros((E, n_o, G2), dtype=wp.int32, device=dev)
        s.status = wp.zeros(E, dtype=wp.int32, device=dev)
        s.substep = wp.zeros(E, dtype=wp.int32, device=dev)
        s.drift = wp.zeros(E, dtype=float, device=dev)
        s.drift_parts = wp.zeros((E, 3), dtype=float, device=dev)
        s.speed_max = wp.zeros(E, dtype=float, device=dev)
        s.obj_speed_max = wp.zeros(E, dtype=float, device=dev)
        s.since_rebuild = wp.zeros(E, dtype=wp.int32, device=dev)
        s.rebuilds = wp.zeros(E, dtype=wp.int32, device=dev)
        self._state = s
        _check_contiguous(K, m, s)
        # CPU arrays' .numpy() shares their memory: step() writes targets and reads the
        # status through these views instead of a copy per call. The fused launch is
        # recorded on the first step() (the structs never change after construction).
        self._host_views = (None if self.device.is_cuda else
                            {name: getattr(s, name).numpy()
                             for name in ("targets", "status", "grid_overflow")})
        self._fused_cmd = None
        self._time = np.zeros(E)
        self._steps = np.zeros(E, dtype=np.int64)
        self._targets_np = np.zeros((E, T, 3))
        self._graph = None
        self.reset()

    # --- properties -------------------------------------------------------------------
    @property
    def n_envs(self) -> int:
        return self._n_envs

    @property
    def n_objects(self) -> int:
        return len(self.objects)

    @property
    def physics_dt(self) -> float:
        """Physics step (s); 0.5 ms by default (2 kHz, paper 'Training Environment')."""
        return self.config.physics_dt

    @property
    def stable_dt(self) -> float:
        """Estimated explicit stability limit of the substep (s)."""
        return self._stable_dt

    # --- reset --------------------------------------------------------------------------
    def default_object_poses(self) -> np.ndarray:
        """``(n_obj, 7)``: objects resting just above the neutral sheet near the array
        centre, spread along x, upright (xyz m + quat wxyz)."""
        g = self.geometry
        centre = g.lattice_xy.mean(axis=0)
        cell = int(np.argmin(np.linalg.norm(g.cell_centroids - centre, axis=1)))
        c = g.cell_centroids[cell]
        poses = np.zeros((self.n_objects, 7))
        x = c[0] - 0.5 * sum(o.size for o in self.objects) - 0.005 * (self.n_objects - 1) / 2
        for k, o in enumerate(self.objects):
            poses[k, 0] = x + 0.5 * o.size
            x += o.size + 0.005
            poses[k, 1] = c[1]
            poses[k, 2] = g.z_neutral + o.half_height + 0.5 * self.fabric.thickness + 0.001
            poses[k, 3] = 1.0
        return poses

    def membrane_for_tips(self, tips: np.ndarray) -> np.ndarray:
        """Initial node positions ``(n_envs, n_nodes, 3)`` for tip positions ``(n_envs,
        n_tips, 3)``: tip displacements interpolated linearly over the tip cells (nearest
        tip outside every cell), lock nodes rigid with their tip."""
        g, mesh = self.geometry, self.mesh
        disp = np.asarray(tips, dtype=float) - g.neutral_tips  # (E, T, 3)
        xy = mesh.rest_positions[:, :2]
        cell = g.cell_at(xy)
        nearest = g.nearest_tip(xy)
        weights = np.zeros((mesh.n_nodes, g.n_tips))
        inside = cell >= 0
        tri = g.lattice_xy[g.cells[cell[inside]]]  # (k, 3, 2)
        v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
        den = (v1[:, 1] - v2[:, 1]) * (v0[:, 0] - v2[:, 0]) + (v2[:, 0] - v1[:, 0]) * (
            v0[:, 1] - v2[:, 1])
        p = xy[inside]
        l0 = ((v1[:, 1] - v2[:, 1]) * (p[:, 0] - v2[:, 0]) + (v2[:, 0] - v1[:, 0]) * (
            p[:, 1] - v2[:, 1])) / den
        l1 = ((v2[:, 1] - v0[:, 1]) * (p[:, 0] - v2[:, 0]) + (v0[:, 0] - v2[:, 0]) * (
            p[:, 1] - v2[:, 1])) / den
        lam = np.stack([l0, l1, 1 - l0 - l1], axis=-1)
        rows = np.flatnonzero(inside)
        for k in range(3):
            np.add.at(weights, (rows, g.cells[cell[inside]][:, k]), lam[:, k])
        out_rows = np.flatnonzero(~inside)
        weights[out_rows, nearest[out_rows]] = 1.0
        lock = mesh.is_lock_node
        weights[lock] = 0.0
        weights[np.flatnonzero(lock), mesh.lock_tip[lock]] = 1.0
        nodes = mesh.rest_positions + np.einsum("nt,etk->enk", weights, disp)
        if self.config.pinned_boundary:
            nodes[:, mesh.boundary & ~lock] = mesh.rest_positions[mesh.boundary & ~lock]
        return nodes

    def reset(self, env_ids: Sequence[int] | np.ndarray | None = None,
              object_poses: np.ndarray | None = None,
              tip_positions: np.ndarray | None = None) -> None:
        """Reset some or all environments.

        env_ids: indices to reset (None: all). object_poses: ``(n_reset, n_obj, 7)`` or
        ``(n_obj, 7)`` xyz m + quat (w, x, y, z), array frame (None: default poses).
        tip_positions: ``(n_reset, n_tips, 3)`` or ``(n_tips, 3)`` m (None: neutral); the
        tips start there at rest with their targets equal, and the membrane is laid
        through them.
        """
        ids = np.arange(self.n_envs) if env_ids is None else np.asarray(env_ids, dtype=int)
        if ids.ndim != 1 or (len(ids) and (ids.min() < 0 or ids.max() >= self.n_envs)):
            raise ValueError(f"env_ids must be indices in [0, {self.n_envs}), got {env_ids!r}")
        n = len(ids)
        T = self.geometry.n_tips
        if tip_positions is None:
            tips = np.broadcast_to(self.geometry.neutral_tips, (n, T, 3)).copy()
        else:
            tips = np.broadcast_to(np.asarray(tip_positions, dtype=float), (n, T, 3)).copy()
        if not np.all(np.isfinite(tips)):
            raise ValueError("tip_positions must be finite (m)")
        if self.n_objects:
            poses = (self.default_object_poses() if object_poses is None
                     else np.asarray(object_poses, dtype=float))
            try:
                poses = np.broadcast_to(poses, (n, self.n_objects, 7)).copy()
            except ValueError:
                raise ValueError(f"object_poses must have shape ({n}, {self.n_objects}, 7) or "
                                 f"({self.n_objects}, 7) (xyz m, quat wxyz), got "
                                 f"{np.shape(object_poses)}") from None
            qn = np.linalg.norm(poses[..., 3:], axis=-1, keepdims=True)
            if not np.all(np.isfinite(poses)) or np.any(qn < 1e-9):
                raise ValueError("object_poses must be finite with non-zero quaternions")
            poses[..., 3:] /= qn
        s = self._state
        nodes = self.membrane_for_tips(tips)

        def put(warr, values, shape_tail):
            full = warr.numpy()
            full[ids] = np.asarray(values).reshape((n,) + shape_tail)
            warr.assign(full)

        N = self.mesh.n_nodes
        put(s.x, nodes, (N, 3))
        put(s.v, np.zeros((n, N, 3)), (N, 3))
        put(s.tips, tips, (T, 3))
        put(s.tip_vel, np.zeros((n, T, 3)), (T, 3))
        put(s.targets, tips, (T, 3))
        self._targets_np[ids] = tips
        if self.n_objects:
            n_o = self.n_objects
            put(s.obj_pos, poses[..., :3], (n_o, 3))
            put(s.obj_rot, _quat_wxyz_to_xyzw(poses[..., 3:]), (n_o, 4))
            put(s.obj_vel, np.zeros((n, n_o, 3)), (n_o, 3))
            put(s.obj_angvel, np.zeros((n, n_o, 3)), (n_o, 3))
            put(s.lost, np.zeros((n, n_o), dtype=np.int32), (n_o,))
        put(s.status, np.zeros(n, dtype=np.int32), ())
        if self.n_objects:
            put(s.grid_overflow, np.zeros(n, dtype=np.int32), ())
        put(s.substep, np.zeros(n, dtype=np.int32), ())
        put(s.drift, np.zeros(n), ())
        put(s.drift_parts, np.zeros((n, 3)), (3,))
        # rebuild the contact lists at the first substep
        put(s.since_rebuild, np.full(n, 1 << 30, dtype=np.int32), ())
        put(s.rebuilds, np.zeros(n, dtype=np.int32), ())
        self._time[ids] = 0.0
        self._steps[ids] = 0

    # --- stepping -----------------------------------------------------------------------
    def _n_steps(self, duration: float) -> int:
        duration = float(duration)
        n = round(duration / self.physics_dt)
        if not math.isfinite(duration) or duration < 0 or abs(n * self.physics_dt - duration) > \
                1e-6 * self.physics_dt + 1e-12:
            raise ValueError(f"duration must be a non-negative multiple of physics_dt = "
                             f"{self.physics_dt:g} s, got {duration!r} s")
        return int(n)

    def step(self, tip_targets: np.ndarray, duration: float) -> None:
        """Hold ``tip_targets (n_envs, n_tips, 3)`` m (array frame) for ``duration`` s.

        The tips follow with their first-order servo lag. No projection is applied here
        (``command`` does that). Raises ``SimulationError`` naming the env and step if any
        env goes non-finite or runs away.
        """
        targets = np.asarray(tip_targets, dtype=float)
        shape = (self.n_envs, self.geometry.n_tips, 3)
        if targets.shape != shape:
            try:
                targets = np.broadcast_to(targets, shape)
            except ValueError:
                raise ValueError(f"tip_targets must have shape {shape} (m), got "
                                 f"{targets.shape}") from None
        if not np.all(np.isfinite(targets)):
            raise ValueError("tip_targets must be finite (m)")
        n_steps = self._n_steps(duration)
        self._targets_np = targets.copy()
        if self._host_views is not None:  # CPU: write the Warp array's memory in place
            np.copyto(self._host_views["targets"], targets, casting="same_kind")
        else:
            self._state.targets.assign(targets.astype(np.float32))
        if n_steps == 0:
            return
        wp, K = self._wp, self._K
        if self.fused:
            # A recorded launch: Warp packs the (large) Model/State structs once, not on
            # every call (~12 -> ~5 us per step() from Python).
            if self._fused_cmd is None:
                self._fused_cmd = wp.launch(
                    K.simulate_fused, dim=self.n_envs,
                    inputs=[self._model, self._state, self._params, self._fabric_struct,
                            n_steps * self.substeps,
                            self.config.broadphase_every * self.substeps],
                    device=self.device, record_cmd=True)
            self._fused_cmd.set_param_by_name("n_substeps", n_steps * self.substeps)
            self._fused_cmd.launch()
        else:
            for _ in range(n_steps):
                self._launch_physics_step()
        self._check(n_steps)
        self._time += n_steps * self.physics_dt
        self._steps += n_steps

    def _launch_substeps(self) -> None:
        wp, K = self._wp, self._K
        m, s, p, dev = self._model, self._state, self._params, self.device
        E = self.n_envs
        every = self.config.broadphase_every * self.substeps
        for _ in range(self.substeps):
            wp.launch(K.tips_parallel, dim=(E, self.geometry.n_tips), inputs=[s, p], device=dev)
            wp.launch(K.lock_nodes_parallel, dim=(E, m.lock_nodes.shape[0]), inputs=[m, s],
                      device=dev)
            wp.launch(K.tips_drift_parallel, dim=E, inputs=[s, p], device=dev)
            if self.n_objects:
                wp.launch(K.broadphase_parallel, dim=(E, self.n_objects),
                          inputs=[m, s, p, every], device=dev)
                wp.launch(K.broadphase_done_parallel, dim=E, inputs=[s, p, every], device=dev)
            wp.launch(K.init_forces_parallel, dim=(E, m.free_nodes.shape[0]), inputs=[m, s, p],
                      device=dev)
            wp.launch(K.triangles_parallel, dim=(E, m.active_tri.shape[0]),
                      inputs=[m, s, p, self._fabric_struct], device=dev)
            if self.fabric.bending_stiffness > 0 and (m.bend_col.shape[0]
                                                      or m.bend_tcol.shape[0]):
                wp.launch(K.bending_parallel, dim=(E, m.free_nodes.shape[0]), inputs=[m, s, p],
                          device=dev)
            if self.n_objects:
                max_s = int(max(o.n_samples for o in self.objects))
                wp.launch(K.objects_prepare_parallel, dim=(E, self.n_objects), inputs=[s],
                          device=dev)
                wp.launch(K.frames_parallel, dim=(E, self.n_objects, m.contact_tri.shape[0]),
                          inputs=[m, s, p], device=dev)
                wp.launch(K.contacts_parallel, dim=(E, self.n_objects, max_s), inputs=[m, s, p],
                          device=dev)
            wp.launch(K.integrate_nodes_parallel, dim=(E, m.free_nodes.shape[0]),
                      inputs=[m, s, p], device=dev)
            if self.n_objects:
                wp.launch(K.integrate_objects_parallel, dim=(E, self.n_objects),
                          inputs=[m, s, p], device=dev)
            wp.launch(K.advance_substep, dim=E, inputs=[s, p], device=dev)

    def _launch_physics_step(self) -> None:
        wp = self._wp
        if self.device.is_cuda:
            if self._graph is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._launch_substeps()
                self._graph = capture.graph
            wp.capture_launch(self._graph)
        else:
            self._launch_substeps()

    def _check(self, n_steps: int) -> None:
        views = self._host_views
        if self.n_objects and not getattr(self, "_warned_overflow", False):
            overflow = (views["grid_overflow"] if views is not None
                        else self._state.grid_overflow.numpy())
            if overflow.any():
                import warnings

                warnings.warn("contact grid cell overflow: some triangles were skipped for "
                              "contact; raise kernels.GRID_SLOTS", RuntimeWarning, stacklevel=3)
                self._warned_overflow = True
        status = views["status"] if views is not None else self._state.status.numpy()
        bad = np.flatnonzero(status)
        if len(bad):
            e = int(bad[0])
            sub = int(status[e]) - 1
            step = sub // self.substeps
            raise SimulationError(
                f"simulation became unstable in env {e} at physics step {step} "
                f"(t = {step * self.physics_dt:.4f} s since reset, substep {sub % self.substeps}"
                f" of {self.substeps}): a node or object went non-finite or faster than "
                f"{self.config.max_speed:g} m/s"
                + (f"; {len(bad)} env(s) affected: {bad[:8].tolist()}" if len(bad) > 1 else ""))

    # --- observation --------------------------------------------------------------------
    def state(self) -> SimState:
        """Numpy snapshot of all environments (see ``SimState``)."""
        s = self._state
        nodes = s.x.numpy().astype(float)
        n_o = self.n_objects
        return SimState(
            tips=s.tips.numpy().astype(float),
            nodes=nodes,
            triangle_strain=self.mesh.strains(nodes, self.fabric.warp_angle
                                              if self.fabric.kind == "orthotropic" else 0.0),
            object_pos=s.obj_pos.numpy().astype(float).reshape(self.n_envs, n_o, 3),
            object_quat=_quat_xyzw_to_wxyz(
                s.obj_rot.numpy().astype(float).reshape(self.n_envs, n_o, 4)),
            object_vel=s.obj_vel.numpy().astype(float).reshape(self.n_envs, n_o, 3),
            object_angvel=s.obj_angvel.numpy().astype(float).reshape(self.n_envs, n_o, 3),
            lost=s.lost.numpy().reshape(self.n_envs, n_o).astype(bool),
            time=self._time.copy(),
            node_inertia_scale=self._inertia_scale(),
        )

    def _inertia_scale(self) -> np.ndarray:
        scale = np.ones((self.n_envs, self.mesh.n_nodes))
        if self._params.mass_scale > 0:
            stiff = self._state.stiff.numpy().astype(float)
            free = self.free_mask
            scale[:, free] = np.maximum(
                1.0, stiff[:, free] * self._params.mass_scale / self.node_mass[free])
        return scale

    def energy(self) -> np.ndarray:
        """``(n_envs, 4)`` J: kinetic (free nodes + objects), fabric elastic, bending,
        gravitational potential (``-m g . x``). Contact energy is not included."""
        wp, K = self._wp, self._K
        out = wp.zeros((self.n_envs, 4), dtype=float, device=self.device)
        wp.launch(K.total_energy, dim=self.n_envs,
                  inputs=[self._model, self._state, self._params, self._fabric_struct, out],
                  device=self.device)
        return out.numpy().astype(float)

    def set_node_velocities(self, velocities: np.ndarray) -> None:
        """Overwrite node velocities ``(n_envs, n_nodes, 3)`` m/s (lock nodes keep the
        tip velocity at the next substep); for perturbation experiments."""
        v = np.asarray(velocities, dtype=np.float32)
        self._state.v.assign(np.broadcast_to(v, (self.n_envs, self.mesh.n_nodes, 3)).copy())

    # --- control.array.Array ------------------------------------------------------------
    def _project(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``control.projection.SpanProjection``: workspace clamp, then the rho scaling of
        paper section 7 (its output is inside every delta's workspace); returns
        (safe tips, rho)."""
        if not hasattr(self, "_span_projection"):
            from control.projection import SpanProjection

            self._span_projection = SpanProjection(self.geometry)
        res = self._span_projection(tips)
        return np.asarray(res.tips, dtype=float), np.asarray(res.rho, dtype=float)

    def command(self, tip_targets: np.ndarray) -> np.ndarray:
        """Set tip targets ``(n_envs, n_tips, 3)`` m after the span projection and the
        workspace clamp; returns rho ``(n_envs,)``. Nothing moves until ``wait``."""
        targets = np.asarray(tip_targets, dtype=float)
        shape = (self.n_envs, self.geometry.n_tips, 3)
        if targets.shape != shape:
            raise ValueError(f"tip_targets must have shape {shape} (m), got {targets.shape}")
        safe, rho = self._project(targets)
        self._targets_np = safe
        self._state.targets.assign(safe.astype(np.float32))
        return np.array(rho, dtype=float)

    def wait(self, duration: float) -> None:
        """Integrate ``duration`` s (a multiple of ``physics_dt``) with the targets held."""
        self.step(self._targets_np, duration)

    def read_tips(self) -> np.ndarray:
        return self._state.tips.numpy().astype(float)

    def read_objects(self) -> ObjectStates:
        st = self.state()
        return ObjectStates(position=st.object_pos, yaw=st.object_yaw, lost=st.lost)

    def stop(self) -> None:
        """Hold the tips where they are now."""
        tips = self.read_tips()
        self._targets_np = tips
        self._state.targets.assign(tips.astype(np.float32))


def _check_contiguous(K, model, state) -> None:
    """The kernels' raw accessors (``kernels.ld_*``, ``row_*``, ``cell_*``) assume every
    array's last dimension is contiguous; ``wp.zeros``/``wp.array`` allocate them so, and
    this keeps it that way should an array ever become a strided view."""
    import warp as wp

    for struct, inst in ((K.Model, model), (K.State, state)):
        for name in struct.vars:
            a = getattr(inst, name)
            if a is None or a.size == 0 or a.shape[-1] == 1:
                continue
            if a.strides[-1] != wp.types.type_size_in_bytes(a.dtype):
                raise RuntimeError(f"{struct.key}.{name} must be contiguous in its last "
                                   "dimension (the fused kernel reads it raw)")


def _triangle_groups(tri: np.ndarray, ca: np.ndarray, cb: np.ndarray, area: np.ndarray,
                     lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """Active triangles packed in groups of ``lanes`` for the SIMD force routine:
    nodes ``(n_groups, 3, lanes)`` int32 and ``(ca0, ca1, cb0, cb1, area)``
    ``(n_groups, 5, lanes)`` float32. The last group is padded with zero-area copies of
    the first triangle (they add nothing); no triangle at all gives one padded group."""
    if len(tri) == 0:
        tri, ca, cb, area = (np.zeros((1, 3), np.int64), np.zeros((1, 2)), np.zeros((1, 2)),
                             np.zeros(1))
    groups = -(-len(tri) // lanes)
    pad = groups * lanes - len(tri)
    tri = np.concatenate([tri, np.repeat(tri[:1], pad, axis=0)])
    coef = np.concatenate([np.concatenate([ca, cb, area[:, None]], axis=1), np.zeros((pad, 5))])
    node8 = tri.reshape(groups, lanes, 3).transpose(0, 2, 1).astype(np.int32)
    coef8 = coef.reshape(groups, lanes, 5).transpose(0, 2, 1).astype(np.float32)
    return np.ascontiguousarray(node8), np.ascontiguousarray(coef8)


def _bending_every(cfg: SimConfig, substeps: int, dt: float, kbend: np.ndarray,
                   mass: np.ndarray) -> int:
    """Substeps per bending impulse: ``cfg.bending_every`` if set, else the
    largest divisor ``k`` of ``substeps`` with ``omega_b k dt <= cfg.bending_interval_bound``
    (``omega_b^2 = max kbend / mass``, the bending stiffness's Gershgorin bound over the
    free nodes' masses). Dividing ``substeps`` keeps every interval inside one physics
    step, so a reset or a state change between steps starts a fresh one."""
    if cfg.bending_every is not None:
        if substeps % int(cfg.bending_every):
            raise ValueError(f"bending_every ({cfg.bending_every}) must divide the "
                             f"substeps per physics step ({substeps})")
        return int(cfg.bending_every)
    omega = math.sqrt(float(np.max(kbend / mass))) if len(kbend) else 0.0
    best = 1
    for k in range(1, substeps + 1):
        if substeps % k == 0 and omega * k * dt <= cfg.bending_interval_bound:
            best = k
    return best


def _fabric_gather_rows(node8: np.ndarray, n_active: int, free_nodes: np.ndarray,
                        lanes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR rows, one per free node (in ``free_nodes`` order), of the lane results that
    ``kernels.gather_fabric8`` sums: for each (group g, slot s, lane l) of ``node8`` holding
    the node, the float offset ``((g TRI8_SLOTS + 3 s) lanes + l)`` of its force's x
    component in the group results, and ``((g TRI8_SLOTS + 9 + s) lanes + l)`` of its
    stiffness row bound. Padding lanes (past ``n_active``) are left out."""
    from membrane_sim.kernels import TRI8_SLOTS

    groups = node8.shape[0]
    g, s, lane = np.meshgrid(np.arange(groups), np.arange(3), np.arange(lanes), indexing="ij")
    real = (g * lanes + lane) < n_active
    nodes = node8[real]
    g, s, lane = g[real], s[real], lane[real]
    where = np.full(int(node8.max(initial=0)) + 1, -1, dtype=np.int64)
    where[free_nodes] = np.arange(len(free_nodes))
    row_of = where[nodes] if len(nodes) else np.zeros(0, np.int64)
    keep = row_of >= 0
    order = np.argsort(row_of[keep], kind="stable")
    row_of, g, s, lane = row_of[keep][order], g[keep][order], s[keep][order], lane[keep][order]
    row = np.zeros(len(free_nodes) + 1, dtype=np.int32)
    np.add.at(row, row_of + 1, 1)
    row = np.cumsum(row).astype(np.int32)
    off = ((g * TRI8_SLOTS + 3 * s) * lanes + lane).astype(np.int32)
    koff = ((g * TRI8_SLOTS + 9 + s) * lanes + lane).astype(np.int32)
    return row, off, koff


def _bending_rows(mesh: MembraneMesh, free: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR rows, for the free nodes in order, of ``Q = sum_e c_e K_e K_e^T`` (1/m^2), the
    constant operator of the isometric bending energy ``E = B/2 x^T Q x``."""
    import scipy.sparse as sp

    nodes, w, c = mesh.bending_stencils
    n = mesh.n_nodes
    if len(nodes) == 0:
        q = sp.csr_matrix((n, n))
    else:
        rows = np.repeat(nodes, 4, axis=1).reshape(-1)
        cols = np.tile(nodes, (1, 4)).reshape(-1)
        vals = (c[:, None, None] * w[:, :, None] * w[:, None, :]).reshape(-1)
        q = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    q = q[np.flatnonzero(free)].tocsr()
    q.sum_duplicates()
    return q.indptr.astype(np.int32), q.indices.astype(np.int32), q.data.astype(float)


def _bending_rows_folded(mesh: MembraneMesh, free: np.ndarray
                         ) -> tuple[np.ndarray, ...]:
    """``_bending_rows`` with the lock-node columns folded into their tips.

    A lock node sits rigidly at ``tip + lock_offset`` whenever forces are evaluated, so
    ``sum_{j lock} Q_kj x_j = sum_t W_kt tip_t + c_k`` with ``W_kt = sum_{j in lock(t)}
    Q_kj`` (1/m^2) and ``c_k = sum_j Q_kj offset_j`` (m/m^2): the same operator with
    fewer entries (about 40 % fewer at d/2). Returns the CSR over node columns (row,
    col, val), the CSR over tip columns (trow, tcol, tval) and ``c`` ``(n_free, 3)``.
    """
    row, col, val = _bending_rows(mesh, free)
    n_rows = len(row) - 1
    r = np.repeat(np.arange(n_rows), np.diff(row))
    lock = mesh.is_lock_node[col]
    keep = ~lock
    node_counts = np.bincount(r[keep], minlength=n_rows)
    nrow = np.concatenate([[0], np.cumsum(node_counts)]).astype(np.int32)
    ncol, nval = col[keep].astype(np.int32), val[keep]
    const = np.zeros((n_rows, 3))
    np.add.at(const, r[lock], val[lock, None] * mesh.lock_offset[col[lock]])
    n_tips = mesh.n_tips
    tips = mesh.lock_tip[col[lock]]
    w = np.zeros((n_rows, n_tips))
    np.add.at(w, (r[lock], tips), val[lock])
    used = np.zeros((n_rows, n_tips), dtype=bool)
    used[r[lock], tips] = True
    tr, tc = np.nonzero(used)  # row-major: rows in order, tips ascending
    trow = np.concatenate([[0], np.cumsum(np.bincount(tr, minlength=n_rows))]).astype(np.int32)
    return nrow, ncol, nval, trow, tc.astype(np.int32), w[tr, tc], const


def _fabric_struct(K, fab: FabricModel):
    """The kernels' ``Fabric`` struct for a ``FabricModel``."""
    f = K.Fabric()
    f.kind = 0 if fab.kind == "orthotropic" else 1
    f.warp_e0, f.warp_k3 = fab.warp.initial_modulus, fab.warp.cubic
    f.weft_e0, f.weft_k3 = fab.weft.initial_modulus, fab.weft.cubic
    f.shear_g0, f.shear_g3 = fab.shear_modulus, fab.shear_cubic
    f.gate_strain = fab.shear_gate_strain
    # a zero gate strain is a step gate (as a division by zero would give)
    f.inv_gate_strain = 1.0 / fab.shear_gate_strain if fab.shear_gate_strain > 0 else 1e30
    lam, mu = fab.lame
    f.lam, f.mu, f.pretension = lam, mu, fab.pretension
    f.strain_rate_damping = fab.strain_rate_damping
    return f


def _material_axes(fab: FabricModel) -> tuple[np.ndarray, np.ndarray]:
    """Warp and weft unit vectors in the reference plane (x, y for the isotropic model)."""
    if fab.kind == "orthotropic":
        a = np.array([math.cos(fab.warp_angle), math.sin(fab.warp_angle)])
    else:
        a = np.array([1.0, 0.0])
    return a, np.array([-a[1], a[0]])


def _strain_rate_damping_diagonal(mesh: MembraneMesh, fab: FabricModel, ca: np.ndarray,
                                  cb: np.ndarray) -> np.ndarray:
    """Gershgorin row sums (N s/m) of the strain-rate damping Jacobian per node (static)."""
    coef_a = np.stack([-(ca[:, 0] + ca[:, 1]), ca[:, 0], ca[:, 1]], axis=1)
    coef_b = np.stack([-(cb[:, 0] + cb[:, 1]), cb[:, 0], cb[:, 1]], axis=1)
    sa = np.abs(coef_a).sum(axis=1, keepdims=True)
    sb = np.abs(coef_b).sum(axis=1, keepdims=True)
    row = fab.strain_rate_damping * mesh.rest_area[:, None] * (np.abs(coef_a) * sa
                                                               + np.abs(coef_b) * sb)
    active = ~mesh.lock_triangles
    out = np.zeros(mesh.n_nodes)
    np.add.at(out, mesh.triangles[active].reshape(-1), row[active].reshape(-1))
    return out


_FORCE_CACHE: dict = {}


def membrane_forces(mesh: MembraneMesh, fabric: FabricModel, positions: np.ndarray,
                    velocities: np.ndarray | None = None, device: str = "cpu") -> np.ndarray:
    """Fabric + bending forces ``(n_envs, n_nodes, 3)`` N on every node for node positions
    ``(n_envs, n_nodes, 3)`` m (reference: ``mesh.rest_positions``), evaluated by the same
    Warp element routines the simulator integrates (no gravity, drag or contact).
    For quasi-static solves (strip tests, calibration)."""
    import warp as wp

    from membrane_sim import kernels as K

    wp.init()
    pos = np.asarray(positions, dtype=np.float32)
    if pos.ndim == 2:
        pos = pos[None]
    E, N = pos.shape[0], mesh.n_nodes
    vel = np.zeros_like(pos) if velocities is None else np.asarray(velocities, np.float32)
    key = (id(mesh), device)
    if key not in _FORCE_CACHE:
        a, b = _material_axes(fabric)
        dminv = mesh.inverse_rest

        def arr(x, dtype):
            return wp.array(np.ascontiguousarray(x), dtype=dtype, device=device)

        bn, bw, bc = mesh.bending_stencils
        active = np.flatnonzero(~mesh.lock_triangles)
        coef = np.concatenate([(dminv @ a)[active], (dminv @ b)[active]], axis=1)
        _FORCE_CACHE[key] = (mesh, fabric.warp_angle, fabric.kind, [
            arr(mesh.triangles[active].astype(np.int32), wp.vec3i),
            arr(coef.astype(np.float32), wp.vec4),
            arr(mesh.rest_area[active].astype(np.float32), float),
            arr(bn.astype(np.int32).reshape(-1, 4), wp.int32),
            arr(bw.astype(np.float32).reshape(-1, 4), wp.vec4),
            arr(bc.astype(np.float32), float)])
    cached_mesh, angle, kind, static = _FORCE_CACHE[key]
    if (angle, kind) != (fabric.warp_angle, fabric.kind):
        del _FORCE_CACHE[key]
        return membrane_forces(mesh, fabric, positions, velocities, device)
    x = wp.array(pos, dtype=wp.vec3, device=device)
    v = wp.array(vel.reshape(E, N, 3), dtype=wp.vec3, device=device)
    f = wp.zeros((E, N), dtype=wp.vec3, device=device)
    stiff = wp.zeros((E, N), dtype=float, device=device)
    wp.launch(K.membrane_forces_kernel, dim=E,
              inputs=static + [float(fabric.bending_stiffness), x, v, f, stiff,
                               _fabric_struct(K, fabric)],
              device=device)
    return f.numpy().astype(float)
