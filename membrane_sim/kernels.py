"""Warp kernels of the membrane simulator: fabric forces, bending, contact, integration.

Everything here is batched over environments: dynamic arrays are ``(n_envs, n_items)``,
static ones (mesh, objects) are shared. The same ``@wp.func`` element routines serve
two launch strategies (``membrane_sim.sim`` picks one):

* ``simulate_fused`` - one thread per environment runs many substeps, looping over
  tips, nodes, triangles and contacts inside the kernel. Warp runs CPU kernels
  single-threaded with ~10-20 us launch overhead, so this is the CPU path: one launch
  per ``step()`` call. Its orthotropic fabric loop (``fabric_group8``) evaluates
  ``LANES`` = 8 triangles at once on ``vec8`` values, with selects for the scalar
  routine's branches, and stores the lane results whole, which is what lets the compiler
  use SIMD registers (same equations; tested against ``fabric_triangle_forces``); its
  strain rates come from the edge vectors it stored at the previous substep (see
  ``fabric_group8``). One pass per free node then gathers its lanes (``gather_fabric8``),
  adds gravity, drag, the bending impulse and the contact accumulators, and integrates.
  Its hot loops read arrays through the raw accessors below (``ld_*``, ``row_*``,
  ``cell_*``).
* ``*_parallel`` kernels - one thread per (env, element); a substep is ~10 launches,
  captured in a CUDA graph by ``sim.py``. This is the GPU path (it also runs, slowly,
  on the CPU, which is how its equivalence with the fused path is tested).

Model (SI units; constitutive law in ``membrane_sim.fabric``)
-------------------------------------------------------------
Integrator, per substep ``dt``:
  1. servo tips: ``p += (1 - exp(-dt/tau)) (p* - p)`` (exact first-order lag toward
     the held target ``p*``; ``tau`` from ``[actuator].servo_time_constant``);
     lock nodes = tip + rest offset (rigid), velocity = tip velocity.
  2. forces on free nodes: gravity ``m g``, air drag ``-c_air A v``, fabric (per triangle
     gradient of ``A0 W(F)`` plus strain-rate damping), bending, contact reactions.
     Bending is soft and linear (``omega_b`` ~ 1e-2 of the fabric's top frequency), so it
     is applied as an impulse (multiple time stepping, Verlet-I / r-RESPA): ``k`` times
     its force on the first of every ``k = Params.bending_every`` substeps, none on the
     others. That composition of symplectic maps keeps the integrator symplectic (no
     energy drift, test_energy), where holding the force over the k substeps pumps
     energy into the fast fabric modes; ``sim.py`` derives ``k`` from ``omega_b k dt``.
  3. semi-implicit (symplectic) Euler with a linearly implicit diagonal for the
     dissipative terms: ``v += dt f / (m + dt D)``, ``x += dt v`` where ``D`` (N s/m) is a
     Gershgorin bound of the damping Jacobian (drag, strain-rate damping, contact
     damping, friction tangent). Elastic forces are explicit, so ``dt`` must respect
     the stability bound that ``sim.py`` derives from the stiffest fabric state.
     Opt-in selective mass scaling (``Params.mass_scale > 0``, ``SimConfig.mass_scaling``):
     ``m`` above becomes ``max(m, dt^2 K / (4 safety^2))`` with ``K`` the node's
     Gershgorin bound of the stiffness (fabric, from each triangle's Hessian bounds in
     ``stiffness_rows``; bending; contact normal stiffness), so the explicit update is
     stable at any strain; it changes the inertia of the nodes it touches.
  4. rigid objects: ``(M I + dt D_obj) dv = dt (F + M g)`` with ``D_obj`` the 3x3
     damping/friction Jacobian, ``w += dt I^-1 (tau - w x I w) / (1 + dt D_ang / I_min)``,
     ``x += dt v``, ``q += dt/2 (0, w) q`` normalised.

Contact (penalty, per object surface sample sphere of radius ``r_s``):
  * membrane: closest point ``q`` on each candidate triangle, skin ``s`` (half the fabric
    thickness); above the triangle plane, penetration ``r_s + s - |p - q|`` along
    ``(p - q)/|p - q|``; below it (the sample's projection inside the triangle, less than
    ``depth_max`` under), penetration ``r_s + s + depth`` along the triangle normal. Only
    the deepest triangle per sample acts. The reaction goes to the triangle's nodes by
    the barycentric weights of ``q``.
  * dome caps: a sphere of radius ``R_d`` centred ``h_d - R_d`` above each tip, the part
    above the tip's fabric plane.
  * other objects: sample sphere against sample sphere.
  Normal force ``f_n = max(0, k pen - c v_n)`` (N), Coulomb friction regularised over
  ``v_eps``: ``f_t = -mu f_n v_t / sqrt(|v_t|^2 + v_eps^2)``.

Broadphase: whenever the bound on relative motion since the last rebuild (the larger of
the tips' and the free nodes' travel, each a running sum over substeps of the fastest
speed x dt, plus the objects' surface travel: ``add_drift``) reaches
``broadphase_margin``, and at least every ``broadphase_every`` physics steps,
each object bins the membrane
triangles near it (grown by sample radius + skin + margin) and the dome caps into a
GRID x GRID grid over the box of its samples (only into cells a sample can reach before
the next rebuild); a sample then tests only its cell's entries, against each candidate's
plane and reach-grown box at the current positions (computed once per substep, on first
use). Lock triangles under a dome cap are not candidates (the cap covers the lock patch).

Stability guard: a non-finite or runaway node/object (speed above ``max_speed``) stops
that environment and records the substep in ``status`` (1-based); ``sim.py`` raises.
"""

# Warp needs typed constructors (float(0.0), int(0)) for variables mutated in loops.
# ruff: noqa: UP018
from __future__ import annotations

import warp as wp

wp.config.quiet = True
# No fast-math: the NaN guard relies on IEEE comparisons.
wp.set_module_options({"enable_backward": False})
# CPU: Warp's default flags cap LLVM's SLP vectoriser at recursion depth 4, which stops it
# short of the long lane-wise expression trees of ``fabric_group8``; LLVM's own depth (12)
# vectorises them (the fabric loop takes half the time). -ffp-contract=fast lets a*b + c
# across Warp's one-operation-per-statement code become FMAs (as NVRTC does by default on
# CUDA): 72 -> 373 FMAs in the fused kernel, ~2 % faster; not fast-math (IEEE compares and
# NaNs stay). The inline thresholds keep every function of the fused kernel inlined: one
# left out of line receives the Model/State structs by value, a copy of a few kB per call
# (two fabric_group8 call sites in fabric_pass_fused pushed it out of line at 9000: the
# step ran 28 % slower). Ignored on CUDA.
CPU_COMPILER_FLAGS = ("-march=native -ffp-contract=fast -mllvm=-inline-threshold=40000 "
                      "-mllvm=-inline-cold-callsite-threshold=3000")
wp.set_module_options({"cpu_compiler_flags": CPU_COMPILER_FLAGS})

LANES = 8            # triangles per SIMD group in the fused CPU path
vec8f = wp.types.vector(length=LANES, dtype=wp.float32)
vec8i = wp.types.vector(length=LANES, dtype=wp.int32)
TRI8_SLOTS = 12      # vec8 results per SIMD group: forces on its 3 nodes (xyz), 3 stiffness rows
GRID = 16            # contact grid cells per side, per object
GRID_SLOTS = 64      # triangles per grid cell
TIP_SLOTS = 4        # dome caps per grid cell


@wp.struct
class Fabric:
    kind: int                 # 0 orthotropic, 1 isotropic
    warp_e0: float            # N/m
    warp_k3: float            # N/m
    weft_e0: float
    weft_k3: float
    shear_g0: float           # N/m
    shear_g3: float           # N/m
    gate_strain: float        # fraction
    inv_gate_strain: float    # 1 / gate_strain
    lam: float                # N/m (isotropic)
    mu: float                 # N/m (isotropic)
    pretension: float         # N/m (isotropic)
    strain_rate_damping: float  # N s/m


@wp.struct
class Params:
    dt: float                 # substep, s
    gravity: wp.vec3          # m/s^2
    servo_alpha: float        # 1 - exp(-dt/tau)
    bending_stiffness: float  # N m
    friction: float           # Coulomb mu
    friction_velocity: float  # v_eps, m/s
    skin: float               # m
    depth_max: float          # m
    dome_radius: float        # m
    dome_height: float        # m
    lost_margin: float        # m
    x_min: float
    x_max: float
    y_min: float
    y_max: float
    z_lost: float             # m, below this an object is lost
    max_speed: float          # m/s
    broadphase_margin: float  # m
    max_drift: float          # m, bound on in-plane node motion from rest (broadphase cull)
    mass_scale: float         # s^2, dt^2 / (4 safety^2); 0 = no selective mass scaling
    bending_every: int        # substeps per bending impulse (see the module docstring)


@wp.struct
class Model:
    # membrane (static)
    tri: wp.array2d(dtype=wp.int32)          # (n_tri, 3)
    tri_ca: wp.array(dtype=wp.vec2)          # Dm^-1 a, 1/m
    tri_cb: wp.array(dtype=wp.vec2)          # Dm^-1 b, 1/m
    tri_area: wp.array(dtype=float)          # m^2
    active_tri: wp.array(dtype=wp.int32)     # non-lock triangles
    act_idx: wp.array(dtype=wp.vec3i)        # their nodes (packed, in active order)
    act_coef: wp.array(dtype=wp.vec4)        # their (ca, cb), 1/m
    act_area: wp.array(dtype=float)          # their reference areas, m^2
    tri8_node: wp.array2d(dtype=vec8i)       # (n_groups, 3) active triangles in groups of LANES
    tri8_coef: wp.array2d(dtype=vec8f)       # (n_groups, 5) ca0, ca1, cb0, cb1 (1/m), area (m^2)
    fab_row: wp.array(dtype=wp.int32)        # (n_free + 1,) CSR rows: free node -> its lanes
    fab_off: wp.array(dtype=wp.int32)        # float offset of the lane's force x in tri8_flat
    fab_koff: wp.array(dtype=wp.int32)       # float offset of its stiffness row bound
    node_mass: wp.array(dtype=float)         # kg
    node_damp: wp.array(dtype=float)         # static diagonal damping (drag + strain rate), N s/m
    node_drag: wp.array(dtype=float)         # c_air * area, N s/m
    node_kbend: wp.array(dtype=float)        # Gershgorin row bound of the bending stiffness, N/m
    free_nodes: wp.array(dtype=wp.int32)     # integrated nodes
    lock_nodes: wp.array(dtype=wp.int32)     # nodes on a lock patch
    lock_tip: wp.array(dtype=wp.int32)       # (n_nodes,) tip or -1
    lock_offset: wp.array(dtype=wp.vec3)     # (n_nodes,) m
    tip_lock_row: wp.array(dtype=wp.int32)   # (n_tips + 1,) CSR: tip -> its lock nodes
    tip_lock_node: wp.array(dtype=wp.int32)  # lock nodes grouped by tip
    tip_lock_offset: wp.array(dtype=wp.vec3)  # their rest offsets from the tip, m
    bend_nodes: wp.array2d(dtype=wp.int32)   # (n_bend, 4)
    bend_w: wp.array(dtype=wp.vec4)          # (n_bend,)
    bend_c: wp.array(dtype=float)            # 3/(A1+A2), 1/m^2
    bend_row: wp.array(dtype=wp.int32)       # (n_free + 1,) CSR rows of the bending operator
    bend_col: wp.array(dtype=wp.int32)       # node of each entry
    bend_val: wp.array(dtype=float)          # sum_e c_e K_e K_e^T entries, 1/m^2
    bend_trow: wp.array(dtype=wp.int32)      # (n_free + 1,) CSR rows of the folded lock columns
    bend_tcol: wp.array(dtype=wp.int32)      # tip of each entry
    bend_tval: wp.array(dtype=float)         # summed entries of that tip's lock nodes, 1/m^2
    bend_const: wp.array(dtype=wp.vec3)      # (n_free,) sum_j Q_kj lock_offset_j, m/m^2
    contact_tri: wp.array(dtype=wp.int32)    # triangles objects can touch
    contact_tri_rest: wp.array(dtype=wp.vec2)  # their rest centroids (xy), m
    # objects (static)
    obj_mass: wp.array(dtype=float)          # kg
    obj_inertia: wp.array(dtype=wp.mat33)    # body frame, kg m^2
    obj_inv_inertia: wp.array(dtype=wp.mat33)
    obj_sample_start: wp.array(dtype=wp.int32)
    obj_sample_count: wp.array(dtype=wp.int32)
    obj_sample_radius: wp.array(dtype=float)
    obj_contact_k: wp.array(dtype=float)     # N/m per sample (pressure stiffness x sample area)
    obj_contact_c: wp.array(dtype=float)     # N s/m per sample
    obj_bound_radius: wp.array(dtype=float)
    samples: wp.array(dtype=wp.vec3)         # body frame, m


