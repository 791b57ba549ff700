"""Local primitives: ring primitives on R_n(i) and the cell primitives P0, P1, P2.

Paper section 5.2 ('Cell and Ring Local Primitives', Table II). Everything returns tip
*displacements* from neutral, ``(..., n_tips, 3)`` m in the array frame, or fields that
evaluate to them; add ``ArrayGeometry.neutral_tips`` and pass the result through
``control.projection.SpanProjection`` before executing it.

Ring primitives
---------------
``R_n(i)`` is every tip within ``n`` lattice hops of tip ``i`` (``ArrayGeometry.ring``),
truncated at the array boundary. A ring primitive is a quasi-static mode of Table I or a
cyclic field confined to ``R_n(i)``:

* ``ring_tilt``: ``w = -g X`` along the direction from tip ``i`` to a neighbouring node,
  so an object resting at ``i`` slides downhill toward that node. Outside the ring the
  tips stay neutral, so the lowered neighbour is a local trough where the object stops.
* ``ring_parabola``: ``w = kappa (r^2 - r_rim^2) / 2``; kappa > 0 is a bowl that collects
  objects toward ``i``, kappa < 0 a dome that disperses them. Anchored at the rim
  (``r_rim = n d``), the ring's edge meets the neutral surface outside it.
* ``ring_cyclic``: any ``CyclicField`` confined to the ring (translate or rotate objects
  too large for tilt alone).

Cell primitives (Table II)
--------------------------
A cell is a triangle of three mutually adjacent tips. Each cell primitive moves an object
from a source cell C_0 into a neighbour: P0 *edge* across a shared edge into C_1, P1
*node* over a tip into the opposite cell C_2, P2 *deflect* turning about a tip into C_3
(two cells round it; two mirror variants). Each is a single target pose, a table of tip
offsets in the primitive frame (``a_hat`` from C_0's centroid toward the target cell's,
``c_hat = z_hat x a_hat``, ``z_hat`` up; for P2 ``c_hat`` is taken toward the pivot
Delta_0, so one table serves both variants), held until the tracker confirms the
transfer (``hold_until``). The tables live in ``assets/primitives.toml`` (offsets in m,
positions in units of d).

Which tip is Delta_0..Delta_6. The paper's figure that labels the deltas is not
available, so the labelling is derived from the table itself. The figure shows "a
central delta and its ring-1 neighbourhood": seven deltas, Delta_0 the centre and
Delta_1..Delta_6 its neighbours, with C_0 and the three target cells around Delta_0.

1. P1 (node) lowers Delta_0 on the axis (c = 0): the node crossed is the central tip.
   Its two raised rows, Delta_1 and Delta_3 at c = +-, are C_0's other two vertices
   (behind the node, raised to eject), so C_0 = (Delta_0, Delta_1, Delta_3); the two
   lowered rows Delta_4, Delta_6 are the opposite cell C_2's far vertices.
2. P0 (edge) moves Delta_0 and Delta_1 apart in c (-15, +15 mm) at the same a: they are
   the shared edge, Delta_1 on the left of travel (+c). Delta_3 (c = 0, raised, moved
   back) is C_0's vertex behind the object, consistent with step 1; Delta_2 (c = 0,
   lowered 30 mm) is C_1's far vertex, so the object descends into C_1. Hence Delta_2
   is the neighbour of Delta_0 next to Delta_1 on the side away from Delta_3.
3. Going round Delta_0 the neighbours therefore run Delta_3, Delta_1, Delta_2, and the
   opposite pair of (Delta_3, Delta_1), i.e. C_2's far vertices, is (Delta_4, Delta_6).
   P2 names Delta_5 and Delta_6 in C_3 (two cells round Delta_0 from C_0, the other way
   from C_1): the full order is Delta_3, Delta_1, Delta_2, Delta_4, Delta_6, Delta_5.
   Step 2 fixes the sense: with Delta_1 on the left of P0's travel the order is
   clockwise, so in the table's own variant P2 turns counter-clockwise about Delta_0,
   which lies on its left (+c), as the caption says ("c_hat taken toward Delta_0").
4. The physics checks out: in P1 the rear vertices Delta_1 (c = +d/2) and Delta_3
   (c = -d/2) move outward (+10, -10 mm in c) and up (strain ejects), the front vertices
   Delta_4 (c = +d/2) and Delta_6 (c = -d/2) move inward and down (slack captures), as
   the paper describes; in P2 the rear vertex Delta_1 gets P0's rear row (-5, 0, +15),
   the far vertex Delta_6 gets P0's far row (-10, 0, -30), and Delta_3 and Delta_5 (the
   corridor edge opposite the pivot) both move 20 mm radially away from Delta_0
   ((-10, -17.3) and (+10, -17.3) mm are 20 mm along their directions from Delta_0)
   while Delta_0 moves 20 mm the other way: the corridor between C_0 and C_3 is opened,
   like P0's spread edge.

P2 in the Warp simulator (``membrane_sim.sim``; measured, see the strict xfail in
``tests/control/test_field_behaviour.py`` and ``benchmarks/bench_cell_primitives.py``).
The mapping is checked independently in ``tests/control/test_primitives.py``: Delta_0 is
vertex k of C_0, C_3 is two edge steps round it through the intermediate cell M =
(Delta_0, Delta_3, Delta_5), |a| = d between the centroids, c_hat points at Delta_0 and the
mirror variant is the reflection in the line from Delta_0 through C_0's centroid. On the
production mesh (d/2 = 21.65 mm) Table II's P2 as printed fails at the simulator's
assumed friction mu = 0.4 (0/60, every failure ending in M) because of the shape M takes:
Delta_0 and Delta_3 at -10 mm and Delta_5 at -20 mm make it fall toward Delta_5, the
corridor's far corner, not toward C_3. Measured on the unloaded surface of the admissible
pose, M's slope at its centroid is 0.13-0.17, pointing 64-74 deg away from the M -> C_3
direction (0.04-0.07 toward C_3), while C_0 -> M falls at ~0.35 on average: the cube
leaves C_0 at up to ~190 mm/s, runs into M and stops, since no slope along the turn
exceeds mu. Sensitivity: dome caps off, slower servos (tau = 0.2 s instead of 0.05 s) and
a 6 s hold change nothing; the literal table (span-projected to rho = 0.60) never leaves
C_0; mu = 0.3 gives 0/60 and mu = 0.2 14/60 with the rest flung on past C_3. At d/4 the
cube no longer stops in M but crosses C_3 and runs on (7/60). Not the span limit either:
the table as printed, sent without any projection (spans up to 81.8 mm), also moves 0/30
cubes into C_3. Larger cubes, which span the corridor, do better: 25 mm 0/60, 40 mm 34/60.

The simulator's table. The paper tuned each primitive once, on its hardware; our
simulator is another platform, so P2 is tuned again for it the same way: ``waves
tune-primitive`` (``control.tune_cli``, a compass search over the table's heights from
Table II, scored by transfers over two cube sizes and two friction coefficients on
other cells than the benchmark's) wrote ``assets/primitives_sim.toml``. It keeps every
in-plane offset and P0, P1 as printed and changes three heights of P2: Delta_1 (the rear
vertex) +15 -> +20 mm, Delta_3 -10 -> 0 mm and Delta_0 (the pivot) -10 -> -20 mm, which
tips M toward C_3 (Delta_3 becomes its high corner, the pivot its low side) instead of
toward Delta_5. ``CellPrimitives(geometry, table="sim")`` uses it (as do ``waves field``
and the benchmark by default); ``table="paper"`` (the default of this class, for the
hardware) keeps Table II. Measured on the benchmark's 10 start cells (none of them tuned
on), every heading: 60/60 transfers at 15 mm, 60/60 at 25 mm, 54/60 at 40 mm (the six
failures end past C_3); 60/60 at 15 mm with mu = 0.3 and with mu = 0.5.

Each row of ``assets/primitives.toml`` stores the neutral position of its delta in the
primitive frame (units of d, from C_0's centroid); ``CellPrimitives`` maps a row to the
lattice tip at that position for every source cell and target (the lattice symmetry).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control.config import ConfigError, Field, asset_path, load_toml, read_section
from control.fields import CyclicField, QuasiStaticField
from control.kinematics import ArrayGeometry

__all__ = [
    "CellPrimitive",
    "CellPrimitiveSpec",
    "CellPrimitives",
    "PrimitiveRow",
    "hold_times",
    "hold_until",
    "PRIMITIVE_TABLES",
    "load_cell_primitives",
    "primitive_table_path",
    "ring_cyclic",
    "ring_parabola",
    "ring_tilt",
]

TARGET_KINDS = ("edge", "node", "deflect")

_HEADER = [
    Field("name", "str", ""),
    Field("target", "str", ""),
]
_ROW = [
    Field("label", "str", ""),
    Field("position", "floats", "fraction of d", low=-5.0, high=5.0, length=2),
    Field("offset", "floats", "m", low=-0.2, high=0.2, length=3),
]


# --- ring primitives -----------------------------------------------------------------
def _ring(geometry: ArrayGeometry, centre_tip: int, ring: int) -> np.ndarray:
    if not 0 <= int(centre_tip) < geometry.n_tips:
        raise ValueError(f"centre_tip must be a tip index in [0, {geometry.n_tips}), "
                         f"got {centre_tip}")
    if int(ring) < 1:
        raise ValueError(f"ring order n must be >= 1, got {ring}")
    return geometry.ring(int(centre_tip), int(ring))


def ring_tilt(geometry: ArrayGeometry, centre_tip: int, toward_tip: int, *, slope: float,
              ring: int = 1, heave: float = 0.0) -> QuasiStaticField:
    """Tilt R_n(centre_tip) down toward the neighbouring node ``toward_tip``.

    slope: surface gradient g (m/m, > 0): the neighbour is lowered by ``slope * d``.
    heave: extra uniform height of the ring (m). Returns a ``QuasiStaticField`` confined
    to the ring (``.displacement(geometry)`` gives ``(n_tips, 3)`` m).
    """
    tips = _ring(geometry, centre_tip, ring)
    if not geometry.adjacency[int(centre_tip), int(toward_tip)]:
        raise ValueError(f"toward_tip {toward_tip} is not a neighbour of tip {centre_tip}")
    if not np.isfinite(slope) or slope <= 0:
        raise ValueError(f"slope must be a gradient > 0 (m/m), got {slope}")
    centre = geometry.lattice_xy[int(centre_tip)]
    direction = geometry.lattice_xy[int(toward_tip)] - centre
    return QuasiStaticField.from_modes(tilt_x=-float(slope), heave=float(heave), centre=centre,
                                       direction=direction, tips=tips)


def ring_parabola(geometry: ArrayGeometry, centre_tip: int, *, curvature: float,
                  ring: int = 1, anchor: str = "rim") -> QuasiStaticField:
    """Parabola on R_n(centre_tip): kappa > 0 collects toward the centre, < 0 disperses.

    curvature: kappa (1/m). anchor: "rim" (the ring edge, r = n d, stays at neutral height,
    the centre moves by -kappa (n d)^2 / 2) or "centre" (the centre stays put).
    """
    tips = _ring(geometry, centre_tip, ring)
    if not np.isfinite(curvature) or curvature == 0:
        raise ValueError(f"curvature must be finite and non-zero (1/m), got {curvature}")
    if anchor not in ("rim", "centre"):
        raise ValueError(f"anchor must be 'rim' or 'centre', got {anchor!r}")
    heave = -0.5 * curvature * (ring * geometry.pitch) ** 2 if anchor == "rim" else 0.0
    return QuasiStaticField.from_modes(parabola=float(curvature), heave=heave,
                                       centre=geometry.lattice_xy[int(centre_tip)], tips=tips)


def ring_cyclic(geometry: ArrayGeometry, centre_tip: int, field: CyclicField, *,
                ring: int = 1) -> CyclicField:
    """The cyclic field ``field`` confined to R_n(centre_tip)."""
    return dataclasses.replace(field, tips=_ring(geometry, centre_tip, ring))


# --- cell primitive tables -------------------------------------------------------------
@dataclass(frozen=True)
class PrimitiveRow:
    """One row of Table II: delta ``label`` at neutral position ``position`` (a, c) in units
    of d from C_0's centroid, commanded to ``offset`` (a, c, z) m in the primitive frame."""

    label: str
    position: np.ndarray
    offset: np.ndarray


