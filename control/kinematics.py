"""The robot model: the tip lattice and the linear-delta kinematics.

Frames
------
*Array frame*: x along a lattice row, y across rows, z up (m). Delta (i, j) — column i,
row j — has its base centroid at ``x = i d + (j odd) * odd_row_offset * d``,
``y = j d sqrt(3)/2``, ``z = 0`` and its tip, at the neutral pose, straight above at
``z = z_neutral``. Tip index ``k = j * n_cols + i``.

*Delta frame*: the array frame translated to one delta's base centroid; same axes.

Kinematic model (paper section 4.1)
-----------------------------------
Three vertical prismatic actuators sit at azimuths theta_i about the base centroid,
with in-plane unit vectors ``u_i = (cos theta_i, sin theta_i)``. Actuator i's carriage
is at ``r_b u_i + q_i z`` where ``q_i`` is its extension (m). A link of length ``l`` joins
it to the platform at ``p + r_p u_i`` (p: platform centre); the platform stays parallel
to the base. Each link is therefore one distance constraint

    |p_xy - (r_b - r_p) u_i|^2 + (p_z - q_i)^2 = l^2 ,  with p_z > q_i (platform above),

and the tip is ``t = p + h z``. Inverse kinematics is closed form,
``q_i = p_z - sqrt(l^2 - rho_i^2)``; forward kinematics intersects three spheres.
The workspace is the set of tips with every ``q_i`` inside the actuator limits and
every ``rho_i < l``: each lateral section is the intersection of three discs of radius
``l`` centred at ``(r_b - r_p) u_i``, cut by the stroke, so it is C3v symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import shortest_path

from control.config import ConfigError, Field, asset_path, load_toml, read_section

__all__ = [
    "ArrayConfig",
    "ArrayGeometry",
    "DeltaKinematics",
    "load_array_config",
    "ConfigError",
]

SQRT3 = float(np.sqrt(3.0))

_LATTICE = [
    Field("n_cols", "int", "count", low=1, high=1000),
    Field("n_rows", "int", "count", low=1, high=1000),
    Field("pitch", "float", "m", low=0.0, high=1.0, low_open=True),
    Field("odd_row_offset", "float", "fraction of d", low=-1.0, high=1.0, default=0.5,
          required=False),
]
_DELTA = [
    Field("actuator_azimuths", "floats", "rad", low=-7.0, high=7.0, length=3),
    Field("base_radius", "float", "m", low=0.0, high=0.5),
    Field("platform_radius", "float", "m", low=0.0, high=0.5),
    Field("link_length", "float", "m", low=0.0, high=1.0, low_open=True),
    Field("tip_height", "float", "m", low=0.0, high=1.0),
    Field("stroke", "float", "m", low=0.0, high=1.0, low_open=True),
]
_ACTUATOR = [
    Field("min_extension", "float", "m", low=0.0, high=1.0),
    Field("max_extension", "float", "m", low=0.0, high=1.0, low_open=True),
    Field("neutral_extension", "float", "m", low=0.0, high=1.0),
    Field("servo_time_constant", "float", "s", low=0.0, high=10.0, low_open=True),
]
_TIP_LOCK = [
    Field("radius", "float", "m", low=0.0, high=0.1),
    Field("dome_radius", "float", "m", low=0.0, high=0.5, low_open=True),
    Field("dome_height", "float", "m", low=0.0, high=0.1),
]
_MEMBRANE = [
    Field("strain_limit", "float", "fraction", low=0.0, high=10.0, low_open=True),
    Field("footprint_margin", "float", "m", low=0.0, high=1.0, default=0.0, required=False),
]
_PROJECTION = [Field("eta", "float", "fraction", low=0.0, high=1.0, low_open=True)]


@dataclass(frozen=True)
class ArrayConfig:
    """Everything ``assets/array.toml`` says, validated. SI units (m, s, rad)."""

    n_cols: int
    n_rows: int
    pitch: float
    odd_row_offset: float
    actuator_azimuths: tuple[float, float, float]
    base_radius: float
    platform_radius: float
    link_length: float
    tip_height: float
    stroke: float
    min_extension: float
    max_extension: float
    neutral_extension: float
    servo_time_constant: float
    lock_radius: float
    dome_radius: float
    dome_height: float
    strain_limit: float
    footprint_margin: float
    eta: float

    @property
    def s_max(self) -> float:
        """Largest admissible span between neighbouring tips, (1 + eps_max) d (m)."""
        return (1.0 + self.strain_limit) * self.pitch

    @property
    def span_limit(self) -> float:
        """eta * s_max (m): what the span projection enforces (66.25 mm for the paper)."""
        return self.eta * self.s_max

    @classmethod
    def from_table(cls, table: dict, source: str = "array.toml") -> ArrayConfig:
        lat = read_section(table, "lattice", _LATTICE, source=source)
        dl = read_section(table, "delta", _DELTA, source=source)
        act = read_section(table, "actuator", _ACTUATOR, source=source)
        lock = read_section(table, "tip_lock", _TIP_LOCK, source=source)
        mem = read_section(table, "membrane", _MEMBRANE, source=source)
        proj = read_section(table, "projection", _PROJECTION, source=source)
        extra = sorted(set(table) - {"lattice", "delta", "actuator", "tip_lock", "membrane",
                                     "projection"})
        if extra:
            raise ConfigError(f"{source}: unknown table(s) {', '.join(extra)}")
        cfg = cls(
            n_cols=lat["n_cols"], n_rows=lat["n_rows"], pitch=lat["pitch"],
            odd_row_offset=lat["odd_row_offset"],
            actuator_azimuths=tuple(dl["actuator_azimuths"]),
            base_radius=dl["base_radius"], platform_radius=dl["platform_radius"],
            link_length=dl["link_length"], tip_height=dl["tip_height"], stroke=dl["stroke"],
            min_extension=act["min_extension"], max_extension=act["max_extension"],
            neutral_extension=act["neutral_extension"],
            servo_time_constant=act["servo_time_constant"],
            lock_radius=lock["radius"], dome_radius=lock["dome_radius"],
            dome_height=lock["dome_height"],
            strain_limit=mem["strain_limit"], footprint_margin=mem["footprint_margin"],
            eta=proj["eta"],
        )
        cfg._check_consistency(source)
        return cfg

    def _check_consistency(self, source: str) -> None:
        def bad(key: str, why: str) -> ConfigError:
            return ConfigError(f"{source}: {key}: {why}")

        if not self.min_extension < self.max_extension:
            raise bad("[actuator].max_extension", "must exceed [actuator].min_extension (m)")
        if self.max_extension > self.stroke:
            raise bad("[actuator].max_extension", "must not exceed [delta].stroke (m)")
        if not self.min_extension <= self.neutral_extension <= self.max_extension:
            raise bad("[actuator].neutral_extension",
                      "must lie within [min_extension, max_extension] (m)")
        offset = abs(self.base_radius - self.platform_radius)
        if offset >= self.link_length:
            raise bad("[delta].link_length",
                      "must exceed |base_radius - platform_radius| (m) or no pose is reachable")
        if self.lock_radius >= 0.5 * self.pitch:
            raise bad("[tip_lock].radius", "must be below half the pitch (m)")

    def replace(self, **changes) -> ArrayConfig:
        """A copy with some values changed (validated again)."""
        from dataclasses import asdict

        values = asdict(self)
        values.update(changes)
        values["actuator_azimuths"] = tuple(values["actuator_azimuths"])
        cfg = ArrayConfig(**values)
        cfg._check_consistency("ArrayConfig.replace")
        return cfg


def load_array_config(path: str | Path | None = None) -> ArrayConfig:
    """Load ``assets/array.toml`` (default) or another array description."""
    table, source = load_toml(asset_path("array.toml") if path is None else path)
    return ArrayConfig.from_table(table, source)


class DeltaKinematics:
    """Vectorised kinematics of one linear delta (all deltas are identical).

    Positions are tip positions in the *delta frame* (m), shape ``(..., 3)``;
    extensions are actuator extensions ``q`` (m), shape ``(..., 3)``, actuator order as
    ``actuator_azimuths``. Limits default to the commandable range
    ``[min_extension, max_extension]``; pass ``limits=(0, stroke)`` for the mechanical one.
    """

    def __init__(self, config: ArrayConfig, *, limits: tuple[float, float] | None = None):
        self.config = config
        self.link_length = config.link_length
        self.tip_height = config.tip_height
        az = np.asarray(config.actuator_azimuths, dtype=float)
        self.directions = np.stack([np.cos(az), np.sin(az)], axis=-1)  # (3, 2) u_i
        # Horizontal centre of each link's constraint circle: (r_b - r_p) u_i (m).
        self.link_centres = (config.base_radius - config.platform_radius) * self.directions
        lo, hi = limits if limits is not None else (config.min_extension, config.max_extension)
        if not lo < hi:
            raise ValueError(f"extension limits must be increasing, got {limits} (m)")
        self.q_min, self.q_max = float(lo), float(hi)
        self.neutral_extensions = np.full(3, config.neutral_extension)
        self.neutral_tip = self.forward(self.neutral_extensions)

    # --- inverse kinematics -------------------------------------------------------
    def _radial_sq(self, tips: np.ndarray) -> np.ndarray:
        diff = tips[..., None, :2] - self.link_centres  # (..., 3, 2)
        return np.einsum("...ij,...ij->...i", diff, diff)

    def inverse(self, tips: np.ndarray) -> np.ndarray:
        """Tip positions ``(..., 3)`` m (delta frame) -> extensions ``(..., 3)`` m.

        A tip whose horizontal offset puts a link beyond reach (rho_i >= l) gets NaN
        there; use ``in_workspace``/``project`` before sending anything onward.
        """
        tips = np.asarray(tips, dtype=float)
        rho_sq = self._radial_sq(tips)
        with np.errstate(invalid="ignore"):
            vertical = np.sqrt(self.link_length**2 - rho_sq)
        platform_z = tips[..., 2:3] - self.tip_height
        return platform_z - vertical

    # --- forward kinematics -------------------------------------------------------
    def forward(self, extensions: np.ndarray) -> np.ndarray:
        """Extensions ``(..., 3)`` m -> tip positions ``(..., 3)`` m (delta frame).

        Intersects the three spheres of radius l about (link_centre_i, q_i) and keeps
        the solution above the carriages. Extensions with no such solution (the spheres
        do not meet, or the platform would sit below a carriage) give NaN.
        """
        q = np.asarray(extensions, dtype=float)
        shape = q.shape[:-1]
        centres = np.concatenate(
            [np.broadcast_to(self.link_centres, shape + (3, 2)), q[..., None]], axis=-1
        )  # (..., 3, 3)
        c0, c1, c2 = centres[..., 0, :], centres[..., 1, :], centres[..., 2, :]
        # Two planes: 2 p.(c0 - ci) = |c0|^2 - |ci|^2 (radii equal).
        n1, n2 = c0 - c1, c0 - c2
        b1 = 0.5 * (np.sum(c0 * c0, -1) - np.sum(c1 * c1, -1))
        b2 = 0.5 * (np.sum(c0 * c0, -1) - np.sum(c2 * c2, -1))
        direction = np.cross(n1, n2)
        dd = np.sum(direction * direction, -1)
        # Point on the line: p0 = (b1 (n2 x dir) + b2 (dir x n1)) / |dir|^2.
        p0 = (b1[..., None] * np.cross(n2, direction) + b2[..., None] * np.cross(direction, n1)
              ) / dd[..., None]
        # |p0 + t dir - c0|^2 = l^2.
        w = p0 - c0
        a = dd
        b = 2.0 * np.sum(w * direction, -1)
        c = np.sum(w * w, -1) - self.link_length**2
        disc = b * b - 4.0 * a * c
        with np.errstate(invalid="ignore"):
            root = np.sqrt(disc)
        t1, t2 = (-b + root) / (2 * a), (-b - root) / (2 * a)
        s1, s2 = p0 + t1[..., None] * direction, p0 + t2[..., None] * direction
        platform = np.where((s1[..., 2] >= s2[..., 2])[..., None], s1, s2)
        # A solution with the platform at or below a carriage is not this mechanism's
        # branch (the links would point down): no valid pose.
        valid = (disc >= 0) & np.all(platform[..., 2:3] > q, axis=-1)
        platform = np.where(valid[..., None], platform, np.nan)
        return platform + np.array([0.0, 0.0, self.tip_height])

    # --- workspace ---------------------------------------------------------------
    def in_workspace(self, tips: np.ndarray, *, tol: float = 0.0) -> np.ndarray:
        """Boolean ``(...)``: the tip is reachable with every extension within limits.

        ``tol`` (m) shrinks the limits (positive) for a safety margin.
        """
        q = self.inverse(tips)
        ok = np.isfinite(q) & (q >= self.q_min + tol) & (q <= self.q_max - tol)
        rho_ok = self._radial_sq(np.asarray(tips, dtype=float)) < (self.link_length - tol) ** 2
        return np.all(ok & rho_ok, axis=-1)

    def project(self, tips: np.ndarray, *, tol: float = 1e-9, iterations: int = 48
                ) -> tuple[np.ndarray, np.ndarray]:
        """Bring unreachable tips ``(..., 3)`` m back into the workspace.

        Each unreachable target is moved along the straight line toward the neutral tip
        to the last reachable point (bisection, ``iterations`` halvings: 48 gives
        sub-nanometre precision on a 0.1 m segment). The workspace is star-shaped about
        the neutral pose, so this is well defined; it preserves the commanded direction,
        which is what a field command wants. Returns ``(projected, was_projected)``;
        NaN or infinite inputs are replaced by the neutral tip and flagged.
        """
        tips = np.array(tips, dtype=float)
        finite = np.all(np.isfinite(tips), axis=-1)
        tips = np.where(finite[..., None], tips, self.neutral_tip)
        inside = self.in_workspace(tips, tol=tol)
        if np.all(inside):
            return tips, ~finite
        delta = tips - self.neutral_tip
        lo = np.zeros(tips.shape[:-1])
        hi = np.ones(tips.shape[:-1])
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            ok = self.in_workspace(self.neutral_tip + mid[..., None] * delta, tol=tol)
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        scale = np.where(inside, 1.0, lo)
        return self.neutral_tip + scale[..., None] * delta, ~inside | ~finite

    def z_range(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reachable tip heights at horizontal position ``xy (..., 2)`` m: (z_low, z_high).

        Empty where z_low > z_high or a link cannot reach (NaN).
        """
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        l_sq = self.link_length**2
        # Per-actuator arithmetic (a reduction over a length-3 axis is slow in numpy).
        vertical = []
        for cx, cy in self.link_centres:
            rem = l_sq - ((x - cx) ** 2 + (y - cy) ** 2)
            with np.errstate(invalid="ignore"):
                vertical.append(np.where(rem > 0.0, np.sqrt(rem), np.nan))
        v0, v1, v2 = vertical
        z_low = self.q_min + np.maximum(np.maximum(v0, v1), v2) + self.tip_height
        z_high = self.q_max + np.minimum(np.minimum(v0, v1), v2) + self.tip_height
        return z_low, z_high