@wp.struct
class State:
    x: wp.array2d(dtype=wp.vec3)        # (E, n_nodes) m
    v: wp.array2d(dtype=wp.vec3)        # (E, n_nodes) m/s
    f: wp.array2d(dtype=wp.vec3)        # scratch force, N
    damp: wp.array2d(dtype=float)       # scratch diagonal damping, N s/m
    stiff: wp.array2d(dtype=float)      # scratch Gershgorin stiffness row bound, N/m
    f_extra: wp.array2d(dtype=wp.vec3)  # (E, n_nodes) fused path: contact (and isotropic
    d_extra: wp.array2d(dtype=float)    # fabric) forces N, damping N s/m and stiffness
    k_extra: wp.array2d(dtype=float)    # bounds N/m, summed before the node pass resets them
    tri8_out: wp.array3d(dtype=vec8f)   # (E, n_groups, 12) scratch lane results (fused path):
                                        # forces on nodes 0-2 (x, y, z each), stiffness rows
    tri8_flat: wp.array2d(dtype=float)  # (E, n_groups * 12 * LANES) the same memory as floats
    tri8_edge: wp.array3d(dtype=vec8f)  # (E, n_groups, 6) the groups' edge vectors x1 - x0,
                                        # x2 - x0 (m) at the last fabric evaluation
    tips: wp.array2d(dtype=wp.vec3)     # (E, n_tips) m
    tip_vel: wp.array2d(dtype=wp.vec3)  # m/s
    targets: wp.array2d(dtype=wp.vec3)  # m
    obj_pos: wp.array2d(dtype=wp.vec3)  # (E, n_obj) m, centre of mass
    obj_rot: wp.array2d(dtype=wp.quat)  # body -> array frame (warp xyzw)
    obj_vel: wp.array2d(dtype=wp.vec3)  # m/s
    obj_angvel: wp.array2d(dtype=wp.vec3)  # rad/s, array frame
    obj_force: wp.array2d(dtype=wp.vec3)
    obj_torque: wp.array2d(dtype=wp.vec3)
    obj_damp: wp.array2d(dtype=wp.mat33)
    obj_damp_ang: wp.array2d(dtype=float)
    lost: wp.array2d(dtype=wp.int32)
    grid_origin: wp.array2d(dtype=wp.vec3)  # (E, n_obj) x0, y0 (m), 1 / cell size (1/m)
    grid_count: wp.array3d(dtype=wp.int32)  # (E, n_obj, GRID*GRID); -1: no sample reaches it
    grid_zmax: wp.array3d(dtype=float)      # (E, n_obj, GRID*GRID) m
    grid_cand: wp.array3d(dtype=wp.int32)   # (E, n_obj, GRID*GRID*GRID_SLOTS) candidate
                                            # indices (into cand_tri) binned per cell
    near_zmax: wp.array2d(dtype=float)      # (E, n_obj) m, highest membrane/dome point near
    grid_overflow: wp.array(dtype=wp.int32)  # (E,) triangles dropped from full grid cells
    cand_tri: wp.array3d(dtype=wp.int32)    # (E, n_obj, n_tri) triangles binned at the rebuild
    cand_plane: wp.array3d(dtype=wp.vec4)   # (E, n_obj, n_tri) this substep: each candidate's
                                            # unit normal and n . x0 (m),
    cand_box: wp.array3d(dtype=wp.vec4)     # and its xy box grown by the object's reach (m):
                                            # x min, y min, x max, y max
    cand_stamp: wp.array3d(dtype=wp.int32)  # (E, n_obj, n_tri) substep + 1 the frame is of
    cand_count: wp.array2d(dtype=wp.int32)  # (E, n_obj)
    near_tip: wp.array3d(dtype=wp.int32)   # (E, n_obj, GRID*GRID*TIP_SLOTS) domes per cell
    near_tip_count: wp.array3d(dtype=wp.int32)  # (E, n_obj, GRID*GRID)
    status: wp.array(dtype=wp.int32)       # (E,) 0 ok, else failing substep (1-based)
    drift: wp.array(dtype=float)           # (E,) m, bound on relative motion since the rebuild
    drift_parts: wp.array2d(dtype=float)   # (E, 3) m, its parts: the tips' (lock nodes',
                                           # domes') travel, the free nodes', the objects'
    speed_max: wp.array(dtype=float)       # (E,) m/s, this substep's fastest tip, then free
                                           # node (parallel path; tips_drift_parallel resets)
    obj_speed_max: wp.array(dtype=float)   # (E,) m/s, and fastest object surface (parallel path)
    since_rebuild: wp.array(dtype=wp.int32)  # (E,) substeps since the last contact rebuild
    rebuilds: wp.array(dtype=wp.int32)     # (E,) contact rebuilds since reset (diagnostic)
    substep: wp.array(dtype=wp.int32)      # (E,) substeps done since reset


# ----------------------------------------------------------------------------------
# raw element access for the hot loops
# ----------------------------------------------------------------------------------
# ``a[i]`` / ``a[e, i]`` in a Warp kernel wraps negative indices (``if (i < 0) i +=
# shape``) and multiplies each index by the array's runtime byte stride; in the fused CPU
# kernel's gathers that is most of a load's cost and it keeps LLVM from vectorising
# around it. These accessors skip both: indices must be in range and non-negative, and the
# last dimension contiguous (``sim.py`` allocates every array it passes with
# ``wp.zeros``/``wp.array``, which are, and checks it). Same values as the indexing
# operator; plain C++, so they compile for CUDA as well.
_ROW = ("(reinterpret_cast<decltype(a.data)>(reinterpret_cast<char*>(a.data)"
        " + size_t(e) * size_t(a.strides[0])))")


@wp.func_native("return a.data[i];")
def ld_i32(a: wp.array(dtype=wp.int32), i: int) -> wp.int32: ...


@wp.func_native("return a.data[i];")
def ld_f32(a: wp.array(dtype=float), i: int) -> float: ...


@wp.func_native("return a.data[i];")
def ld_vec3(a: wp.array(dtype=wp.vec3), i: int) -> wp.vec3: ...


@wp.func_native(f"return {_ROW}[i];")
def row_f32(a: wp.array2d(dtype=float), e: int, i: int) -> float: ...


@wp.func_native(f"return {_ROW}[i];")
def row_vec3(a: wp.array2d(dtype=wp.vec3), e: int, i: int) -> wp.vec3: ...


@wp.func_native(f"{_ROW}[i] = value;")
def set_row_f32(a: wp.array2d(dtype=float), e: int, i: int, value: float): ...


@wp.func_native(f"{_ROW}[i] = value;")
def set_row_vec3(a: wp.array2d(dtype=wp.vec3), e: int, i: int, value: wp.vec3): ...


@wp.func_native(f"return {_ROW}[i];")
def row_vec8f(a: wp.array2d(dtype=vec8f), e: int, i: int) -> vec8f: ...


@wp.func_native(f"return {_ROW}[i];")
def row_vec8i(a: wp.array2d(dtype=vec8i), e: int, i: int) -> vec8i: ...


_CELL = ("(reinterpret_cast<decltype(a.data)>(reinterpret_cast<char*>(a.data)"
         " + size_t(e) * size_t(a.strides[0]) + size_t(o) * size_t(a.strides[1])))")


@wp.func_native(f"return {_CELL}[i];")
def cell_i32(a: wp.array3d(dtype=wp.int32), e: int, o: int, i: int) -> wp.int32: ...


@wp.func_native(f"{_CELL}[i] = value;")
def set_cell_i32(a: wp.array3d(dtype=wp.int32), e: int, o: int, i: int, value: int): ...


@wp.func_native(f"{_CELL}[i] = value;")
def set_cell_f32(a: wp.array3d(dtype=float), e: int, o: int, i: int, value: float): ...


@wp.func_native(f"return {_CELL}[i];")
def cell_f32(a: wp.array3d(dtype=float), e: int, o: int, i: int) -> float: ...


@wp.func_native(f"return {_CELL}[i];")
def cell_vec4(a: wp.array3d(dtype=wp.vec4), e: int, o: int, i: int) -> wp.vec4: ...


@wp.func_native(f"{_CELL}[i] = value;")
def set_cell_vec4(a: wp.array3d(dtype=wp.vec4), e: int, o: int, i: int, value: wp.vec4): ...


@wp.func_native(f"return {_ROW}[i];")
def row_i32(a: wp.array2d(dtype=wp.int32), e: int, i: int) -> wp.int32: ...


# ----------------------------------------------------------------------------------
# constitutive helpers (value functions: small arguments, cheap calls)
# ----------------------------------------------------------------------------------
@wp.func
def fibre_tension(eps: float, e0: float, k3: float):
    if eps <= 0.0:
        return 0.0
    return e0 * eps + k3 * eps * eps * eps


@wp.func
def fibre_stiffness(eps: float, e0: float, k3: float):
    """Bound of the fibre term's Hessian in F: dT/deps (>= T / stretch), 0 when slack."""
    if eps <= 0.0:
        return 0.0
    return e0 + 3.0 * k3 * eps * eps


@wp.func
def fibre_energy(eps: float, e0: float, k3: float):
    if eps <= 0.0:
        return 0.0
    e2 = eps * eps
    return 0.5 * e0 * e2 + 0.25 * k3 * e2 * e2