@dataclass(frozen=True)
class CellPrimitiveSpec:
    """A cell primitive as tuned once (paper Table II): ``key`` ("P0"), ``name``
    ("edge"), ``target`` (which neighbour table: "edge", "node" or "deflect")."""

    key: str
    name: str
    target: str
    rows: tuple[PrimitiveRow, ...]

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(r.label for r in self.rows)

    @property
    def positions(self) -> np.ndarray:
        return np.array([r.position for r in self.rows])

    @property
    def offsets(self) -> np.ndarray:
        return np.array([r.offset for r in self.rows])


#: Named primitive tables in ``assets/``: "paper" is Table II as printed (tuned on the
#: hardware); "sim" is the table retuned for the Warp simulator by ``waves tune-primitive``
#: (it ``extends`` the paper table and overrides only the primitives it retuned).
PRIMITIVE_TABLES = {"paper": "primitives.toml", "sim": "primitives_sim.toml"}


def primitive_table_path(table: str) -> Path:
    """The asset file of a named table (``PRIMITIVE_TABLES``)."""
    if table not in PRIMITIVE_TABLES:
        raise ValueError(f"unknown primitive table {table!r}; expected one of "
                         f"{sorted(PRIMITIVE_TABLES)}")
    return asset_path(PRIMITIVE_TABLES[table])


