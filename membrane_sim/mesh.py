"""Triangulation of the membrane over the array footprint, with tip-lock patches.

Layout (array frame, m)
-----------------------
* The sheet covers the footprint: the neutral tips' bounding box grown by
  ``[membrane].footprint_margin`` on every side (263 x 325 mm for the paper's array).
  It is flat at the neutral tip height ``z_neutral`` and unstretched there (the
  reference configuration of the fabric model).
* Nodes lie on a triangular lattice aligned with the tip lattice, spacing
  ``h = d / divisor`` (``divisor`` even: 2 gives the paper's 21.65 mm, 4 and 8 refine).
  Lattice rows run along x, ``h sqrt(3)/2`` apart; every tip coincides with a node.
  Where a row's first or last node falls short of the footprint edge it is moved onto
  the edge (if within h/2) or a node is added there, so the free outer edge is straight.
* Tip locks: every tip holds a bonded patch of radius ``[tip_lock].radius``. Its centre
  node sits on the tip and ``n_rim`` (>= 6) rim nodes lie on the lock circle at angles
  30 deg + k 360/n_rim (between the lattice directions); lattice nodes closer than
  ``radius + 0.35 h`` to the centre are dropped. Lock nodes move rigidly with the tip
  (the delta platform stays parallel to the base, so the offsets never rotate).
  Triangles whose three nodes belong to one lock are "lock triangles": rigid, unstrained.
* Triangles come from a Delaunay triangulation of the node positions (counter-
  clockwise in xy, so the normal of an undeformed triangle is +z).
* Bending stencils: every interior edge (two triangles) not inside one lock, with the
  constant weights of the discrete isometric bending energy (Bergou et al. 2006):
  ``E = 1/2 c |sum_k K_k x_k|^2``, ``c = 3 B / (A_1 + A_2)``,
  ``K = (cot a1 + cot b1, cot a0 + cot b0, -(cot a0 + cot a1), -(cot b0 + cot b1))`` for
  the edge (x0, x1) and opposite vertices x2, x3 (angles a: triangle with x2, b: x3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import Delaunay

from control.kinematics import ArrayGeometry

__all__ = ["MembraneMesh"]

SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True, eq=False)
class MembraneMesh:
    """A triangulated membrane. All arrays SI, array frame.

    rest_positions: ``(n_nodes, 3)`` m, flat reference configuration.
    triangles: ``(n_tri, 3)`` int, counter-clockwise in xy.
    lock_tip: ``(n_nodes,)`` int, the tip whose lock patch holds the node, -1 if free.
    lock_offset: ``(n_nodes, 3)`` m, node minus tip position (0 for free nodes).
    tip_nodes: ``(n_tips,)`` int, the node at each tip centre.
    boundary: ``(n_nodes,)`` bool, node on the footprint's outer edge.
    lattice: ``(n_nodes,)`` bool, node exactly on the regular lattice (not rim / moved).
    spacing: h, m. divisor: d / h. footprint: (x_min, x_max, y_min, y_max) m.
    """

    rest_positions: np.ndarray
    triangles: np.ndarray
    lock_tip: np.ndarray
    lock_offset: np.ndarray
    tip_nodes: np.ndarray
    boundary: np.ndarray
    lattice: np.ndarray
    spacing: float
    divisor: int
    footprint: tuple[float, float, float, float]

    # --- construction -------------------------------------------------------------
    @classmethod
    def build(cls, geometry: ArrayGeometry, divisor: int = 2) -> "MembraneMesh":
        """Mesh the footprint of ``geometry`` at spacing ``pitch / divisor`` (divisor even)."""
        if not isinstance(divisor, (int, np.integer)) or divisor < 2 or divisor % 2:
            raise ValueError(f"divisor must be an even integer >= 2 (2 -> d/2), got {divisor!r}")
        cfg = geometry.config
        d = geometry.pitch
        h = d / divisor
        hy = h * SQRT3 / 2.0
        lo, hi = geometry.bounds
        margin = cfg.footprint_margin
        x_min, x_max = lo[0] - margin, hi[0] + margin
        y_min, y_max = lo[1] - margin, hi[1] + margin
        tips_xy = geometry.lattice_xy
        tol = 1e-9 * d
        # Row r is at y = lo_y + r hy; tip row j is lattice row j * divisor (even).
        r_lo = -int(math.ceil((lo[1] - y_min) / hy - 1e-9))
        r_hi = int(math.ceil((y_max - lo[1]) / hy - 1e-9))
        x_origin = lo[0] - (geometry.col_row[np.argmin(tips_xy[:, 0] + 1e3 * tips_xy[:, 1]), 1]
                            % 2) * cfg.odd_row_offset * d
        pts: list[tuple[float, float]] = []
        on_lattice: list[bool] = []
        on_edge: list[bool] = []
        tip_set = {(round(x / tol), round(y / tol)) for x, y in tips_xy}

        def is_tip(x: float, y: float) -> bool:
            return (round(x / tol), round(y / tol)) in tip_set

        for r in range(r_lo, r_hi + 1):
            y = lo[1] + r * hy
            y_lattice = True
            if y < y_min - tol:
                y, y_lattice = y_min, False
            elif y > y_max + tol:
                y, y_lattice = y_max, False
            elif r in (r_lo, r_hi) and abs(y - (y_min if r == r_lo else y_max)) > tol:
                pass
            # Row offset that keeps every tip on a node (tip rows are even rows).
            off = x_origin + (r % 2) * 0.5 * h
            k0 = int(math.ceil((x_min - off) / h - 1e-9))
            k1 = int(math.floor((x_max - off) / h + 1e-9))
            xs = [off + k * h for k in range(k0, k1 + 1)]
            lat = [y_lattice] * len(xs)
            # Straight left/right edges.
            if xs and xs[0] - x_min > tol:
                if xs[0] - x_min <= 0.5 * h + tol and not is_tip(xs[0], y):
                    xs[0], lat[0] = x_min, False
                else:
                    xs.insert(0, x_min)
                    lat.insert(0, False)
            if xs and x_max - xs[-1] > tol:
                if x_max - xs[-1] <= 0.5 * h + tol and not is_tip(xs[-1], y):
                    xs[-1], lat[-1] = x_max, False
                else:
                    xs.append(x_max)
                    lat.append(False)
            for x, la in zip(xs, lat):
                pts.append((x, y))
                on_lattice.append(la)
                on_edge.append(abs(x - x_min) < tol or abs(x - x_max) < tol
                               or abs(y - y_min) < tol or abs(y - y_max) < tol)
        xy = np.asarray(pts, dtype=float)
        on_lattice_a = np.asarray(on_lattice)
        on_edge_a = np.asarray(on_edge)
        # Which lattice node is each tip?
        dist = np.linalg.norm(xy[:, None, :] - tips_xy[None, :, :], axis=-1)  # (N, n_tips)
        nearest = dist.min(axis=1)
        tip_of_node = np.where(nearest < 1e-6 * d, dist.argmin(axis=1), -1)
        if np.count_nonzero(tip_of_node >= 0) != geometry.n_tips:
            raise RuntimeError("mesh construction lost a tip (lattice not aligned)")
        radius = cfg.lock_radius
        keep = np.ones(len(xy), dtype=bool)
        if radius > 0:
            keep &= (nearest >= radius + 0.35 * h) | (tip_of_node >= 0)
        xy, on_lattice_a, on_edge_a, tip_of_node = (xy[keep], on_lattice_a[keep], on_edge_a[keep],
                                                    tip_of_node[keep])
        lock_tip = np.where(tip_of_node >= 0, tip_of_node, -1)
        offsets = np.zeros((len(xy), 2))
        extra_xy, extra_tip, extra_off, extra_edge = [], [], [], []
        if radius > 0:
            n_rim = max(6, 6 * int(round(2 * math.pi * radius / (6 * h))))
            ang = math.radians(30.0) + 2 * math.pi * np.arange(n_rim) / n_rim
            ring = radius * np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (n_rim, 2)
            for t in range(geometry.n_tips):
                p = tips_xy[t] + ring
                inside = ((p[:, 0] >= x_min - tol) & (p[:, 0] <= x_max + tol)
                          & (p[:, 1] >= y_min - tol) & (p[:, 1] <= y_max + tol))
                # A rim point outside the footprint is clipped onto the edge.
                p = np.stack([np.clip(p[:, 0], x_min, x_max), np.clip(p[:, 1], y_min, y_max)], -1)
                for k in range(n_rim):
                    extra_xy.append(p[k])
                    extra_tip.append(t)
                    extra_off.append(p[k] - tips_xy[t])
                    extra_edge.append(not inside[k] or abs(p[k, 0] - x_min) < tol
                                      or abs(p[k, 0] - x_max) < tol or abs(p[k, 1] - y_min) < tol
                                      or abs(p[k, 1] - y_max) < tol)
        if extra_xy:
            ex = np.asarray(extra_xy)
            # Drop clipped duplicates (two rim points clipped onto the same edge point).
            xy = np.concatenate([xy, ex])
            lock_tip = np.concatenate([lock_tip, np.asarray(extra_tip)])
            offsets = np.concatenate([offsets, np.asarray(extra_off)])
            on_lattice_a = np.concatenate([on_lattice_a, np.zeros(len(ex), dtype=bool)])
            on_edge_a = np.concatenate([on_edge_a, np.asarray(extra_edge)])
            _, first = np.unique(np.round(xy / tol).astype(np.int64), axis=0, return_index=True)
            sel = np.sort(first)
            xy, lock_tip, offsets = xy[sel], lock_tip[sel], offsets[sel]
            on_lattice_a, on_edge_a = on_lattice_a[sel], on_edge_a[sel]
        tri = Delaunay(xy).simplices.astype(np.int64)
        p = xy[tri]
        cross = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                 - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
        tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
        tri = tri[np.abs(cross) > 1e-6 * h * h]
        # Number nodes and triangles in spatial order (rows of the lattice, then x), after
        # the triangulation (so it is the same one): neighbours get nearby indices, so the
        # simulator's per-node and per-triangle passes walk memory in order. (Built as
        # above, the rim nodes came last and a triangle's nodes were ~300 indices apart.)
        order = np.lexsort((xy[:, 0], np.floor((xy[:, 1] - y_min) / hy + 0.5)))
        inverse = np.empty_like(order)
        inverse[order] = np.arange(len(order))
        xy, lock_tip, offsets = xy[order], lock_tip[order], offsets[order]
        on_lattice_a, on_edge_a = on_lattice_a[order], on_edge_a[order]
        tri = inverse[tri]
        c = xy[tri].mean(axis=1)
        tri = tri[np.lexsort((c[:, 0], np.floor((c[:, 1] - y_min) / hy)))]
        tip_nodes = np.full(geometry.n_tips, -1, dtype=np.int64)
        centre = np.flatnonzero((lock_tip >= 0) & (np.linalg.norm(offsets, axis=1) == 0))
        tip_nodes[lock_tip[centre]] = centre
        z = geometry.z_neutral
        rest = np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)
        lock_offset = np.concatenate([offsets, np.zeros((len(xy), 1))], axis=1)
        return cls(rest_positions=rest, triangles=tri, lock_tip=lock_tip.astype(np.int64),
                   lock_offset=lock_offset, tip_nodes=tip_nodes, boundary=on_edge_a,
                   lattice=on_lattice_a, spacing=h, divisor=int(divisor),
                   footprint=(x_min, x_max, y_min, y_max))

    @classmethod
    def from_triangles(cls, xy: np.ndarray, triangles: np.ndarray, *, z: float = 0.0
                       ) -> "MembraneMesh":
        """A lock-free mesh from node positions ``xy (n, 2)`` m and ``triangles (m, 3)``
        (reoriented counter-clockwise); for strip tests and custom sheets."""
        xy = np.asarray(xy, dtype=float)
        tri = np.asarray(triangles, dtype=np.int64).copy()
        p = xy[tri]
        cross = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
                 - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
        tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        tol = 1e-9 * float(np.max(hi - lo))
        edge = ((np.abs(xy[:, 0] - lo[0]) < tol) | (np.abs(xy[:, 0] - hi[0]) < tol)
                | (np.abs(xy[:, 1] - lo[1]) < tol) | (np.abs(xy[:, 1] - hi[1]) < tol))
        edges = np.linalg.norm(p[:, 1] - p[:, 0], axis=1)
        n = len(xy)
        return cls(rest_positions=np.concatenate([xy, np.full((n, 1), z)], axis=1),
                   triangles=tri, lock_tip=np.full(n, -1, dtype=np.int64),
                   lock_offset=np.zeros((n, 3)), tip_nodes=np.zeros(0, dtype=np.int64),
                   boundary=edge, lattice=np.ones(n, dtype=bool), spacing=float(edges.mean()),
                   divisor=0, footprint=(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])))

    # --- sizes --------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return len(self.rest_positions)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @property
    def n_tips(self) -> int:
        return len(self.tip_nodes)

    # --- derived static data ------------------------------------------------------
    @cached_property
    def is_lock_node(self) -> np.ndarray:
        return self.lock_tip >= 0

    @cached_property
    def lock_triangles(self) -> np.ndarray:
        """``(n_tri,)`` bool: all three nodes belong to the same lock patch (rigid)."""
        lt = self.lock_tip[self.triangles]
        return (lt[:, 0] >= 0) & (lt[:, 0] == lt[:, 1]) & (lt[:, 0] == lt[:, 2])

    @cached_property
    def rest_area(self) -> np.ndarray:
        """``(n_tri,)`` m^2, reference area of each triangle."""
        p = self.rest_positions[self.triangles, :2]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])

    @cached_property
    def inverse_rest(self) -> np.ndarray:
        """``(n_tri, 2, 2)`` 1/m: ``Dm^-1`` with ``Dm = [X1 - X0, X2 - X0]`` (xy columns)."""
        p = self.rest_positions[self.triangles, :2]
        dm = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=-1)  # (n, 2, 2)
        return np.linalg.inv(dm)

    @cached_property
    def node_area(self) -> np.ndarray:
        """``(n_nodes,)`` m^2, lumped (one third of each adjacent triangle)."""
        out = np.zeros(self.n_nodes)
        np.add.at(out, self.triangles.reshape(-1), np.repeat(self.rest_area / 3.0, 3))
        return out

    @cached_property
    def bending_stencils(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(nodes ``(n_e, 4)`` int, weights ``K (n_e, 4)``, area factor ``3/(A1+A2) (n_e,)``
        1/m^2) for every interior edge not inside one lock (see module docstring)."""
        tri = self.triangles
        edges: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for t, (a, b, c) in enumerate(tri):
            for i, j, k in ((a, b, c), (b, c, a), (c, a, b)):
                edges.setdefault((min(i, j), max(i, j)), []).append((t, k))
        lock_tri = self.lock_triangles
        nodes, weights, factor = [], [], []
        xy = self.rest_positions[:, :2]
        area = self.rest_area

        def cot(p, q, r) -> float:  # cot of the angle at p in triangle p, q, r
            u, v = q - p, r - p
            return float(np.dot(u, v) / abs(u[0] * v[1] - u[1] * v[0]))

        for (i, j), adj in edges.items():
            if len(adj) != 2:
                continue
            (ta, k), (tb, m) = adj
            if lock_tri[ta] and lock_tri[tb]:
                continue
            x0, x1, x2, x3 = xy[i], xy[j], xy[k], xy[m]
            a0, a1 = cot(x0, x1, x2), cot(x1, x0, x2)
            b0, b1 = cot(x0, x1, x3), cot(x1, x0, x3)
            nodes.append((i, j, k, m))
            weights.append((a1 + b1, a0 + b0, -(a0 + a1), -(b0 + b1)))
            factor.append(3.0 / (area[ta] + area[tb]))
        return (np.asarray(nodes, dtype=np.int64).reshape(-1, 4),
                np.asarray(weights, dtype=float).reshape(-1, 4), np.asarray(factor, dtype=float))

    def node_at(self, xy: np.ndarray, *, tol: float = 1e-6) -> np.ndarray:
        """Index of the node at each point ``(..., 2)`` m (within ``tol`` m), -1 if none."""
        xy = np.asarray(xy, dtype=float)
        d = np.linalg.norm(xy[..., None, :] - self.rest_positions[:, :2], axis=-1)
        return np.where(d.min(axis=-1) < tol, d.argmin(axis=-1), -1)

    def triangle_centroids(self, positions: np.ndarray | None = None) -> np.ndarray:
        """``(..., n_tri, 3)`` m, centroids of the triangles (rest if positions is None)."""
        p = self.rest_positions if positions is None else np.asarray(positions)
        return p[..., self.triangles, :].mean(axis=-2)

    def strains(self, positions: np.ndarray, warp_angle: float = 0.0) -> np.ndarray:
        """Per-triangle strains ``(..., n_tri, 3)``: warp and weft engineering strain and
        the shear ``gamma`` (fraction) for node positions ``(..., n_nodes, 3)`` m."""
        x = np.asarray(positions, dtype=float)[..., self.triangles, :]  # (..., n, 3, 3)
        ds = np.stack([x[..., 1, :] - x[..., 0, :], x[..., 2, :] - x[..., 0, :]], axis=-1)
        F = ds @ self.inverse_rest  # (..., n, 3, 2)
        a = np.array([math.cos(warp_angle), math.sin(warp_angle)])
        b = np.array([-math.sin(warp_angle), math.cos(warp_angle)])
        fa, fb = F @ a, F @ b
        la, lb = np.linalg.norm(fa, axis=-1), np.linalg.norm(fb, axis=-1)
        gamma = np.sum(fa * fb, axis=-1) / np.maximum(la * lb, 1e-12)
        return np.stack([la - 1.0, lb - 1.0, gamma], axis=-1)

    def summary(self) -> str:
        return (f"membrane mesh d/{self.divisor} (h = {self.spacing * 1e3:.2f} mm): "
                f"{self.n_nodes} nodes ({int(self.is_lock_node.sum())} on locks), "
                f"{self.n_triangles} triangles ({int(self.lock_triangles.sum())} rigid lock), "
                f"{len(self.bending_stencils[0])} bending edges")