@wp.func
def smooth_gate(u: float):
    t = wp.clamp(u, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@wp.func
def smooth_gate_slope(u: float):
    if u <= 0.0 or u >= 1.0:
        return 0.0
    return 6.0 * u * (1.0 - u)


@wp.func
def principal_stretch(la: float, lb: float, fab: float):
    """sqrt of the largest eigenvalue of [[la^2, fab], [fab, lb^2]]."""
    c00 = la * la
    c11 = lb * lb
    tr = c00 + c11
    det = c00 * c11 - fab * fab
    disc = wp.max(tr * tr - 4.0 * det, 0.0)
    return wp.sqrt(0.5 * (tr + wp.sqrt(disc)))


@wp.func
def principal_direction(la: float, lb: float, fab: float, lmax2: float):
    """Unit eigenvector (in the a, b basis) of [[la^2, fab], [fab, lb^2]] for lmax2."""
    c00 = la * la
    c11 = lb * lb
    n1 = wp.vec2(fab, lmax2 - c00)
    n2 = wp.vec2(lmax2 - c11, fab)
    l1 = wp.length(n1)
    l2 = wp.length(n2)
    if l1 < 1.0e-12 and l2 < 1.0e-12:
        if c00 >= c11:
            return wp.vec2(1.0, 0.0)
        return wp.vec2(0.0, 1.0)
    if l1 >= l2:
        return n1 / l1
    return n2 / l2


@wp.func
def fabric_triangle_forces(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, v0: wp.vec3, v1: wp.vec3,
                           v2: wp.vec3, ca: wp.vec2, cb: wp.vec2, area: float, fab: Fabric):
    """Forces (N) on nodes 1 and 2 of a triangle; node 0 gets minus their sum.

    ``-d(A0 W)/dx`` of the fabric energy plus the fibre strain-rate damping. ``ca, cb =
    Dm^-1 a, Dm^-1 b`` (1/m); for the isotropic kind a, b are the x, y axes, so they are
    the columns of ``Dm^-1``."""
    e1 = x1 - x0
    e2 = x2 - x0
    w1 = v1 - v0
    w2 = v2 - v0
    fa = e1 * ca[0] + e2 * ca[1]
    fb = e1 * cb[0] + e2 * cb[1]
    la = wp.max(wp.length(fa), 1.0e-9)
    lb = wp.max(wp.length(fb), 1.0e-9)
    # Reciprocals once: Warp divides vectors component by component, and divisions
    # dominate this routine's cost on the CPU.
    ila = 1.0 / la
    ilb = 1.0 / lb
    ua = fa * ila
    ub = fb * ilb
    # Strain-rate damping along the two reference axes (both kinds).
    pa = ua * (fab.strain_rate_damping * wp.dot(ua, w1 * ca[0] + w2 * ca[1]))
    pb = ub * (fab.strain_rate_damping * wp.dot(ub, w1 * cb[0] + w2 * cb[1]))
    g1 = wp.vec3(0.0)
    g2 = wp.vec3(0.0)
    hv = wp.vec3(0.0)
    if fab.kind == 0:
        pa = pa + ua * fibre_tension(la - 1.0, fab.warp_e0, fab.warp_k3)
        pb = pb + ub * fibre_tension(lb - 1.0, fab.weft_e0, fab.weft_k3)
        hv = wp.vec3(fibre_stiffness(la - 1.0, fab.warp_e0, fab.warp_k3),
                     fibre_stiffness(lb - 1.0, fab.weft_e0, fab.weft_k3), 0.0)
        fab_ = wp.dot(fa, fb)
        gam = fab_ * (ila * ilb)
        # eps_1 >= max fibre strain: a taut fibre past the gate strain means gate = 1
        # (no principal stretch needed, the common taut case).
        lmax = wp.max(la, lb)
        u = (lmax - 1.0) * fab.inv_gate_strain
        dc = la * la - lb * lb
        sq = float(0.0)
        if u < 1.0:
            sq = wp.sqrt(dc * dc + 4.0 * fab_ * fab_)
            lmax = wp.sqrt(0.5 * (la * la + lb * lb + sq))
            u = (lmax - 1.0) * fab.inv_gate_strain
        # |gamma| < 1e-6 carries a negligible shear stress; skipping it also keeps the
        # arithmetic out of float32 subnormals (very slow on CPUs) near the rest state.
        if u > 0.0 and wp.abs(gam) > 1.0e-6:
            gate = smooth_gate(u)
            g2s = gam * gam
            tau = fab.shear_g0 * gam + fab.shear_g3 * gam * g2s
            gt = gate * tau
            # |H| of gate * s(gamma) for a fixed gate: |grad gamma|^2 <= 1/la^2 + 1/lb^2 and
            # |hess gamma| <= (2 + 3|gamma|)(1/la^2 + 1/lb^2), so
            # h_s = (gate s'' + |gate s'| (2 + 3|gamma|)) (1/la^2 + 1/lb^2).
            hv = wp.vec3(hv[0], hv[1], (gate * (fab.shear_g0 + 3.0 * fab.shear_g3 * g2s)
                                        + wp.abs(gt) * (2.0 + 3.0 * wp.abs(gam)))
                         * (ila * ila + ilb * ilb))
            pa = pa + (ub - ua * gam) * (gt * ila)
            pb = pb + (ua - ub * gam) * (gt * ilb)
            slope = smooth_gate_slope(u) * fab.inv_gate_strain
            if slope > 0.0:
                # d eps_1 / d(fa, fb) from lambda_max = (tr + sq) / 2 of C in the (a, b)
                # basis: d lambda/d fa = fa + (dc fa + 2 fab fb) / sq (fb likewise).
                psi = 0.5 * fab.shear_g0 * g2s + 0.25 * fab.shear_g3 * g2s * g2s
                coef = psi * slope / (2.0 * lmax)
                if sq > 1.0e-9:
                    isq = 1.0 / sq
                    pa = pa + (fa + (fa * dc + fb * (2.0 * fab_)) * isq) * coef
                    pb = pb + (fb + (fb * (-dc) + fa * (2.0 * fab_)) * isq) * coef
                else:
                    pa = pa + fa * coef
                    pb = pb + fb * coef
        g1 = -(pa * ca[0] + pb * cb[0]) * area
        g2 = -(pa * ca[1] + pb * cb[1]) * area
    else:
        dm = wp.mat22(ca[0], cb[0], ca[1], cb[1])
        f0 = fa
        f1 = fb
        E00 = 0.5 * (wp.dot(f0, f0) - 1.0)
        E11 = 0.5 * (wp.dot(f1, f1) - 1.0)
        E01 = 0.5 * wp.dot(f0, f1)
        trE = E00 + E11
        S00 = fab.pretension + fab.lam * trE + 2.0 * fab.mu * E00
        S11 = fab.pretension + fab.lam * trE + 2.0 * fab.mu * E11
        S01 = 2.0 * fab.mu * E01
        P0 = f0 * S00 + f1 * S01
        P1 = f0 * S01 + f1 * S11
        g1 = -(P0 * dm[0, 0] + P1 * dm[0, 1] + pa * ca[0] + pb * cb[0]) * area
        g2 = -(P0 * dm[1, 0] + P1 * dm[1, 1] + pa * ca[1] + pb * cb[1]) * area
        # |d^2 W / dF^2| <= |S| + (lam + 2 mu) |F|^2 (Saint Venant-Kirchhoff + pretension)
        hv = wp.vec3(0.0, 0.0, wp.abs(S00) + wp.abs(S11) + 2.0 * wp.abs(S01)
                     + (fab.lam + 2.0 * fab.mu) * (wp.dot(f0, f0) + wp.dot(f1, f1)))
    return g1, g2, hv


@wp.func
def stiffness_rows(ca: wp.vec2, cb: wp.vec2, area: float, hv: wp.vec3):
    """Gershgorin bounds (N/m) of a triangle's stiffness rows at its nodes (0, 1, 2).

    The element stiffness is ``A0 (C (x) I)^T H (C (x) I)`` with ``C`` the 2 x 3 matrix
    of ``(ca_i, cb_i)`` and ``H`` the Hessian of W in (fa, fb); with ``hv`` = (bound of
    its warp block, weft block, whole-matrix bound of the coupled shear/isotropic part),
    row i's block norms sum to at most
    ``A0 (h_a |ca_i| S_a + h_b |cb_i| S_b + h_s r_i R)``, ``S_a = sum_j |ca_j|``,
    ``r_i = |(ca_i, cb_i)|``, ``R = sum_j r_j``."""
    a1 = wp.abs(ca[0])
    a2 = wp.abs(ca[1])
    a0 = wp.abs(ca[0] + ca[1])
    b1 = wp.abs(cb[0])
    b2 = wp.abs(cb[1])
    b0 = wp.abs(cb[0] + cb[1])
    r0 = wp.sqrt(a0 * a0 + b0 * b0)
    r1 = wp.sqrt(a1 * a1 + b1 * b1)
    r2 = wp.sqrt(a2 * a2 + b2 * b2)
    sa = (a0 + a1 + a2) * hv[0]
    sb = (b0 + b1 + b2) * hv[1]
    ss = (r0 + r1 + r2) * hv[2]
    return wp.vec3(a0 * sa + b0 * sb + r0 * ss, a1 * sa + b1 * sb + r1 * ss,
                   a2 * sa + b2 * sb + r2 * ss) * area


@wp.func
def fabric_triangle_energy(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, ca: wp.vec2, cb: wp.vec2,
                           area: float, fab: Fabric):
    """A0 W(F) in J (``ca, cb`` as in ``fabric_triangle_forces``)."""
    e1 = x1 - x0
    e2 = x2 - x0
    if fab.kind == 0:
        fa = e1 * ca[0] + e2 * ca[1]
        fb = e1 * cb[0] + e2 * cb[1]
        la = wp.max(wp.length(fa), 1.0e-9)
        lb = wp.max(wp.length(fb), 1.0e-9)
        fab_ = wp.dot(fa, fb)
        gam = fab_ / (la * lb)
        gate = smooth_gate((principal_stretch(la, lb, fab_) - 1.0) / fab.gate_strain)
        g2 = gam * gam
        psi = 0.5 * fab.shear_g0 * g2 + 0.25 * fab.shear_g3 * g2 * g2
        return area * (fibre_energy(la - 1.0, fab.warp_e0, fab.warp_k3)
                       + fibre_energy(lb - 1.0, fab.weft_e0, fab.weft_k3) + gate * psi)
    f0 = e1 * ca[0] + e2 * ca[1]
    f1 = e1 * cb[0] + e2 * cb[1]
    E00 = 0.5 * (wp.dot(f0, f0) - 1.0)
    E11 = 0.5 * (wp.dot(f1, f1) - 1.0)
    E01 = 0.5 * wp.dot(f0, f1)
    trE = E00 + E11
    return area * (fab.pretension * trE + 0.5 * fab.lam * trE * trE
                   + fab.mu * (E00 * E00 + E11 * E11 + 2.0 * E01 * E01))


@wp.func
def accumulate_triangle(e: int, k: int, idx: wp.array(dtype=wp.vec3i),
                        coef: wp.array(dtype=wp.vec4), area: wp.array(dtype=float),
                        x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
                        f: wp.array2d(dtype=wp.vec3), stiff: wp.array2d(dtype=float),
                        want_stiff: int, fab: Fabric):
    """Fabric forces of active triangle k (packed static data: nodes, (ca, cb), area),
    and (``want_stiff`` != 0, i.e. mass scaling) its stiffness row bounds into ``stiff``."""
    ii = idx[k]
    c = coef[k]
    ca = wp.vec2(c[0], c[1])
    cb = wp.vec2(c[2], c[3])
    g1, g2, hv = fabric_triangle_forces(x[e, ii[0]], x[e, ii[1]], x[e, ii[2]], v[e, ii[0]],
                                        v[e, ii[1]], v[e, ii[2]], ca, cb, area[k], fab)
    wp.atomic_add(f, e, ii[1], g1)
    wp.atomic_add(f, e, ii[2], g2)
    wp.atomic_sub(f, e, ii[0], g1 + g2)
    if want_stiff != 0:
        rows = stiffness_rows(ca, cb, area[k], hv)
        wp.atomic_add(stiff, e, ii[0], rows[0])
        wp.atomic_add(stiff, e, ii[1], rows[1])
        wp.atomic_add(stiff, e, ii[2], rows[2])


@wp.func
def lanes_sqrt(a: vec8f):
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.sqrt(a[i])
    return r


@wp.func
def lanes_max(a: vec8f, s: float):
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.max(a[i], s)
    return r


@wp.func
def lanes_clamp01(a: vec8f):
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.clamp(a[i], 0.0, 1.0)
    return r


@wp.func
def lanes_abs(a: vec8f):
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.abs(a[i])
    return r


@wp.func
def lanes_above(a: vec8f, thr: float):
    """1 where |a| > thr, else 0."""
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.where(wp.abs(a[i]) > thr, 1.0, 0.0)
    return r


@wp.func
def lanes_recip_above(a: vec8f, thr: float):
    """1/a where a > thr, else 0."""
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.where(a[i] > thr, 1.0 / wp.max(a[i], thr), 0.0)
    return r


@wp.func
def lanes_recip(a: vec8f):
    r = vec8f()
    for i in range(LANES):
        r[i] = 1.0 / a[i]
    return r


@wp.func
def lanes_positive(a: vec8f):
    """1 where a > 0, else 0."""
    r = vec8f()
    for i in range(LANES):
        r[i] = wp.where(a[i] > 0.0, 1.0, 0.0)
    return r


@wp.func
def fabric_group8(e: int, g: int, model: Model, x: wp.array2d(dtype=wp.vec3),
                  v: wp.array2d(dtype=wp.vec3), out: wp.array3d(dtype=vec8f), want_stiff: int,
                  fab: Fabric, edges: wp.array3d(dtype=vec8f), from_edges: int, inv_dt: float):
    """Orthotropic fabric forces of the LANES active triangles of group g: the equations
    of ``fabric_triangle_forces`` (kind 0) evaluated lane-wise on vec8 values so the
    compiler emits SIMD arithmetic (Warp's CPU kernels are otherwise scalar); the branches
    there are selects here, with the same results. Padding lanes have zero area.

    The results go to ``out[e, g]`` (forces on nodes 0, 1 and 2 by component, then, with
    ``want_stiff``, the three stiffness row bounds), not straight to the nodes: whole
    vec8 stores are what LLVM's SLP vectoriser starts from, so storing them is what makes
    the arithmetic above SIMD (2x faster than scattering lane by lane from registers);
    ``gather_fabric8`` then sums them per free node.

    Strain rates need the edges' rates of change. With ``from_edges`` = 0 they come from
    the nodes' velocities ``v``; with ``from_edges`` = 1 from the edge vectors this routine
    stored in ``edges[e, g]`` at the previous substep: ``(edge - edge_prev) / dt``. Both
    are the same numbers up to rounding, because the integrator moves every node by
    exactly ``dt v`` (free nodes: ``x += dt v``; lock nodes: ``tip + offset`` with
    ``v = tip step / dt``), and the second needs no per-lane velocity loads: half the
    gathers of this routine. The fused kernel uses it after the first substep of each
    launch (the first one stores the edges)."""
    nn = row_vec8i(model.tri8_node, g, 0)
    n1 = row_vec8i(model.tri8_node, g, 1)
    n2 = row_vec8i(model.tri8_node, g, 2)
    e1x = vec8f()
    e1y = vec8f()
    e1z = vec8f()
    e2x = vec8f()
    e2y = vec8f()
    e2z = vec8f()
    w1x = vec8f()
    w1y = vec8f()
    w1z = vec8f()
    w2x = vec8f()
    w2y = vec8f()
    w2z = vec8f()
    # The position loads are written out in both branches: one shared loop before the
    # branch measured 1-2 % slower on the fused step (the hot branch compiles worse), and
    # still 1.1-1.5 % slower at d/4 with fabric_pass_fused's literal from_edges (bitwise
    # the same), so the two loops stay.
    if from_edges != 0:
        for j in range(LANES):
            p0 = row_vec3(x, e, nn[j])
            d1 = row_vec3(x, e, n1[j]) - p0
            d2 = row_vec3(x, e, n2[j]) - p0
            e1x[j] = d1[0]
            e1y[j] = d1[1]
            e1z[j] = d1[2]
            e2x[j] = d2[0]
            e2y[j] = d2[1]
            e2z[j] = d2[2]
        w1x = (e1x - edges[e, g, 0]) * inv_dt
        w1y = (e1y - edges[e, g, 1]) * inv_dt
        w1z = (e1z - edges[e, g, 2]) * inv_dt
        w2x = (e2x - edges[e, g, 3]) * inv_dt
        w2y = (e2y - edges[e, g, 4]) * inv_dt
        w2z = (e2z - edges[e, g, 5]) * inv_dt
    else:
        for j in range(LANES):
            p0 = row_vec3(x, e, nn[j])
            d1 = row_vec3(x, e, n1[j]) - p0
            d2 = row_vec3(x, e, n2[j]) - p0
            q0 = row_vec3(v, e, nn[j])
            u1 = row_vec3(v, e, n1[j]) - q0
            u2 = row_vec3(v, e, n2[j]) - q0
            e1x[j] = d1[0]
            e1y[j] = d1[1]
            e1z[j] = d1[2]
            e2x[j] = d2[0]
            e2y[j] = d2[1]
            e2z[j] = d2[2]
            w1x[j] = u1[0]
            w1y[j] = u1[1]
            w1z[j] = u1[2]
            w2x[j] = u2[0]
            w2y[j] = u2[1]
            w2z[j] = u2[2]
    edges[e, g, 0] = e1x
    edges[e, g, 1] = e1y
    edges[e, g, 2] = e1z
    edges[e, g, 3] = e2x
    edges[e, g, 4] = e2y
    edges[e, g, 5] = e2z
    a0 = row_vec8f(model.tri8_coef, g, 0)
    a1 = row_vec8f(model.tri8_coef, g, 1)
    b0 = row_vec8f(model.tri8_coef, g, 2)
    b1 = row_vec8f(model.tri8_coef, g, 3)
    area = row_vec8f(model.tri8_coef, g, 4)
    one = vec8f(1.0)
    fax = wp.cw_mul(e1x, a0) + wp.cw_mul(e2x, a1)
    fay = wp.cw_mul(e1y, a0) + wp.cw_mul(e2y, a1)
    faz = wp.cw_mul(e1z, a0) + wp.cw_mul(e2z, a1)
    fbx = wp.cw_mul(e1x, b0) + wp.cw_mul(e2x, b1)
    fby = wp.cw_mul(e1y, b0) + wp.cw_mul(e2y, b1)
    fbz = wp.cw_mul(e1z, b0) + wp.cw_mul(e2z, b1)
    la2 = wp.cw_mul(fax, fax) + wp.cw_mul(fay, fay) + wp.cw_mul(faz, faz)
    lb2 = wp.cw_mul(fbx, fbx) + wp.cw_mul(fby, fby) + wp.cw_mul(fbz, fbz)
    la = lanes_max(lanes_sqrt(la2), 1.0e-9)
    lb = lanes_max(lanes_sqrt(lb2), 1.0e-9)
    ila = lanes_recip(la)
    ilb = lanes_recip(lb)
    # strain rates along the reference axes: ua . (w1 ca0 + w2 ca1)
    rax = wp.cw_mul(w1x, a0) + wp.cw_mul(w2x, a1)
    ray = wp.cw_mul(w1y, a0) + wp.cw_mul(w2y, a1)
    raz = wp.cw_mul(w1z, a0) + wp.cw_mul(w2z, a1)
    rbx = wp.cw_mul(w1x, b0) + wp.cw_mul(w2x, b1)
    rby = wp.cw_mul(w1y, b0) + wp.cw_mul(w2y, b1)
    rbz = wp.cw_mul(w1z, b0) + wp.cw_mul(w2z, b1)
    dra = wp.cw_mul(wp.cw_mul(fax, rax) + wp.cw_mul(fay, ray) + wp.cw_mul(faz, raz), ila)
    drb = wp.cw_mul(wp.cw_mul(fbx, rbx) + wp.cw_mul(fby, rby) + wp.cw_mul(fbz, rbz), ilb)
    # tension-only fibres: T(eps) = e0 eps + k3 eps^3 for eps > 0
    ea = lanes_max(la - one, 0.0)
    eb = lanes_max(lb - one, 0.0)
    ea2 = wp.cw_mul(ea, ea)
    eb2 = wp.cw_mul(eb, eb)
    ta = dra * fab.strain_rate_damping + wp.cw_mul(ea, vec8f(fab.warp_e0) + ea2 * fab.warp_k3)
    tb = drb * fab.strain_rate_damping + wp.cw_mul(eb, vec8f(fab.weft_e0) + eb2 * fab.weft_k3)
    # gated shear; |gamma| <= 1e-6 carries none (as the scalar routine)
    fab_ = wp.cw_mul(fax, fbx) + wp.cw_mul(fay, fby) + wp.cw_mul(faz, fbz)
    gam = wp.cw_mul(fab_, wp.cw_mul(ila, ilb))
    gam = wp.cw_mul(gam, lanes_above(gam, 1.0e-6))
    dc = la2 - lb2
    sq = lanes_sqrt(wp.cw_mul(dc, dc) + wp.cw_mul(fab_, fab_) * 4.0)
    lmax = lanes_sqrt((la2 + lb2 + sq) * 0.5)
    u = lanes_clamp01((lmax - one) * fab.inv_gate_strain)
    gate = wp.cw_mul(wp.cw_mul(u, u), vec8f(3.0) - u * 2.0)
    g2s = wp.cw_mul(gam, gam)
    gt = wp.cw_mul(gate, wp.cw_mul(gam, vec8f(fab.shear_g0) + g2s * fab.shear_g3))
    slope = wp.cw_mul(u, one - u) * (6.0 * fab.inv_gate_strain)
    psi = wp.cw_mul(g2s, vec8f(0.5 * fab.shear_g0) + g2s * (0.25 * fab.shear_g3))
    coef = wp.cw_div(wp.cw_mul(psi, slope), lanes_max(lmax, 1.0e-9) * 2.0)  # 0 when padded
    ci = wp.cw_mul(coef, lanes_recip_above(sq, 1.0e-9))
    # pa = fa (ta/la - gam gt/la^2 + coef + dc ci) + fb (gt/(la lb) + 2 fab ci), pb alike
    gti = wp.cw_mul(gt, ila)
    gtj = wp.cw_mul(gt, ilb)
    cross = wp.cw_mul(fab_, ci) * 2.0
    sa_a = wp.cw_mul(ta, ila) - wp.cw_mul(wp.cw_mul(gam, gti), ila) + coef + wp.cw_mul(dc, ci)
    sa_b = wp.cw_mul(gti, ilb) + cross
    sb_b = wp.cw_mul(tb, ilb) - wp.cw_mul(wp.cw_mul(gam, gtj), ilb) + coef - wp.cw_mul(dc, ci)
    sb_a = wp.cw_mul(gtj, ila) + cross
    pax = wp.cw_mul(fax, sa_a) + wp.cw_mul(fbx, sa_b)
    pay = wp.cw_mul(fay, sa_a) + wp.cw_mul(fby, sa_b)
    paz = wp.cw_mul(faz, sa_a) + wp.cw_mul(fbz, sa_b)
    pbx = wp.cw_mul(fbx, sb_b) + wp.cw_mul(fax, sb_a)
    pby = wp.cw_mul(fby, sb_b) + wp.cw_mul(fay, sb_a)
    pbz = wp.cw_mul(fbz, sb_b) + wp.cw_mul(faz, sb_a)
    m1a = -wp.cw_mul(a0, area)
    m1b = -wp.cw_mul(b0, area)
    m2a = -wp.cw_mul(a1, area)
    m2b = -wp.cw_mul(b1, area)
    g1x = wp.cw_mul(pax, m1a) + wp.cw_mul(pbx, m1b)
    g1y = wp.cw_mul(pay, m1a) + wp.cw_mul(pby, m1b)
    g1z = wp.cw_mul(paz, m1a) + wp.cw_mul(pbz, m1b)
    g2x = wp.cw_mul(pax, m2a) + wp.cw_mul(pbx, m2b)
    g2y = wp.cw_mul(pay, m2a) + wp.cw_mul(pby, m2b)
    g2z = wp.cw_mul(paz, m2a) + wp.cw_mul(pbz, m2b)
    out[e, g, 0] = -(g1x + g2x)
    out[e, g, 1] = -(g1y + g2y)
    out[e, g, 2] = -(g1z + g2z)
    out[e, g, 3] = g1x
    out[e, g, 4] = g1y
    out[e, g, 5] = g1z
    out[e, g, 6] = g2x
    out[e, g, 7] = g2y
    out[e, g, 8] = g2z
    if want_stiff != 0:
        # stiffness row bounds, as stiffness_rows with hv of fabric_triangle_forces
        ha = wp.cw_mul(lanes_positive(ea), vec8f(fab.warp_e0) + ea2 * (3.0 * fab.warp_k3))
        hb = wp.cw_mul(lanes_positive(eb), vec8f(fab.weft_e0) + eb2 * (3.0 * fab.weft_k3))
        il2 = wp.cw_mul(ila, ila) + wp.cw_mul(ilb, ilb)
        hs = wp.cw_mul(wp.cw_mul(gate, vec8f(fab.shear_g0) + g2s * (3.0 * fab.shear_g3))
                       + wp.cw_mul(lanes_abs(gt), vec8f(2.0) + lanes_abs(gam) * 3.0), il2)
        hs = wp.cw_mul(hs, lanes_above(gam, 0.0))
        c1 = lanes_abs(a0)
        c2 = lanes_abs(a1)
        c0 = lanes_abs(a0 + a1)
        d1_ = lanes_abs(b0)
        d2_ = lanes_abs(b1)
        d0_ = lanes_abs(b0 + b1)
        r0 = lanes_sqrt(wp.cw_mul(c0, c0) + wp.cw_mul(d0_, d0_))
        r1 = lanes_sqrt(wp.cw_mul(c1, c1) + wp.cw_mul(d1_, d1_))
        r2 = lanes_sqrt(wp.cw_mul(c2, c2) + wp.cw_mul(d2_, d2_))
        sa = wp.cw_mul(c0 + c1 + c2, ha)
        sb = wp.cw_mul(d0_ + d1_ + d2_, hb)
        ss = wp.cw_mul(r0 + r1 + r2, hs)
        k0 = wp.cw_mul(wp.cw_mul(c0, sa) + wp.cw_mul(d0_, sb) + wp.cw_mul(r0, ss), area)
        k1 = wp.cw_mul(wp.cw_mul(c1, sa) + wp.cw_mul(d1_, sb) + wp.cw_mul(r1, ss), area)
        k2 = wp.cw_mul(wp.cw_mul(c2, sa) + wp.cw_mul(d2_, sb) + wp.cw_mul(r2, ss), area)
        out[e, g, 9] = k0
        out[e, g, 10] = k1
        out[e, g, 11] = k2


@wp.func
def gather_fabric8(e: int, k: int, model: Model, flat: wp.array2d(dtype=float),
                   want_stiff: int):
    """Fabric force (N) on free node k (index into ``free_nodes``) and its stiffness row
    bound (N/m, with ``want_stiff``): the sum of the lane results of its triangles, read
    from ``flat`` (the float view of ``fabric_group8``'s ``out``) at the offsets listed in
    ``fab_row``/``fab_off`` (component x; y and z follow LANES floats apart) and
    ``fab_koff``. A gather per free node: lock nodes, whose forces nothing reads, get none,
    and no node is written twice."""
    acc = wp.vec3(0.0)
    acc2 = wp.vec3(0.0)
    ks = float(0.0)
    q = ld_i32(model.fab_row, k)
    end = ld_i32(model.fab_row, k + 1)
    while q + 1 < end:  # two running sums (see bending_row)
        o = ld_i32(model.fab_off, q)
        o2 = ld_i32(model.fab_off, q + 1)
        acc = acc + wp.vec3(row_f32(flat, e, o), row_f32(flat, e, o + LANES),
                            row_f32(flat, e, o + 2 * LANES))
        acc2 = acc2 + wp.vec3(row_f32(flat, e, o2), row_f32(flat, e, o2 + LANES),
                              row_f32(flat, e, o2 + 2 * LANES))
        q += 2
    if q < end:
        o = ld_i32(model.fab_off, q)
        acc = acc + wp.vec3(row_f32(flat, e, o), row_f32(flat, e, o + LANES),
                            row_f32(flat, e, o + 2 * LANES))
    if want_stiff != 0:
        q = ld_i32(model.fab_row, k)
        while q < end:
            ks = ks + row_f32(flat, e, ld_i32(model.fab_koff, q))
            q += 1
    return acc + acc2, ks


@wp.func
def accumulate_fabric8(e: int, model: Model, x: wp.array2d(dtype=wp.vec3),
                       v: wp.array2d(dtype=wp.vec3), out: wp.array3d(dtype=vec8f),
                       flat: wp.array2d(dtype=float), f: wp.array2d(dtype=wp.vec3),
                       stiff: wp.array2d(dtype=float), want_stiff: int, fab: Fabric,
                       edges: wp.array3d(dtype=vec8f)):
    """Orthotropic fabric forces (and, with ``want_stiff``, stiffness row bounds) of every
    active triangle of env e added to the free nodes' ``f`` (``stiff``): every group
    computed, then gathered per free node (the fused kernel does the gather inside its
    per-node force pass instead)."""
    for g in range(model.tri8_node.shape[0]):
        fabric_group8(e, g, model, x, v, out, want_stiff, fab, edges, 0, 0.0)
    for k in range(model.free_nodes.shape[0]):
        n = model.free_nodes[k]
        fk, kk = gather_fabric8(e, k, model, flat, want_stiff)
        f[e, n] = f[e, n] + fk
        if want_stiff != 0:
            stiff[e, n] = stiff[e, n] + kk


@wp.func
def accumulate_bending(e: int, k: int, nodes: wp.array2d(dtype=wp.int32),
                       w: wp.array(dtype=wp.vec4), c: wp.array(dtype=float),
                       x: wp.array2d(dtype=wp.vec3), f: wp.array2d(dtype=wp.vec3),
                       stiffness: float):
    wk = w[k]
    n0 = nodes[k, 0]
    n1 = nodes[k, 1]
    n2 = nodes[k, 2]
    n3 = nodes[k, 3]
    s = x[e, n0] * wk[0] + x[e, n1] * wk[1] + x[e, n2] * wk[2] + x[e, n3] * wk[3]
    s = s * (-stiffness * c[k])
    wp.atomic_add(f, e, n0, s * wk[0])
    wp.atomic_add(f, e, n1, s * wk[1])
    wp.atomic_add(f, e, n2, s * wk[2])
    wp.atomic_add(f, e, n3, s * wk[3])


@wp.func
def bending_row(e: int, k: int, model: Model, x: wp.array2d(dtype=wp.vec3),
                tips: wp.array2d(dtype=wp.vec3)):
    """Row k (free node k) of the constant bending operator applied to the positions:
    ``sum_j Q_kj x_j`` (m/m^2); the force is ``-B`` times it. Same forces as the per-edge
    stencils (``accumulate_bending``), gathered per node: no atomics, no lock-node rows.
    Lock-node columns are folded into their tips (``sim._bending_rows_folded``): a lock
    node is at ``tip + offset`` whenever this is evaluated."""
    # Two running sums, two entries per iteration: one sum's chain of dependent adds
    # sets the pace otherwise.
    acc = ld_vec3(model.bend_const, k)
    acc2 = wp.vec3(0.0)
    q = ld_i32(model.bend_row, k)
    end = ld_i32(model.bend_row, k + 1)
    while q + 1 < end:
        acc = acc + row_vec3(x, e, ld_i32(model.bend_col, q)) * ld_f32(model.bend_val, q)
        acc2 = acc2 + (row_vec3(x, e, ld_i32(model.bend_col, q + 1))
                       * ld_f32(model.bend_val, q + 1))
        q += 2
    if q < end:
        acc = acc + row_vec3(x, e, ld_i32(model.bend_col, q)) * ld_f32(model.bend_val, q)
    q = ld_i32(model.bend_trow, k)
    end = ld_i32(model.bend_trow, k + 1)
    while q < end:
        acc2 = acc2 + row_vec3(tips, e, ld_i32(model.bend_tcol, q)) * ld_f32(model.bend_tval, q)
        q += 1
    return acc + acc2


# ----------------------------------------------------------------------------------
# contact helpers
# ----------------------------------------------------------------------------------
@wp.func
def closest_point_barycentric(pt: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """Barycentric weights (wa, wb, wc) of the point of triangle abc closest to pt
    (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = pt - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.vec3(1.0, 0.0, 0.0)
    bp = pt - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.vec3(0.0, 1.0, 0.0)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return wp.vec3(1.0 - v, v, 0.0)
    cp = pt - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.vec3(0.0, 0.0, 1.0)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return wp.vec3(1.0 - w, 0.0, w)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vec3(0.0, 1.0 - w, w)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return wp.vec3(1.0 - v - w, v, w)


@wp.func
def contact_force(normal: wp.vec3, pen: float, v_rel: wp.vec3, k: float, c: float,
                  mu: float, v_eps: float):
    """Penalty normal force + regularised Coulomb friction on the sample (N), and the
    friction's tangent damping ``d|f_t|/d|v_t|`` (N s/m) for the implicit diagonal."""
    vn = wp.dot(v_rel, normal)
    fn = wp.max(k * pen - c * vn, 0.0)
    vt = v_rel - normal * vn
    s2 = wp.dot(vt, vt) + v_eps * v_eps
    s = wp.sqrt(s2)
    force = normal * fn - vt * (mu * fn / s)
    return force, mu * fn * v_eps * v_eps / (s2 * s)


@wp.func
def contact_damping_matrix(normal: wp.vec3, c_norm: float, c_fric: float):
    nn = wp.outer(normal, normal)
    return nn * c_norm + (wp.identity(n=3, dtype=float) - nn) * c_fric


@wp.func
def membrane_contact_search(e: int, o: int, pw: wp.vec3, cell: int, reach: float,
                            depth_max: float, x: wp.array2d(dtype=wp.vec3),
                            tri: wp.array2d(dtype=wp.int32),
                            grid_count: wp.array3d(dtype=wp.int32),
                            grid_zmax: wp.array3d(dtype=float),
                            grid_cand: wp.array3d(dtype=wp.int32),
                            cand_tri: wp.array3d(dtype=wp.int32),
                            cand_plane: wp.array3d(dtype=wp.vec4),
                            cand_box: wp.array3d(dtype=wp.vec4),
                            cand_stamp: wp.array3d(dtype=wp.int32), stamp: int):
    """Deepest contact of the sample sphere (centre pw, radius reach) with the triangles
    binned in its grid cell (``grid_cell``): (triangle or -1, barycentric weights, normal,
    penetration m).
    ``cand_plane``/``cand_box`` hold each candidate's plane and reach-grown xy box at the
    current positions (``candidate_frame``): computed once per substep, by the first
    sample whose cell lists the candidate (``cand_stamp`` != ``stamp``, the substep's
    number), not once per sample, and not at all for candidates no sample near the
    membrane lists (about half of them at d/4 in the benchmark scene: 92 of 197)."""
    best_pen = float(0.0)
    best_t = int(-1)
    best_b = wp.vec3(0.0)
    best_n = wp.vec3(0.0, 0.0, 1.0)
    if pw[2] > cell_f32(grid_zmax, e, o, cell):  # the cell's top includes reach + margin
        return best_t, best_b, best_n, best_pen
    slot = cell * GRID_SLOTS
    end = slot + cell_i32(grid_count, e, o, cell)
    while slot < end:  # (a while loop, see the fused kernel's header)
        c_k = cell_i32(grid_cand, e, o, slot)
        slot += 1
        if cell_i32(cand_stamp, e, o, c_k) != stamp:
            candidate_frame(e, o, c_k, reach, tri, x, cand_tri, cand_plane, cand_box,
                            cand_stamp, stamp)
        # Exact early outs before the closest point (they only skip triangles whose
        # penetration would be 0): a sample outside the triangle's current xy box grown
        # by the reach is farther than the reach from it (above the plane) and does not
        # project into it (below); the plane distance bounds the distance to the triangle
        # from below, and a sample deeper than depth_max under the plane is never pushed
        # (a degenerate triangle's plane puts every sample far above it).
        box = cell_vec4(cand_box, e, o, c_k)
        if pw[0] < box[0] or pw[0] > box[2] or pw[1] < box[1] or pw[1] > box[3]:
            continue
        pl = cell_vec4(cand_plane, e, o, c_k)
        nrm = wp.vec3(pl[0], pl[1], pl[2])
        sp = wp.dot(pw, nrm) - pl[3]
        if sp >= reach or sp <= -depth_max:
            continue
        t = cell_i32(cand_tri, e, o, c_k)
        a = row_vec3(x, e, row_i32(tri, t, 0))
        b = row_vec3(x, e, row_i32(tri, t, 1))
        c = row_vec3(x, e, row_i32(tri, t, 2))
        bc = closest_point_barycentric(pw, a, b, c)
        q = a * bc[0] + b * bc[1] + c * bc[2]
        diff = pw - q
        sd = wp.dot(diff, nrm)
        pen = float(0.0)
        nvec = nrm
        if sd >= 0.0:
            dist = wp.length(diff)
            if dist < reach:
                pen = reach - dist
                if dist > 1.0e-9:
                    nvec = diff / dist
        else:
            inside = bc[0] > 1.0e-6 and bc[1] > 1.0e-6 and bc[2] > 1.0e-6
            if inside and -sd < depth_max:
                pen = reach - sd
        if pen > best_pen:
            best_pen = pen
            best_t = t
            best_b = bc
            best_n = nvec
    return best_t, best_b, best_n, best_pen


@wp.func
def candidate_frame(e: int, o: int, k: int, reach: float, tri: wp.array2d(dtype=wp.int32),
                    x: wp.array2d(dtype=wp.vec3), cand_tri: wp.array3d(dtype=wp.int32),
                    cand_plane: wp.array3d(dtype=wp.vec4), cand_box: wp.array3d(dtype=wp.vec4),
                    cand_stamp: wp.array3d(dtype=wp.int32), stamp: int):
    """Candidate k of object o: unit normal and offset (n, n . a) of its triangle's plane
    (a degenerate triangle gets (0, -1e30): every point is then far above it) and its
    xy box grown by ``reach`` (m), at the current positions; marked with ``stamp``."""
    t = cell_i32(cand_tri, e, o, k)
    a = row_vec3(x, e, row_i32(tri, t, 0))
    b = row_vec3(x, e, row_i32(tri, t, 1))
    c = row_vec3(x, e, row_i32(tri, t, 2))
    nrm = wp.cross(b - a, c - a)
    ln = wp.length(nrm)
    plane = wp.vec4(0.0, 0.0, 0.0, -1.0e30)
    if ln >= 1.0e-14:
        nrm = nrm * (1.0 / ln)
        plane = wp.vec4(nrm[0], nrm[1], nrm[2], wp.dot(nrm, a))
    set_cell_vec4(cand_plane, e, o, k, plane)
    set_cell_vec4(cand_box, e, o, k, wp.vec4(
        wp.min(wp.min(a[0], b[0]), c[0]) - reach, wp.min(wp.min(a[1], b[1]), c[1]) - reach,
        wp.max(wp.max(a[0], b[0]), c[0]) + reach, wp.max(wp.max(a[1], b[1]), c[1]) + reach))
    set_cell_i32(cand_stamp, e, o, k, stamp)


@wp.func
def apply_membrane_reaction(e: int, t: int, bc: wp.vec3, force: wp.vec3, c: float, kc: float,
                            tri: wp.array2d(dtype=wp.int32), lock_tip: wp.array(dtype=wp.int32),
                            f: wp.array2d(dtype=wp.vec3), damp: wp.array2d(dtype=float),
                            stiff: wp.array2d(dtype=float)):
    """Reaction on the triangle's free nodes, with its damping (N s/m) and normal
    stiffness row bound ``kc w_k sum_l w_l = kc w_k`` (N/m; ``kc`` = 0: no stiffness
    bound is wanted, and ``stiff`` is left alone)."""
    for k in range(3):
        n = tri[t, k]
        if lock_tip[n] < 0:
            wp.atomic_sub(f, e, n, force * bc[k])
            wp.atomic_add(damp, e, n, c * bc[k])
            if kc > 0.0:
                wp.atomic_add(stiff, e, n, kc * bc[k])


@wp.func
def dome_contacts(e: int, o: int, cell: int, pw: wp.vec3, vp: wp.vec3, rad: float, kc: float,
                  cc: float, tips: wp.array2d(dtype=wp.vec3), tip_vel: wp.array2d(dtype=wp.vec3),
                  near_tip: wp.array3d(dtype=wp.int32), near_tip_count: wp.array3d(dtype=wp.int32),
                  p: Params):
    """Sum of the dome-cap contact forces on one sample (domes binned in its grid cell):
    (force N, damping matrix N s/m, scalar damping N s/m)."""
    force = wp.vec3(0.0)
    dmat = wp.mat33(0.0)
    dsum = float(0.0)
    slot = cell * TIP_SLOTS
    end = slot + near_tip_count[e, o, cell]
    while slot < end:
        t = near_tip[e, o, slot]
        slot += 1
        tip = tips[e, t]
        centre = tip + wp.vec3(0.0, 0.0, p.dome_height - p.dome_radius)
        diff = pw - centre
        dist = wp.length(diff)
        if dist < p.dome_radius + rad and dist > 1.0e-9:
            nvec = diff / dist
            if centre[2] + p.dome_radius * nvec[2] >= tip[2]:
                fk, cf = contact_force(nvec, p.dome_radius + rad - dist, vp - tip_vel[e, t], kc,
                                       cc, p.friction, p.friction_velocity)
                force = force + fk
                dmat = dmat + contact_damping_matrix(nvec, cc, cf)
                dsum = dsum + cc + cf
    return force, dmat, dsum


@wp.func
def grid_cell(e: int, o: int, pw: wp.vec3, grid_origin: wp.array2d(dtype=wp.vec3)):
    """Index of the contact-grid cell of object o holding the point pw."""
    g = grid_origin[e, o]
    return grid_index(pw[0], pw[1], g[0], g[1], g[2])


@wp.func
def grid_index(px: float, py: float, x0: float, y0: float, inv_cs: float):
    """Cell of the point (px, py) in the grid with corner (x0, y0) and cells 1/inv_cs
    wide, clamped to the grid; the broadphase bins with the same arithmetic, so a point
    inside a binned box always lands in one of the box's cells."""
    return grid_coord(py, y0, inv_cs) * GRID + grid_coord(px, x0, inv_cs)


@wp.func
def grid_coord(v: float, v0: float, inv_cs: float):
    """Column (or row) of coordinate v in a grid starting at v0 with cells 1/inv_cs wide,
    clamped to the grid: the one formula both the sample lookup and the binning use."""
    return wp.clamp(int(wp.floor((v - v0) * inv_cs)), 0, GRID - 1)


@wp.func
def object_pair_contacts(e: int, o: int, pw: wp.vec3, vp: wp.vec3, r: wp.vec3, rad: float,
                         model: Model, state: State, p: Params):
    """Sample of object o against every other object's samples (atomics on both)."""
    kc = model.obj_contact_k[o]
    cc = model.obj_contact_c[o]
    for o2 in range(state.obj_pos.shape[1]):
        if o2 == o or state.lost[e, o2] != 0:
            continue
        pos2 = state.obj_pos[e, o2]
        rad2 = model.obj_sample_radius[o2]
        if wp.length(pw - pos2) > model.obj_bound_radius[o2] + rad:
            continue
        rot2 = wp.quat_to_matrix(state.obj_rot[e, o2])  # samples as in the object's own loop
        k2 = wp.min(kc, model.obj_contact_k[o2])
        c2 = wp.min(cc, model.obj_contact_c[o2])
        start = model.obj_sample_start[o2]
        for j2 in range(start, start + model.obj_sample_count[o2]):
            r2 = rot2 * model.samples[j2]
            diff = pw - (pos2 + r2)
            dist = wp.length(diff)
            if dist < rad + rad2 and dist > 1.0e-9:
                nvec = diff / dist
                vrel = vp - (state.obj_vel[e, o2] + wp.cross(state.obj_angvel[e, o2], r2))
                force, cf = contact_force(nvec, rad + rad2 - dist, vrel, k2, c2, p.friction,
                                          p.friction_velocity)
                # Each pair is visited from both sides: half here, half reversed on o2.
                fh = force * 0.5
                dm = contact_damping_matrix(nvec, 0.5 * c2, 0.5 * cf)
                wp.atomic_add(state.obj_force, e, o, fh)
                wp.atomic_add(state.obj_torque, e, o, wp.cross(r, fh))
                wp.atomic_add(state.obj_damp, e, o, dm)
                wp.atomic_add(state.obj_damp_ang, e, o, 0.5 * (c2 + cf) * wp.dot(r, r))
                wp.atomic_sub(state.obj_force, e, o2, fh)
                wp.atomic_sub(state.obj_torque, e, o2, wp.cross(r2, fh))
                wp.atomic_add(state.obj_damp, e, o2, dm)
                wp.atomic_add(state.obj_damp_ang, e, o2, 0.5 * (c2 + cf) * wp.dot(r2, r2))


@wp.func
def sample_contacts(e: int, o: int, j: int, model: Model, state: State, p: Params):
    """All contacts of sample j (global index) of object o; returns its (force N,
    torque N m, damping matrix N s/m, angular damping N m s) on the object."""
    pos = state.obj_pos[e, o]
    r = wp.quat_to_matrix(state.obj_rot[e, o]) * model.samples[j]  # as the fused path
    pw = pos + r
    vp = state.obj_vel[e, o] + wp.cross(state.obj_angvel[e, o], r)
    rad = model.obj_sample_radius[o]
    kc = model.obj_contact_k[o]
    cc = model.obj_contact_c[o]
    reach = rad + p.skin
    force = wp.vec3(0.0)
    dmat = wp.mat33(0.0)
    dsum = float(0.0)
    cell = grid_cell(e, o, pw, state.grid_origin)
    if pw[2] <= state.near_zmax[e, o]:
        t, bc, nrm, pen = membrane_contact_search(e, o, pw, cell, reach, p.depth_max, state.x,
                                                  model.tri, state.grid_count, state.grid_zmax,
                                                  state.grid_cand, state.cand_tri,
                                                  state.cand_plane, state.cand_box,
                                                  state.cand_stamp, state.substep[e] + 1)
        if t >= 0:
            i0 = model.tri[t, 0]
            i1 = model.tri[t, 1]
            i2 = model.tri[t, 2]
            vm = state.v[e, i0] * bc[0] + state.v[e, i1] * bc[1] + state.v[e, i2] * bc[2]
            fm, cf = contact_force(nrm, pen, vp - vm, kc, cc, p.friction, p.friction_velocity)
            apply_membrane_reaction(e, t, bc, fm, cc + cf, kc, model.tri, model.lock_tip,
                                    state.f, state.damp, state.stiff)
            force = force + fm
            dmat = dmat + contact_damping_matrix(nrm, cc, cf)
            dsum = dsum + cc + cf
    if p.dome_height > 0.0 and state.near_tip_count[e, o, cell] > 0:
        fd, dd, ds = dome_contacts(e, o, cell, pw, vp, rad, kc, cc, state.tips, state.tip_vel,
                                   state.near_tip, state.near_tip_count, p)
        force = force + fd
        dmat = dmat + dd
        dsum = dsum + ds
    if state.obj_pos.shape[1] > 1:
        object_pair_contacts(e, o, pw, vp, r, rad, model, state, p)
    return force, wp.cross(r, force), dmat, dsum * wp.dot(r, r)


@wp.func
def broadphase(e: int, o: int, model: Model, state: State, p: Params):
    """Bin the triangles near object o into its contact grid (GRID x GRID cells over the
    box of its samples + margin) and list the dome caps near it.

    Only cells a sample can reach before the next rebuild (within margin + skin of a
    sample's current xy) are live; the others get count -1 (nothing is binned there, and no
    sample can be there), and a triangle that overlaps no live cell is not a candidate: it
    gets no candidate entry. (For a yawed box the square grid reaches well outside its
    footprint; in the benchmark scene at d/4 this took 252 candidates to 197.)"""
    if state.lost[e, o] != 0:
        state.near_zmax[e, o] = -1.0e9
        state.cand_count[e, o] = 0
        return
    # The grid covers where the object's sample centres can be until the next rebuild:
    # their current box grown by the margin (the motion bound) and the skin, squared up.
    pos = state.obj_pos[e, o]
    rot = wp.quat_to_matrix(state.obj_rot[e, o])
    lo = wp.vec3(1.0e30)
    hi = wp.vec3(-1.0e30)
    start = model.obj_sample_start[o]
    end = start + model.obj_sample_count[o]
    j = start
    while j < end:
        pw = pos + rot * ld_vec3(model.samples, j)
        j += 1
        lo = wp.min(lo, pw)
        hi = wp.max(hi, pw)
    pad = p.broadphase_margin + p.skin
    half = 0.5 * wp.max(hi[0] - lo[0], hi[1] - lo[1]) + pad
    c = (lo + hi) * 0.5
    cs = 2.0 * half / float(GRID)
    x0 = c[0] - half
    y0 = c[1] - half
    z_low = lo[2] - pad
    inv_cs = 1.0 / cs
    state.grid_origin[e, o] = wp.vec3(x0, y0, inv_cs)
    k = int(0)
    while k < GRID * GRID:
        set_cell_i32(state.grid_count, e, o, k, -1)
        set_cell_f32(state.grid_zmax, e, o, k, -1.0e9)
        set_cell_i32(state.near_tip_count, e, o, k, 0)
        k += 1
    j = start
    while j < end:
        pw = pos + rot * ld_vec3(model.samples, j)
        j += 1
        ix0 = grid_coord(pw[0] - pad, x0, inv_cs)
        ix1 = grid_coord(pw[0] + pad, x0, inv_cs)
        iy = grid_coord(pw[1] - pad, y0, inv_cs)
        iy1 = grid_coord(pw[1] + pad, y0, inv_cs)
        while iy <= iy1:
            c0 = iy * GRID + ix0
            c1 = c0 + ix1 - ix0
            iy += 1
            while c0 <= c1:
                set_cell_i32(state.grid_count, e, o, c0, 0)
                c0 += 1
    grow = model.obj_sample_radius[o] + p.skin + p.broadphase_margin
    zmax_all = float(-1.0e9)
    n_cand = int(0)
    cull = half + grow + p.max_drift
    k = int(0)
    n_contact = model.contact_tri.shape[0]
    while k < n_contact:
        rest = model.contact_tri_rest[k]
        t = ld_i32(model.contact_tri, k)
        k += 1
        if wp.abs(rest[0] - c[0]) > cull or wp.abs(rest[1] - c[1]) > cull:
            continue
        a = row_vec3(state.x, e, row_i32(model.tri, t, 0))
        b = row_vec3(state.x, e, row_i32(model.tri, t, 1))
        d = row_vec3(state.x, e, row_i32(model.tri, t, 2))
        lo_x = wp.min(wp.min(a[0], b[0]), d[0]) - grow
        hi_x = wp.max(wp.max(a[0], b[0]), d[0]) + grow
        lo_y = wp.min(wp.min(a[1], b[1]), d[1]) - grow
        hi_y = wp.max(wp.max(a[1], b[1]), d[1]) + grow
        hi_z = wp.max(wp.max(a[2], b[2]), d[2]) + grow
        if hi_x < x0 or lo_x > x0 + 2.0 * half or hi_y < y0 or lo_y > y0 + 2.0 * half:
            continue
        if z_low > hi_z:
            continue
        ix0 = grid_coord(lo_x, x0, inv_cs)
        ix1 = grid_coord(hi_x, x0, inv_cs)
        iy0 = grid_coord(lo_y, y0, inv_cs)
        iy1 = grid_coord(hi_y, y0, inv_cs)
        binned = int(0)
        iy = iy0
        while iy <= iy1:
            c0 = iy * GRID + ix0
            c1 = c0 + ix1 - ix0
            iy += 1
            while c0 <= c1:
                cell = c0
                c0 += 1
                n = cell_i32(state.grid_count, e, o, cell)
                if n < 0:  # no sample reaches this cell
                    continue
                binned = 1
                if n < GRID_SLOTS:
                    set_cell_i32(state.grid_cand, e, o, cell * GRID_SLOTS + n, n_cand)
                    set_cell_i32(state.grid_count, e, o, cell, n + 1)
                else:
                    state.grid_overflow[e] = state.grid_overflow[e] + 1  # sim.py warns
                set_cell_f32(state.grid_zmax, e, o, cell,
                             wp.max(cell_f32(state.grid_zmax, e, o, cell), hi_z))
        if binned != 0:
            state.cand_tri[e, o, n_cand] = t
            zmax_all = wp.max(zmax_all, hi_z)
            n_cand += 1
    dome_base = wp.sqrt(wp.max(2.0 * p.dome_radius * p.dome_height
                               - p.dome_height * p.dome_height, 0.0))
    if p.dome_height > 0.0:
        reach_d = dome_base + grow
        t = int(0)
        n_tips = state.tips.shape[1]
        while t < n_tips:
            tip = row_vec3(state.tips, e, t)
            ti = t
            t += 1
            if tip[0] + reach_d < x0 or tip[0] - reach_d > x0 + 2.0 * half:
                continue
            if tip[1] + reach_d < y0 or tip[1] - reach_d > y0 + 2.0 * half:
                continue
            ix0 = grid_coord(tip[0] - reach_d, x0, inv_cs)
            ix1 = grid_coord(tip[0] + reach_d, x0, inv_cs)
            iy = grid_coord(tip[1] - reach_d, y0, inv_cs)
            iy1 = grid_coord(tip[1] + reach_d, y0, inv_cs)
            while iy <= iy1:
                c0 = iy * GRID + ix0
                c1 = c0 + ix1 - ix0
                iy += 1
                while c0 <= c1:
                    cell = c0
                    c0 += 1
                    if cell_i32(state.grid_count, e, o, cell) < 0:  # no sample reaches it
                        continue
                    zmax_all = wp.max(zmax_all, tip[2] + p.dome_height + grow)
                    n = cell_i32(state.near_tip_count, e, o, cell)
                    if n < TIP_SLOTS:
                        set_cell_i32(state.near_tip, e, o, cell * TIP_SLOTS + n, ti)
                        set_cell_i32(state.near_tip_count, e, o, cell, n + 1)
                    else:
                        state.grid_overflow[e] = state.grid_overflow[e] + 1
    # Highest membrane or dome point near the object (+ margin): samples above skip.
    state.near_zmax[e, o] = zmax_all
    state.cand_count[e, o] = n_cand
    k = int(0)
    while k < n_cand:  # new list: no frame is current
        set_cell_i32(state.cand_stamp, e, o, k, -1)
        k += 1


@wp.func
def integrate_object(e: int, o: int, model: Model, state: State, p: Params):
    """Advance object o one substep; returns its surface-speed bound |v| + |w| r (m/s)
    (0 once lost)."""
    if state.lost[e, o] != 0:
        return 0.0
    m = model.obj_mass[o]
    A = wp.identity(n=3, dtype=float) * m + state.obj_damp[e, o] * p.dt
    dv = wp.inverse(A) * ((state.obj_force[e, o] + p.gravity * m) * p.dt)
    v = state.obj_vel[e, o] + dv
    rot = state.obj_rot[e, o]
    R = wp.quat_to_matrix(rot)
    inv_i = R * model.obj_inv_inertia[o] * wp.transpose(R)
    iw = R * model.obj_inertia[o] * wp.transpose(R)
    w = state.obj_angvel[e, o]
    tau = state.obj_torque[e, o] - wp.cross(w, iw * w)
    inv_max = wp.max(wp.max(inv_i[0, 0], inv_i[1, 1]), inv_i[2, 2])
    w = w + (inv_i * tau) * (p.dt / (1.0 + p.dt * state.obj_damp_ang[e, o] * inv_max))
    pos = state.obj_pos[e, o] + v * p.dt
    dq = wp.quat(w[0], w[1], w[2], 0.0) * rot
    rot = wp.normalize(wp.quat(rot[0] + 0.5 * p.dt * dq[0], rot[1] + 0.5 * p.dt * dq[1],
                               rot[2] + 0.5 * p.dt * dq[2], rot[3] + 0.5 * p.dt * dq[3]))
    speed = wp.length(v) + wp.length(w) * model.obj_bound_radius[o]
    if not (speed <= p.max_speed):
        state.status[e] = state.substep[e] + 1
    state.obj_vel[e, o] = v
    state.obj_angvel[e, o] = w
    state.obj_pos[e, o] = pos
    state.obj_rot[e, o] = rot
    outside = (pos[0] < p.x_min - p.lost_margin or pos[0] > p.x_max + p.lost_margin
               or pos[1] < p.y_min - p.lost_margin or pos[1] > p.y_max + p.lost_margin
               or pos[2] < p.z_lost)
    if outside:
        state.lost[e, o] = 1
        state.obj_vel[e, o] = wp.vec3(0.0)
        state.obj_angvel[e, o] = wp.vec3(0.0)
    return speed


@wp.func
def add_drift(e: int, state: State, tips: float, nodes: float, objects: float):
    """Add this much travel (m) of the tips, the free nodes and the objects to the motion
    bound: a membrane point is a lock node moving with its tip or a free node, or lies on
    a triangle between them, so it has moved at most the larger of the first two sums;
    an object sample at most the third."""
    t = state.drift_parts[e, 0] + tips
    n = state.drift_parts[e, 1] + nodes
    o = state.drift_parts[e, 2] + objects
    state.drift_parts[e, 0] = t
    state.drift_parts[e, 1] = n
    state.drift_parts[e, 2] = o
    state.drift[e] = wp.max(t, n) + o


@wp.func
def reset_drift(e: int, state: State):
    state.drift_parts[e, 0] = 0.0
    state.drift_parts[e, 1] = 0.0
    state.drift_parts[e, 2] = 0.0
    state.drift[e] = 0.0


@wp.func
def rebuild_due(e: int, p: Params, state: State, broadphase_every: int):
    """Contact lists are rebuilt when the bound on how far any node, tip or object
    sample can have moved since the last rebuild (``add_drift``) reaches the margin they
    were grown by, so no contact is ever missed; and at least every ``broadphase_every``
    substeps. Checked after the tips' servo update, so the lists are built from the
    positions the substep's contacts use."""
    return state.drift[e] >= p.broadphase_margin or state.since_rebuild[e] >= broadphase_every


@wp.func
def node_inertia(n: int, e: int, model: Model, state: State, p: Params):
    """Inertia (kg) of free node n this substep: its mass, raised by selective mass
    scaling to ``dt^2 K_n / (4 safety^2)`` where its Gershgorin stiffness bound ``K_n``
    would otherwise make the explicit update unstable (``mass_scale`` = 0: the mass)."""
    return wp.max(model.node_mass[n], state.stiff[e, n] * p.mass_scale)


# ----------------------------------------------------------------------------------
# fused CPU kernel: one thread per environment runs every substep
# ----------------------------------------------------------------------------------
# Its phases are functions of their own so that benchmarks/bench_sim_parts.py times the
# very code the kernel runs (they are inlined into it).
# Its hot loops (and the contact search's) are while loops, not range(): Warp's range()
# keeps a range_t whose iter_cmp tests the step's sign on every pass, which LLVM does not
# fold away here; the while loops made the fused step 5 % faster, bitwise the same.
@wp.func
def servo_tips_fused(e: int, model: Model, state: State, p: Params, fab: Fabric):
    """Step 1: every tip one servo step toward its target, its lock nodes placed rigidly
    with it; returns the fastest tip speed (m/s)."""
    vmax = float(0.0)
    t = int(0)
    n_tips = state.tips.shape[1]
    while t < n_tips:
        old = row_vec3(state.tips, e, t)
        new = old + (row_vec3(state.targets, e, t) - old) * p.servo_alpha
        set_row_vec3(state.tips, e, t, new)
        tv = (new - old) / p.dt
        set_row_vec3(state.tip_vel, e, t, tv)
        vmax = wp.max(vmax, wp.length(tv))
        # this tip's lock nodes (contiguous in the per-tip lists)
        q = ld_i32(model.tip_lock_row, t)
        t += 1
        q_end = ld_i32(model.tip_lock_row, t)
        while q < q_end:
            n = ld_i32(model.tip_lock_node, q)
            set_row_vec3(state.x, e, n, new + ld_vec3(model.tip_lock_offset, q))
            set_row_vec3(state.v, e, n, tv)
            if fab.kind != 0:  # the isotropic triangles also add to lock nodes
                state.f_extra[e, n] = wp.vec3(0.0)
                state.k_extra[e, n] = 0.0
            q += 1
    return vmax


@wp.func
def fabric_pass_fused(e: int, model: Model, state: State, want_stiff: int, fab: Fabric,
                      from_edges: int, inv_dt: float):
    """Step 2b (after the contacts), the orthotropic fabric: every SIMD group's lane results
    (``fabric_group8``). Each group's arithmetic is one long chain of dependent square
    roots and divisions; on the substeps that take the strain rates from the stored edges
    (all but a launch's first) two groups go through each pass of the loop, and their two
    independent chains overlap in the core (4 % faster at d/2 and d/4). ``from_edges`` is
    a literal in each call so that each inlined copy keeps only its own branch."""
    n_groups = model.tri8_node.shape[0]
    g = int(0)
    if from_edges != 0:
        while g + 1 < n_groups:
            fabric_group8(e, g, model, state.x, state.v, state.tri8_out, want_stiff, fab,
                          state.tri8_edge, 1, inv_dt)
            fabric_group8(e, g + 1, model, state.x, state.v, state.tri8_out, want_stiff, fab,
                          state.tri8_edge, 1, inv_dt)
            g += 2
        if g < n_groups:
            fabric_group8(e, g, model, state.x, state.v, state.tri8_out, want_stiff, fab,
                          state.tri8_edge, 1, inv_dt)
    else:
        while g < n_groups:
            fabric_group8(e, g, model, state.x, state.v, state.tri8_out, want_stiff, fab,
                          state.tri8_edge, 0, inv_dt)
            g += 1


@wp.func
def object_contacts_fused(e: int, o: int, model: Model, state: State, p: Params, stamp: int):
    """Step 2a, contacts of object o: every surface sample against the membrane triangles
    and dome caps of its grid cell (and the other objects' samples). The reactions go to
    the nodes' extra-force accumulators, the totals to the object's force, torque and
    damping. Same physics as ``sample_contacts`` (the parallel path's), inlined: no
    struct copies per call."""
    if state.lost[e, o] != 0:
        return
    n_obj = state.obj_pos.shape[1]
    force = wp.vec3(0.0)
    torque = wp.vec3(0.0)
    dmat = wp.mat33(0.0)
    dang = float(0.0)
    start = model.obj_sample_start[o]
    pos = state.obj_pos[e, o]
    rot = wp.quat_to_matrix(state.obj_rot[e, o])  # once per object, not a quat per sample
    vel = state.obj_vel[e, o]
    angvel = state.obj_angvel[e, o]
    rad = model.obj_sample_radius[o]
    kc = model.obj_contact_k[o]
    cc = model.obj_contact_c[o]
    reach = rad + p.skin
    kc_bound = float(0.0)  # the nodes' stiffness bounds only matter to mass scaling
    if p.mass_scale > 0.0:
        kc_bound = kc
    zcut = state.near_zmax[e, o]  # includes sample radius + skin + margin
    has_domes = p.dome_height > 0.0
    rz = wp.vec3(rot[2, 0], rot[2, 1], rot[2, 2])  # a sample's height: pos z + rz . s
    j = start
    j_end = start + model.obj_sample_count[o]
    while j < j_end:
        sj = ld_vec3(model.samples, j)
        j += 1
        if n_obj > 1:
            r2 = rot * sj
            object_pair_contacts(e, o, pos + r2, vel + wp.cross(angvel, r2), r2, rad, model,
                                 state, p)
        if pos[2] + wp.dot(rz, sj) > zcut:  # most of the box's samples: their height only
            continue
        r = rot * sj
        pw = pos + r
        vp = vel + wp.cross(angvel, r)
        fj = wp.vec3(0.0)
        g = state.grid_origin[e, o]
        cell = grid_index(pw[0], pw[1], g[0], g[1], g[2])
        tm, bc, nrm, pen = membrane_contact_search(
            e, o, pw, cell, reach, p.depth_max, state.x, model.tri, state.grid_count,
            state.grid_zmax, state.grid_cand, state.cand_tri, state.cand_plane, state.cand_box,
            state.cand_stamp, stamp)
        if tm >= 0:
            vm = (row_vec3(state.v, e, row_i32(model.tri, tm, 0)) * bc[0]
                  + row_vec3(state.v, e, row_i32(model.tri, tm, 1)) * bc[1]
                  + row_vec3(state.v, e, row_i32(model.tri, tm, 2)) * bc[2])
            fm, cf = contact_force(nrm, pen, vp - vm, kc, cc, p.friction, p.friction_velocity)
            apply_membrane_reaction(e, tm, bc, fm, cc + cf, kc_bound, model.tri,
                                    model.lock_tip, state.f_extra, state.d_extra,
                                    state.k_extra)
            fj = fj + fm
            dmat = dmat + contact_damping_matrix(nrm, cc, cf)
            dang = dang + (cc + cf) * wp.dot(r, r)
        if has_domes:
            if cell_i32(state.near_tip_count, e, o, cell) > 0:
                fd, dd, ds = dome_contacts(e, o, cell, pw, vp, rad, kc, cc, state.tips,
                                           state.tip_vel, state.near_tip, state.near_tip_count,
                                           p)
                fj = fj + fd
                dmat = dmat + dd
                dang = dang + ds * wp.dot(r, r)
        force = force + fj
        torque = torque + wp.cross(r, fj)
    wp.atomic_add(state.obj_force, e, o, force)
    wp.atomic_add(state.obj_torque, e, o, torque)
    wp.atomic_add(state.obj_damp, e, o, dmat)
    wp.atomic_add(state.obj_damp_ang, e, o, dang)


@wp.func
def node_pass_fused(e: int, model: Model, state: State, p: Params, fab: Fabric,
                    want_stiff: int, has_bending: int):
    """Step 3, per free node, one pass: gravity, drag, the bending impulse (with
    ``has_bending``), its share of the fabric forces and the extra (contact) forces, then
    the integration. Returns the largest squared node speed (m^2/s^2).

    With ``has_bending`` the positions move in a second, short loop: the bending rows
    read the neighbours' positions, which must all still be the substep's own."""
    simd = fab.kind == 0
    dt = p.dt
    bend_scale = p.bending_stiffness * float(p.bending_every)
    max2 = p.max_speed * p.max_speed
    v2max = float(0.0)
    k = int(0)
    n_free = model.free_nodes.shape[0]
    while k < n_free:
        n = ld_i32(model.free_nodes, k)
        vn = row_vec3(state.v, e, n)
        mass = ld_f32(model.node_mass, n)
        fn = p.gravity * mass - vn * ld_f32(model.node_drag, n) + row_vec3(state.f_extra, e, n)
        kn = float(0.0)
        if want_stiff != 0:  # (k_extra is only written when it is wanted)
            kn = row_f32(state.k_extra, e, n)
            set_row_f32(state.k_extra, e, n, 0.0)
        if has_bending != 0:
            fn = fn - bending_row(e, k, model, state.x, state.tips) * bend_scale
        if simd:
            ff, kf = gather_fabric8(e, k, model, state.tri8_flat, want_stiff)
            fn = fn + ff
            kn = kn + kf
        inertia = mass
        if want_stiff != 0:
            kn = kn + model.node_kbend[n]
            state.stiff[e, n] = kn
            inertia = node_inertia(n, e, model, state, p)
        v = vn + fn * (dt / (inertia + dt * (ld_f32(model.node_damp, n)
                                             + row_f32(state.d_extra, e, n))))
        set_row_vec3(state.f_extra, e, n, wp.vec3(0.0))
        set_row_f32(state.d_extra, e, n, 0.0)
        s2 = wp.dot(v, v)
        if not (s2 <= max2):  # also catches NaN
            state.status[e] = state.substep[e] + 1
        v2max = wp.max(v2max, s2)
        set_row_vec3(state.v, e, n, v)
        if has_bending == 0:
            set_row_vec3(state.x, e, n, row_vec3(state.x, e, n) + v * dt)
        k += 1
    if has_bending != 0:
        k = int(0)
        while k < n_free:
            n = ld_i32(model.free_nodes, k)
            set_row_vec3(state.x, e, n, row_vec3(state.x, e, n) + row_vec3(state.v, e, n) * dt)
            k += 1
    return v2max


@wp.kernel
def simulate_fused(model: Model, state: State, p: Params, fab: Fabric, n_substeps: int,
                   broadphase_every: int):
    e = wp.tid()
    n_obj = state.obj_pos.shape[1]
    n_active = model.active_tri.shape[0]
    want_stiff = int(0)
    if p.mass_scale > 0.0:
        want_stiff = 1
    dt = p.dt
    inv_dt = 1.0 / dt
    for s in range(n_substeps):
        if state.status[e] != 0:
            return
        from_edges = int(0)
        if s > 0:
            from_edges = 1
        # 1. servo tips and rigid lock patches
        vmax = servo_tips_fused(e, model, state, p, fab)
        # contact lists, from the positions this substep's contacts see
        add_drift(e, state, vmax * dt, 0.0, 0.0)
        if n_obj > 0 and rebuild_due(e, p, state, broadphase_every):
            for o in range(n_obj):
                broadphase(e, o, model, state, p)
            reset_drift(e, state)
            state.since_rebuild[e] = 0
            state.rebuilds[e] = state.rebuilds[e] + 1
        # 2. element forces: the contacts (into the nodes' extra-force accumulators), then
        # the fabric's triangles (SIMD groups, results kept per lane; the isotropic kind
        # adds straight into the same accumulators). In this order the contacts find their
        # lists and positions still cached from the servo step and the node pass finds
        # the fabric's lane results (3 % faster at d/4, 1.5 % at d/2 than fabric first).
        for o in range(n_obj):
            state.obj_force[e, o] = wp.vec3(0.0)
            state.obj_torque[e, o] = wp.vec3(0.0)
            state.obj_damp[e, o] = wp.mat33(0.0)
            state.obj_damp_ang[e, o] = 0.0
        for o in range(n_obj):  # (candidate frames: on first use, stamped with the substep)
            object_contacts_fused(e, o, model, state, p, state.substep[e] + 1)
        if fab.kind == 0:
            fabric_pass_fused(e, model, state, want_stiff, fab, from_edges, inv_dt)
        else:
            for k in range(n_active):
                accumulate_triangle(e, k, model.act_idx, model.act_coef, model.act_area,
                                    state.x, state.v, state.f_extra, state.k_extra,
                                    want_stiff, fab)
        # 3. per free node: sum the forces and integrate
        has_bending = int(0)
        if p.bending_stiffness > 0.0 and state.substep[e] % p.bending_every == 0:
            has_bending = 1
        vmax = wp.sqrt(node_pass_fused(e, model, state, p, fab, want_stiff, has_bending))
        omax = float(0.0)
        for o in range(n_obj):
            omax = wp.max(omax, integrate_object(e, o, model, state, p))
        add_drift(e, state, 0.0, vmax * dt, omax * dt)
        state.since_rebuild[e] = state.since_rebuild[e] + 1
        state.substep[e] = state.substep[e] + 1


# ----------------------------------------------------------------------------------
# parallel (CUDA) kernels: one thread per element; sim.py captures a substep in a graph
# ----------------------------------------------------------------------------------
@wp.kernel
def tips_parallel(state: State, p: Params):
    e, t = wp.tid()
    if state.status[e] == 0:
        old = state.tips[e, t]
        new = old + (state.targets[e, t] - old) * p.servo_alpha
        state.tips[e, t] = new
        tv = (new - old) / p.dt
        state.tip_vel[e, t] = tv
        wp.atomic_max(state.speed_max, e, wp.length(tv))


@wp.kernel
def tips_drift_parallel(state: State, p: Params):
    """The tips' motion this substep counts toward the contact-list motion bound before
    the lists are (maybe) rebuilt from the moved positions."""
    e = wp.tid()
    add_drift(e, state, state.speed_max[e] * p.dt, 0.0, 0.0)
    state.speed_max[e] = 0.0  # the free nodes' maximum of this substep starts afresh


@wp.kernel
def lock_nodes_parallel(model: Model, state: State):
    e, k = wp.tid()
    if state.status[e] == 0:
        n = model.lock_nodes[k]
        t = model.lock_tip[n]
        state.x[e, n] = state.tips[e, t] + model.lock_offset[n]
        state.v[e, n] = state.tip_vel[e, t]


@wp.kernel
def init_forces_parallel(model: Model, state: State, p: Params):
    e, k = wp.tid()
    if state.status[e] == 0:
        n = model.free_nodes[k]
        state.f[e, n] = p.gravity * model.node_mass[n] - state.v[e, n] * model.node_drag[n]
        state.damp[e, n] = model.node_damp[n]
        if p.mass_scale > 0.0:
            state.stiff[e, n] = model.node_kbend[n]


@wp.kernel
def triangles_parallel(model: Model, state: State, p: Params, fab: Fabric):
    e, k = wp.tid()
    if state.status[e] == 0:
        want_stiff = int(0)
        if p.mass_scale > 0.0:
            want_stiff = 1
        accumulate_triangle(e, k, model.act_idx, model.act_coef, model.act_area, state.x,
                            state.v, state.f, state.stiff, want_stiff, fab)


@wp.kernel
def bending_parallel(model: Model, state: State, p: Params):
    e, k = wp.tid()
    if state.status[e] == 0:
        n = model.free_nodes[k]
        if state.substep[e] % p.bending_every == 0:
            state.f[e, n] = state.f[e, n] - bending_row(e, k, model, state.x, state.tips) * (
                p.bending_stiffness * float(p.bending_every))


@wp.kernel
def broadphase_parallel(model: Model, state: State, p: Params, broadphase_every: int):
    e, o = wp.tid()
    if state.status[e] == 0 and rebuild_due(e, p, state, broadphase_every):
        broadphase(e, o, model, state, p)


@wp.kernel
def broadphase_done_parallel(state: State, p: Params, broadphase_every: int):
    e = wp.tid()
    if state.status[e] == 0 and rebuild_due(e, p, state, broadphase_every):
        reset_drift(e, state)
        state.since_rebuild[e] = 0
        state.rebuilds[e] = state.rebuilds[e] + 1


@wp.kernel
def objects_prepare_parallel(state: State):
    e, o = wp.tid()
    state.obj_force[e, o] = wp.vec3(0.0)
    state.obj_torque[e, o] = wp.vec3(0.0)
    state.obj_damp[e, o] = wp.mat33(0.0)
    state.obj_damp_ang[e, o] = 0.0


@wp.kernel
def frames_parallel(model: Model, state: State, p: Params):
    e, o, k = wp.tid()
    if k < state.cand_count[e, o]:
        candidate_frame(e, o, k, model.obj_sample_radius[o] + p.skin, model.tri, state.x,
                        state.cand_tri, state.cand_plane, state.cand_box, state.cand_stamp,
                        state.substep[e] + 1)


@wp.kernel
def contacts_parallel(model: Model, state: State, p: Params):
    e, o, j = wp.tid()
    if state.status[e] != 0 or state.lost[e, o] != 0:
        return
    if j < model.obj_sample_count[o]:
        fj, tj, dj, aj = sample_contacts(e, o, model.obj_sample_start[o] + j, model, state, p)
        wp.atomic_add(state.obj_force, e, o, fj)
        wp.atomic_add(state.obj_torque, e, o, tj)
        wp.atomic_add(state.obj_damp, e, o, dj)
        wp.atomic_add(state.obj_damp_ang, e, o, aj)


@wp.kernel
def integrate_nodes_parallel(model: Model, state: State, p: Params):
    e, k = wp.tid()
    if state.status[e] == 0:
        n = model.free_nodes[k]
        v = state.v[e, n] + state.f[e, n] * (p.dt / (node_inertia(n, e, model, state, p)
                                                    + p.dt * state.damp[e, n]))
        speed = wp.length(v)
        if not (speed <= p.max_speed):
            state.status[e] = state.substep[e] + 1
        wp.atomic_max(state.speed_max, e, speed)
        state.v[e, n] = v
        state.x[e, n] = state.x[e, n] + v * p.dt


@wp.kernel
def integrate_objects_parallel(model: Model, state: State, p: Params):
    e, o = wp.tid()
    if state.status[e] == 0:
        # objects' speeds: their own part of the motion bound (add_drift)
        wp.atomic_max(state.obj_speed_max, e, integrate_object(e, o, model, state, p))


@wp.kernel
def advance_substep(state: State, p: Params):
    e = wp.tid()
    add_drift(e, state, 0.0, state.speed_max[e] * p.dt, state.obj_speed_max[e] * p.dt)
    state.speed_max[e] = 0.0
    state.obj_speed_max[e] = 0.0
    state.since_rebuild[e] = state.since_rebuild[e] + 1
    state.substep[e] = state.substep[e] + 1


# ----------------------------------------------------------------------------------
# diagnostics and quasi-static helpers
# ----------------------------------------------------------------------------------
@wp.kernel
def total_energy(model: Model, state: State, p: Params, fab: Fabric,
                 out: wp.array2d(dtype=float)):
    """Per env: [kinetic (free nodes + objects), fabric elastic, bending, gravity] in J.
    Gravity potential is ``-m g . x`` of free nodes and objects (zero at the origin)."""
    e = wp.tid()
    ke = float(0.0)
    pe_g = float(0.0)
    for k in range(model.free_nodes.shape[0]):
        n = model.free_nodes[k]
        m = model.node_mass[n]
        v = state.v[e, n]
        ke += 0.5 * m * wp.dot(v, v)
        pe_g -= m * wp.dot(p.gravity, state.x[e, n])
    el = float(0.0)
    for k in range(model.active_tri.shape[0]):
        t = model.active_tri[k]
        el += fabric_triangle_energy(state.x[e, model.tri[t, 0]], state.x[e, model.tri[t, 1]],
                                     state.x[e, model.tri[t, 2]], model.tri_ca[t],
                                     model.tri_cb[t], model.tri_area[t], fab)
    be = float(0.0)
    for k in range(model.bend_nodes.shape[0]):
        bw = model.bend_w[k]
        s = (state.x[e, model.bend_nodes[k, 0]] * bw[0]
             + state.x[e, model.bend_nodes[k, 1]] * bw[1]
             + state.x[e, model.bend_nodes[k, 2]] * bw[2]
             + state.x[e, model.bend_nodes[k, 3]] * bw[3])
        be += 0.5 * p.bending_stiffness * model.bend_c[k] * wp.dot(s, s)
    for o in range(state.obj_pos.shape[1]):
        if state.lost[e, o] == 0:
            m = model.obj_mass[o]
            v = state.obj_vel[e, o]
            om = state.obj_angvel[e, o]
            R = wp.quat_to_matrix(state.obj_rot[e, o])
            iw = R * model.obj_inertia[o] * wp.transpose(R)
            ke += 0.5 * m * wp.dot(v, v) + 0.5 * wp.dot(om, iw * om)
            pe_g -= m * wp.dot(p.gravity, state.obj_pos[e, o])
    out[e, 0] = ke
    out[e, 1] = el
    out[e, 2] = be
    out[e, 3] = pe_g


@wp.kernel
def membrane_forces_kernel(idx: wp.array(dtype=wp.vec3i), coef: wp.array(dtype=wp.vec4),
                           area: wp.array(dtype=float),
                           bend_nodes: wp.array2d(dtype=wp.int32), bend_w: wp.array(dtype=wp.vec4),
                           bend_c: wp.array(dtype=float), bending_stiffness: float,
                           x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
                           f: wp.array2d(dtype=wp.vec3), stiff: wp.array2d(dtype=float),
                           fab: Fabric):
    """Fabric + bending forces only (no gravity, drag or contact) into ``f``, the fabric's
    stiffness row bounds into ``stiff`` (both zeroed by the caller); for quasi-static
    solves and tests. One thread per environment."""
    e = wp.tid()
    for k in range(idx.shape[0]):
        accumulate_triangle(e, k, idx, coef, area, x, v, f, stiff, 1, fab)
    if bending_stiffness > 0.0:
        for k in range(bend_nodes.shape[0]):
            accumulate_bending(e, k, bend_nodes, bend_w, bend_c, x, f, bending_stiffness)