def load_cell_primitives(path: str | Path | None = None, *, table: str = "paper",
                         _seen: tuple[Path, ...] = ()) -> dict[str, CellPrimitiveSpec]:
    """Read a primitive table into ``{"P0": spec, ...}``: ``path``, or the named asset
    ``table`` ("paper", the default, is ``assets/primitives.toml``; "sim" its retuning).

    A file may start with ``extends = "other.toml"`` (relative to its own folder): the
    other file is read first and this file's sections replace its primitives of the same
    key, so a retuned table stores only what it changed.
    """
    path = Path(primitive_table_path(table) if path is None else path)
    table_data, source = load_toml(path)
    specs: dict[str, CellPrimitiveSpec] = {}
    base = table_data.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or not base:
            raise ConfigError(f"{source}: extends: expected a file name (str), got {base!r}")
        base_path = (path.parent / base).resolve()
        if base_path in _seen or base_path == path.resolve():
            raise ConfigError(f"{source}: extends: {base!r} makes a cycle")
        specs.update(load_cell_primitives(base_path, _seen=_seen + (path.resolve(),)))
    for key, section in table_data.items():
        if not isinstance(section, dict):
            raise ConfigError(f"{source}: [{key}] must be a table")
        raw_rows = section.get("delta")
        head = read_section({key: {k: v for k, v in section.items() if k != "delta"}}, key,
                            _HEADER, source=source)
        if head["target"] not in TARGET_KINDS:
            raise ConfigError(f"{source}: [{key}].target: expected one of {TARGET_KINDS}, "
                              f"got {head['target']!r}")
        if not isinstance(raw_rows, list) or not raw_rows:
            raise ConfigError(f"{source}: [{key}] needs at least one [[{key}.delta]] row")
        rows = []
        for n, raw in enumerate(raw_rows):
            where = f"{key}.delta #{n + 1}"
            vals = read_section({where: raw}, where, _ROW, source=source)
            rows.append(PrimitiveRow(vals["label"], np.array(vals["position"]),
                                     np.array(vals["offset"])))
        labels = [r.label for r in rows]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"{source}: [{key}] repeats a delta label: {labels}")
        specs[key] = CellPrimitiveSpec(key, head["name"], head["target"], tuple(rows))
    if not specs:
        raise ConfigError(f"{source}: no primitives defined")
    return specs