@dataclass(frozen=True)
class ArrayGeometry:
    """The tip lattice as data plus vectorised queries. Built from an ``ArrayConfig``.

    Attributes (all SI, array frame):
      bases: ``(n_tips, 3)`` m, base centroids (z = 0).
      neutral_tips: ``(n_tips, 3)`` m, tips at the neutral pose.
      edges: ``(n_edges, 2)`` int, neighbouring tip pairs (i < j), 6 per interior tip.
      cells: ``(n_cells, 3)`` int, triangles of mutually adjacent tips, counter-clockwise.
    """

    config: ArrayConfig
    kinematics: DeltaKinematics = field(repr=False, compare=False)

    @classmethod
    def from_config(cls, config: ArrayConfig) -> ArrayGeometry:
        return cls(config=config, kinematics=DeltaKinematics(config))

    @classmethod
    def default(cls) -> ArrayGeometry:
        """The paper's 8 x 8 array from ``assets/array.toml``."""
        return cls.from_config(load_array_config())

    @classmethod
    def from_file(cls, path: str | Path) -> ArrayGeometry:
        return cls.from_config(load_array_config(path))

    # --- lattice ------------------------------------------------------------------
    @property
    def pitch(self) -> float:
        return self.config.pitch

    @property
    def n_cols(self) -> int:
        return self.config.n_cols

    @property
    def n_rows(self) -> int:
        return self.config.n_rows

    @property
    def n_tips(self) -> int:
        return self.config.n_cols * self.config.n_rows

    def index(self, col: int | np.ndarray, row: int | np.ndarray) -> np.ndarray:
        """Tip index of (column, row)."""
        return np.asarray(row) * self.n_cols + np.asarray(col)

    @cached_property
    def col_row(self) -> np.ndarray:
        """``(n_tips, 2)`` int: (column, row) of every tip."""
        k = np.arange(self.n_tips)
        return np.stack([k % self.n_cols, k // self.n_cols], axis=-1)

    @cached_property
    def lattice_xy(self) -> np.ndarray:
        """``(n_tips, 2)`` m: in-plane neutral tip (= base) positions, array frame."""
        col, row = self.col_row[:, 0], self.col_row[:, 1]
        x = (col + (row % 2) * self.config.odd_row_offset) * self.pitch
        y = row * self.pitch * SQRT3 / 2.0
        return np.stack([x, y], axis=-1).astype(float)

    @cached_property
    def bases(self) -> np.ndarray:
        return np.concatenate([self.lattice_xy, np.zeros((self.n_tips, 1))], axis=-1)

    @cached_property
    def z_neutral(self) -> float:
        """Neutral tip height above the base plane (m)."""
        return float(self.kinematics.neutral_tip[2])

    @cached_property
    def neutral_tips(self) -> np.ndarray:
        return self.bases + self.kinematics.neutral_tip

    @cached_property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min_xy, max_xy) m of the neutral tips."""
        return self.lattice_xy.min(axis=0), self.lattice_xy.max(axis=0)

    @cached_property
    def adjacency(self) -> np.ndarray:
        """``(n_tips, n_tips)`` bool: tips one pitch apart."""
        diff = self.lattice_xy[:, None, :] - self.lattice_xy[None, :, :]
        dist = np.linalg.norm(diff, axis=-1)
        return np.abs(dist - self.pitch) < 1e-6 * self.pitch

    @cached_property
    def edges(self) -> np.ndarray:
        i, j = np.nonzero(np.triu(self.adjacency, k=1))
        return np.stack([i, j], axis=-1)

    @cached_property
    def edge_vectors(self) -> np.ndarray:
        """``(n_edges, 3)`` m: neutral lattice vector a from edges[:,0] to edges[:,1]."""
        return self.neutral_tips[self.edges[:, 1]] - self.neutral_tips[self.edges[:, 0]]

    def neighbours(self, tip: int) -> np.ndarray:
        """Indices of the tips adjacent to ``tip`` (6 in the interior)."""
        return np.flatnonzero(self.adjacency[tip])

    @cached_property
    def degree(self) -> np.ndarray:
        return self.adjacency.sum(axis=1)

    @cached_property
    def hops(self) -> np.ndarray:
        """``(n_tips, n_tips)`` int: lattice hop distance between tips."""
        d = shortest_path(self.adjacency.astype(np.int8), unweighted=True, directed=False)
        d[~np.isfinite(d)] = -1
        return d.astype(int)

    def ring(self, center: int, n: int) -> np.ndarray:
        """R_n(center): tips within ``n`` hops, centre included, truncated at the boundary.

        |R_1| = 7 and |R_2| = 19 in the interior (paper section 5.2). Sorted indices.
        """
        if n < 0:
            raise ValueError(f"ring order must be >= 0, got {n}")
        return np.flatnonzero((self.hops[center] >= 0) & (self.hops[center] <= n))

    def ring_mask(self, n: int) -> np.ndarray:
        """``(n_tips, n_tips)`` bool: row c marks the tips of R_n(c)."""
        return (self.hops >= 0) & (self.hops <= n)

    def nearest_tip(self, xy: np.ndarray) -> np.ndarray:
        """Index of the neutral tip nearest to each point ``(..., 2)`` m."""
        xy = np.asarray(xy, dtype=float)
        d = np.linalg.norm(xy[..., None, :] - self.lattice_xy, axis=-1)
        return np.argmin(d, axis=-1)

    # --- cells --------------------------------------------------------------------
    @cached_property
    def cells(self) -> np.ndarray:
        adj = self.adjacency
        i, j = self.edges[:, 0], self.edges[:, 1]
        common = adj[i] & adj[j]  # (n_edges, n_tips)
        e, k = np.nonzero(common)
        keep = k > j[e]
        tri = np.stack([i[e][keep], j[e][keep], k[keep]], axis=-1)
        # Counter-clockwise order.
        p = self.lattice_xy[tri]
        cross = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                 - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
        tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
        centroids = self.cell_centroids_of(tri)
        order = np.lexsort((centroids[:, 0], centroids[:, 1]))
        return tri[order]

    def cell_centroids_of(self, tri: np.ndarray) -> np.ndarray:
        return self.lattice_xy[tri].mean(axis=1)

    @cached_property
    def cell_centroids(self) -> np.ndarray:
        """``(n_cells, 2)`` m: in-plane centroid of each cell."""
        return self.cell_centroids_of(self.cells)

    @cached_property
    def n_cells(self) -> int:
        return len(self.cells)

    def cell_at(self, xy: np.ndarray) -> np.ndarray:
        """Index of the cell containing each point ``(..., 2)`` m (nearest centroid), -1
        where the point lies outside every cell."""
        xy = np.asarray(xy, dtype=float)
        d = np.linalg.norm(xy[..., None, :] - self.cell_centroids, axis=-1)
        best = np.argmin(d, axis=-1)
        tri = self.lattice_xy[self.cells[best]]  # (..., 3, 2)
        inside = np.ones(best.shape, dtype=bool)
        for a in range(3):
            p0, p1 = tri[..., a, :], tri[..., (a + 1) % 3, :]
            cr = (p1[..., 0] - p0[..., 0]) * (xy[..., 1] - p0[..., 1]) - (
                p1[..., 1] - p0[..., 1]) * (xy[..., 0] - p0[..., 0])
            inside &= cr >= -1e-9
        return np.where(inside, best, -1)

    def _cells_by_centroid(self, targets: np.ndarray) -> np.ndarray:
        """Cell index whose centroid matches each target point ``(..., 2)``, -1 if none."""
        d = np.linalg.norm(targets[..., None, :] - self.cell_centroids, axis=-1)
        best = np.argmin(d, axis=-1)
        return np.where(d.min(axis=-1) < 1e-6 * self.pitch, best, -1)

    @cached_property
    def cell_edge_neighbours(self) -> np.ndarray:
        """``(n_cells, 3)`` int: P0 targets, the cell across edge (v_k, v_k+1), -1 if none.

        Column k is the cell across the edge opposite vertex k+2 (mod 3); its centroid is
        C0's centroid reflected through that edge's midpoint.
        """
        tri = self.lattice_xy[self.cells]  # (n_cells, 3, 2)
        c = self.cell_centroids[:, None, :]
        mid = 0.5 * (tri + np.roll(tri, -1, axis=1))  # midpoint of edge (k, k+1)
        return self._cells_by_centroid(2.0 * mid - c)

    @cached_property
    def cell_node_neighbours(self) -> np.ndarray:
        """``(n_cells, 3)`` int: P1 targets, the cell opposite C0 across vertex k, -1 if none
        (C0's centroid point-reflected through the tip)."""
        tri = self.lattice_xy[self.cells]
        return self._cells_by_centroid(2.0 * tri - self.cell_centroids[:, None, :])

    @cached_property
    def cell_deflect_neighbours(self) -> np.ndarray:
        """``(n_cells, 3, 2)`` int: P2 targets, turning across vertex k into the cell two
        steps round that tip; [..., 0] turns counter-clockwise, [..., 1] clockwise (the
        mirror variant); -1 if none."""
        tri = self.lattice_xy[self.cells]  # (n, 3, 2)
        rel = self.cell_centroids[:, None, :] - tri
        out = []
        for angle in (2 * np.pi / 3, -2 * np.pi / 3):
            ca, sa = np.cos(angle), np.sin(angle)
            rot = np.stack([ca * rel[..., 0] - sa * rel[..., 1],
                            sa * rel[..., 0] + ca * rel[..., 1]], axis=-1)
            out.append(self._cells_by_centroid(tri + rot))
        return np.stack(out, axis=-1)

    @cached_property
    def cell_adjacency(self) -> np.ndarray:
        """``(n_cells, n_cells)`` bool: cells sharing an edge."""
        adj = np.zeros((self.n_cells, self.n_cells), dtype=bool)
        n = self.cell_edge_neighbours
        rows = np.repeat(np.arange(self.n_cells), 3)
        cols = n.reshape(-1)
        ok = cols >= 0
        adj[rows[ok], cols[ok]] = True
        return adj

    # --- kinematics over the whole array -----------------------------------------
    def to_delta_frame(self, tips: np.ndarray) -> np.ndarray:
        """Array-frame tips ``(..., n_tips, 3)`` -> each delta's own frame."""
        return np.asarray(tips, dtype=float) - self.bases

    def to_array_frame(self, local: np.ndarray) -> np.ndarray:
        return np.asarray(local, dtype=float) + self.bases

    def inverse(self, tips: np.ndarray) -> np.ndarray:
        """Array-frame tips ``(..., n_tips, 3)`` m -> extensions ``(..., n_tips, 3)`` m."""
        return self.kinematics.inverse(self.to_delta_frame(tips))

    def forward(self, extensions: np.ndarray) -> np.ndarray:
        """Extensions ``(..., n_tips, 3)`` m -> array-frame tips ``(..., n_tips, 3)`` m."""
        return self.to_array_frame(self.kinematics.forward(extensions))

    def spans(self, tips: np.ndarray) -> np.ndarray:
        """``(..., n_edges)`` m: distance between the two tips of every edge."""
        tips = np.asarray(tips, dtype=float)
        return np.linalg.norm(tips[..., self.edges[:, 1], :] - tips[..., self.edges[:, 0], :],
                              axis=-1)