@dataclass(frozen=True)
class CellPrimitive:
    """One cell primitive placed on the lattice.

    key: "P0" / "P1" / "P2". source_cell, target_cell: cell indices. tips ``(k,)`` int: the
    lattice tip of each table row (``labels``). offsets ``(k, 3)`` m: their commanded
    offsets from neutral, array frame. a_hat, c_hat ``(2,)``: the primitive frame.
    """

    key: str
    source_cell: int
    target_cell: int
    labels: tuple[str, ...]
    tips: np.ndarray
    offsets: np.ndarray
    a_hat: np.ndarray
    c_hat: np.ndarray

    def displacement(self, geometry: ArrayGeometry, *, scale: float = 1.0) -> np.ndarray:
        """``(n_tips, 3)`` m: the primitive's pose as displacements (0 for other tips),
        optionally scaled (``scale`` is a fraction)."""
        disp = np.zeros((geometry.n_tips, 3))
        disp[self.tips] = scale * self.offsets
        return disp

    def targets(self, geometry: ArrayGeometry, *, scale: float = 1.0) -> np.ndarray:
        """``(n_tips, 3)`` m, array frame: tip targets of the pose (before projection)."""
        return geometry.neutral_tips + self.displacement(geometry, scale=scale)


class CellPrimitives:
    """The cell primitives mapped by symmetry onto every cell of an array.

    For each primitive key, ``tips[key]`` and ``offsets[key]`` hold, for every source cell
    and target slot, the lattice tips and array-frame offsets of its rows; ``targets[key]``
    the target cell (-1 where the neighbour does not exist). Slots: P0/P1 ``(n_cells, 3)``
    indexed by the edge/vertex k of ``ArrayGeometry.cell_edge_neighbours`` /
    ``cell_node_neighbours``; P2 ``(n_cells, 3, 2)`` by vertex k and variant (0 = the
    table's counter-clockwise turn, 1 = its mirror), as ``cell_deflect_neighbours``.

    Span admissibility. Paper Table II commands spans beyond eta * s_max (66.25 mm): P0
    spreads its shared edge to 73.3 mm, P1 reaches 68.3 mm, P2 opens the pivot's edges to
    81.8 mm (more than the fabric's 70 % strain, s_max = 73.6 mm). Sent as is, the span
    projection would scale the whole pose by rho = 0.77, 0.94 and 0.60 (P2 then loses
    most of its descent). With ``admissible=True`` (default) each table is replaced
    once by its nearest admissible pose (least squares over the offsets, SLSQP, every span
    it touches <= ``span_limit``), solved on an interior placement and applied by
    symmetry; it keeps the heights and the far rows, and shrinks the in-plane spread
    (e.g. P0's +-15 mm becomes +-11.5 mm). ``table_specs`` keeps the table as loaded;
    ``admissible=False`` uses it.

    Tables. ``specs`` (a dict from ``load_cell_primitives``) or the named asset ``table``:
    "paper" (default; Table II as printed, tuned on the hardware) or "sim" (P2 retuned for
    the Warp simulator by ``waves tune-primitive``, P0 and P1 as the paper's; see
    ``assets/primitives_sim.toml``).
    """

    def __init__(self, geometry: ArrayGeometry, specs: dict[str, CellPrimitiveSpec] | None = None,
                 *, table: str = "paper", admissible: bool = True,
                 span_limit: float | None = None):
        self.geometry = geometry
        self.table = table if specs is None else "custom"
        self.table_specs = load_cell_primitives(table=table) if specs is None else dict(specs)
        self.span_limit = geometry.config.span_limit if span_limit is None else float(span_limit)
        self.admissible = bool(admissible)
        self.tips: dict[str, np.ndarray] = {}
        self.offsets: dict[str, np.ndarray] = {}
        self.targets: dict[str, np.ndarray] = {}
        self.frames: dict[str, np.ndarray] = {}
        self.specs: dict[str, CellPrimitiveSpec] = {}
        for key, spec in self.table_specs.items():
            self._map(key, spec)
            if self.admissible:
                spec = self._admissible_spec(key, spec)
                self._map(key, spec)
            self.specs[key] = spec

    def _admissible_spec(self, key: str, spec: CellPrimitiveSpec) -> CellPrimitiveSpec:
        """The pose nearest to ``spec`` (least squares over its offsets, m) with every span
        it touches within the span limit (other tips at neutral), in the primitive frame.

        Solved once on an interior placement (all its tips with a full neighbourhood) and
        applied by symmetry like the table itself: the span constraints of every other
        placement are the same or a subset (fewer neighbours at the boundary).
        """
        from scipy.optimize import minimize

        g = self.geometry
        tips_all = self.tips[key].reshape(-1, len(spec.rows))
        valid = np.flatnonzero(tips_all[:, 0] >= 0)
        if len(valid) == 0:
            return spec
        degree = g.degree[np.where(tips_all[valid] >= 0, tips_all[valid], 0)].sum(axis=1)
        ref = valid[int(np.argmax(degree))]
        tips = tips_all[ref]
        offsets0 = self.offsets[key].reshape(-1, len(spec.rows), 3)[ref]
        frame = self.frames[key].reshape(-1, 2, 2)[ref]  # rows a_hat, c_hat
        incident = np.flatnonzero(np.isin(g.edges, tips).any(axis=1))
        if len(incident) == 0:
            return spec
        edges, a_vec = g.edges[incident], g.edge_vectors[incident]
        limit_sq = (self.span_limit * (1.0 - 1e-6)) ** 2
        x0 = offsets0.ravel()

        def spans_sq(x):
            disp = np.zeros((g.n_tips, 3))
            disp[tips] = x.reshape(-1, 3)
            v = a_vec + disp[edges[:, 1]] - disp[edges[:, 0]]
            return np.sum(v * v, axis=1)

        if np.all(spans_sq(x0) <= limit_sq):
            return spec
        # Solved in mm (well-scaled for SLSQP), constraints in mm^2.
        k = 1e3
        res = minimize(lambda y: float(np.sum((y - k * x0) ** 2)), k * x0,
                       jac=lambda y: 2.0 * (y - k * x0),
                       constraints=[{"type": "ineq",
                                     "fun": lambda y: k * k * (limit_sq - spans_sq(y / k))}],
                       method="SLSQP", options={"ftol": 1e-12, "maxiter": 500})
        x = res.x / k
        # SLSQP may stop with "positive directional derivative" at a converged point; what
        # matters is a feasible pose that the optimiser could not improve further.
        if not np.all(np.isfinite(x)) or np.any(spans_sq(x) > limit_sq * (1 + 1e-9)):
            raise RuntimeError(f"could not find an admissible pose near {key}: {res.message}")
        x = x.reshape(-1, 3)
        local = np.stack([x[:, :2] @ frame[0], x[:, :2] @ frame[1], x[:, 2]], axis=-1)
        rows = tuple(PrimitiveRow(r.label, r.position, np.round(off, 9))
                     for r, off in zip(spec.rows, local, strict=True))
        return CellPrimitiveSpec(spec.key, spec.name, spec.target, rows)

    def _neighbour_table(self, target: str) -> np.ndarray:
        g = self.geometry
        return {"edge": g.cell_edge_neighbours, "node": g.cell_node_neighbours,
                "deflect": g.cell_deflect_neighbours}[target]

    def _map(self, key: str, spec: CellPrimitiveSpec) -> None:
        g = self.geometry
        targets = self._neighbour_table(spec.target)  # (C, 3) or (C, 3, 2)
        extra = targets.ndim - 2
        valid = targets >= 0
        src = np.arange(g.n_cells).reshape((-1,) + (1,) * (extra + 1))
        src = np.broadcast_to(src, targets.shape)
        c_src = g.cell_centroids[src]
        c_dst = g.cell_centroids[np.where(valid, targets, 0)]
        step = c_dst - c_src
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        a_hat = np.where(valid[..., None], step / np.where(norm > 0, norm, 1.0), [1.0, 0.0])
        c_hat = np.stack([-a_hat[..., 1], a_hat[..., 0]], axis=-1)  # z x a
        if spec.target == "deflect":
            # c_hat toward the pivot Delta_0 = vertex k of the source cell (Table II caption).
            vertex = np.arange(3).reshape((1, 3) + (1,) * extra)
            pivot = g.lattice_xy[g.cells[src, np.broadcast_to(vertex, targets.shape)]]
            side = np.sign(np.sum((pivot - c_src) * c_hat, axis=-1, keepdims=True))
            c_hat = c_hat * np.where(side == 0, 1.0, side)
        d = g.pitch
        pos = spec.positions  # (k, 2) units of d
        points = (c_src[..., None, :] + d * (pos[:, 0, None] * a_hat[..., None, :]
                                             + pos[:, 1, None] * c_hat[..., None, :]))
        dist = np.linalg.norm(points[..., None, :] - g.lattice_xy, axis=-1)  # (..., k, n)
        tips = np.argmin(dist, axis=-1)
        miss = np.min(dist, axis=-1) > 0.05 * d
        if np.any(miss & valid[..., None]):
            raise ConfigError(f"primitives: [{key}] row positions do not land on lattice tips "
                              "for every cell; positions must be neutral tip positions in "
                              "units of d from C_0's centroid")
        off = spec.offsets  # (k, 3)
        world_xy = off[:, 0, None] * a_hat[..., None, :] + off[:, 1, None] * c_hat[..., None, :]
        offsets = np.concatenate([world_xy, np.broadcast_to(off[:, 2, None], world_xy.shape[:-1]
                                                            + (1,))], axis=-1)
        self.tips[key] = np.where(valid[..., None], tips, -1)
        self.offsets[key] = np.where(valid[..., None, None], offsets, 0.0)
        self.targets[key] = targets
        self.frames[key] = np.stack([a_hat, c_hat], axis=-2)

    # --- queries ---------------------------------------------------------------------
    def get(self, key: str, source_cell: int, slot: int, variant: int | None = None
            ) -> CellPrimitive:
        """Primitive ``key`` from ``source_cell`` through slot ``slot`` (edge or vertex k),
        P2 also ``variant`` (0 or 1). Raises ValueError if that target does not exist."""
        if key not in self.specs:
            raise ValueError(f"unknown cell primitive {key!r}; have {sorted(self.specs)}")
        index = (int(source_cell), int(slot))
        if self.targets[key].ndim == 3:
            if variant is None:
                raise ValueError(f"{key} needs variant=0 (table) or 1 (mirror)")
            index += (int(variant),)
        target = int(self.targets[key][index])
        if target < 0:
            raise ValueError(f"{key} from cell {source_cell} slot {slot}"
                             f"{'' if variant is None else f' variant {variant}'} leaves the array")
        a_hat, c_hat = self.frames[key][index]
        return CellPrimitive(key, int(source_cell), target, self.specs[key].labels,
                             self.tips[key][index].copy(), self.offsets[key][index].copy(),
                             a_hat.copy(), c_hat.copy())

    def moves(self, source_cell: int) -> list[tuple[str, int, int | None, int]]:
        """Every primitive available from ``source_cell``: ``(key, slot, variant, target)``."""
        out = []
        for key, targets in self.targets.items():
            t = targets[int(source_cell)]
            for index in zip(*np.nonzero(t >= 0), strict=True):
                slot = int(index[0])
                variant = int(index[1]) if t.ndim == 2 else None
                out.append((key, slot, variant, int(t[index])))
        return out

    def interior_cells(self) -> np.ndarray:
        """Cells from which every primitive has all its headings (all targets exist)."""
        full = sum(int(np.prod(t.shape[1:])) for t in self.targets.values())
        return np.array([c for c in range(self.geometry.n_cells)
                         if len(self.moves(c)) == full], dtype=int)

    def for_transfer(self, source_cell: int, target_cell: int, *, key: str | None = None
                     ) -> CellPrimitive:
        """The primitive (of kind ``key``, or the first that fits in P0, P1, P2 order) that
        moves an object from ``source_cell`` to ``target_cell``."""
        for k, slot, variant, target in self.moves(source_cell):
            if target == int(target_cell) and (key is None or k == key):
                return self.get(k, source_cell, slot, variant)
        raise ValueError(f"no cell primitive{'' if key is None else ' ' + key} moves cell "
                         f"{source_cell} to cell {target_cell}")

    def displacement(self, key: str, source_cells, slots, variants=None) -> np.ndarray:
        """Batched poses: ``(n_envs, n_tips, 3)`` m for ``source_cells``, ``slots`` (and P2
        ``variants``) ``(n_envs,)`` int. Every requested target must exist."""
        src = np.atleast_1d(np.asarray(source_cells, dtype=int))
        slot = np.broadcast_to(np.asarray(slots, dtype=int), src.shape)
        index = (src, slot)
        if self.targets[key].ndim == 3:
            if variants is None:
                raise ValueError(f"{key} needs variants (0 = table, 1 = mirror)")
            index += (np.broadcast_to(np.asarray(variants, dtype=int), src.shape),)
        if np.any(self.targets[key][index] < 0):
            raise ValueError(f"{key}: some requested transfers leave the array")
        tips = self.tips[key][index]  # (n_envs, k)
        offsets = self.offsets[key][index]  # (n_envs, k, 3)
        disp = np.zeros((src.shape[0], self.geometry.n_tips, 3))
        env = np.broadcast_to(np.arange(src.shape[0])[:, None], tips.shape)
        disp[env, tips] = offsets
        return disp


# --- holding a pose until the tracker confirms ----------------------------------------
def hold_times(array, tip_targets: np.ndarray, done: Callable[[object], np.ndarray], *,
               timeout: float, poll: float = 0.2) -> tuple[np.ndarray, float]:
    """Command ``tip_targets (n_envs, n_tips, 3)`` m and hold them, checking every ``poll`` s
    until ``done(array.read_objects()) -> (n_envs,) bool`` has held for every env once or
    ``timeout`` s pass.

    Returns ``(times (n_envs,) s, elapsed s)``: when each env was first seen done (inf
    where never). ``array`` is a ``control.array.Array``.
    """
    if not (np.isfinite(timeout) and timeout > 0 and np.isfinite(poll) and poll > 0):
        raise ValueError(f"timeout and poll must be > 0 (s), got {timeout}, {poll}")
    array.command(tip_targets)
    elapsed = 0.0
    ok = np.asarray(done(array.read_objects()), dtype=bool)
    times = np.where(ok, 0.0, np.inf)
    while not np.all(np.isfinite(times)) and elapsed < timeout - 1e-12:
        dt = min(poll, timeout - elapsed)
        array.wait(dt)
        elapsed += dt
        ok = np.asarray(done(array.read_objects()), dtype=bool)
        times = np.where(np.isinf(times) & ok, elapsed, times)
    return times, elapsed


def hold_until(array, tip_targets: np.ndarray, done: Callable[[object], np.ndarray], *,
               timeout: float, poll: float = 0.2) -> tuple[np.ndarray, float]:
    """Command ``tip_targets (n_envs, n_tips, 3)`` m and hold them, checking every ``poll`` s
    until ``done(array.read_objects()) -> (n_envs,) bool`` holds for every env or
    ``timeout`` s pass (paper: "the pose is held until tracking confirms traversal").

    ``array`` is a ``control.array.Array``. Returns ``(done (n_envs,), elapsed s)``: an
    env counts as done once it was seen done (``hold_times`` gives when).
    """
    times, elapsed = hold_times(array, tip_targets, done, timeout=timeout, poll=poll)
    return np.isfinite(times), elapsed
