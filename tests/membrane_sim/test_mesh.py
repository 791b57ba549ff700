"""Membrane triangulation."""

from __future__ import annotations

import numpy as np
import pytest

from control.kinematics import ArrayGeometry
from membrane_sim.mesh import MembraneMesh


@pytest.mark.parametrize("divisor", [2, 4, 8])
def test_mesh_covers_footprint_with_tips_on_nodes(geometry, divisor):
    mesh = MembraneMesh.build(geometry, divisor)
    assert mesh.spacing == pytest.approx(geometry.pitch / divisor)
    x0, x1, y0, y1 = mesh.footprint
    assert (x1 - x0, y1 - y0) == pytest.approx((0.32475, 0.2625), abs=1e-4)  # ~325 x 263 mm
    assert mesh.rest_area.sum() == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-9)
    np.testing.assert_allclose(mesh.rest_positions[mesh.tip_nodes, :2], geometry.lattice_xy,
                               atol=1e-12)
    # counter-clockwise, no slivers
    p = mesh.rest_positions[mesh.triangles, :2]
    cross = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
             - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    assert np.all(cross > 0)
    # bending stencils vanish on the flat sheet
    n, w, _ = mesh.bending_stencils
    assert np.abs(np.einsum("ek,ekd->ed", w, mesh.rest_positions[n])).max() < 1e-12


def test_mesh_for_another_array(geometry):
    other = ArrayGeometry.from_config(geometry.config.replace(n_cols=4, n_rows=6, pitch=0.05,
                                                              footprint_margin=0.01))
    mesh = MembraneMesh.build(other, 4)
    assert len(mesh.tip_nodes) == 24 and np.all(mesh.tip_nodes >= 0)
    lo, hi = other.bounds
    x0, x1, y0, y1 = mesh.footprint
    assert x0 == pytest.approx(lo[0] - 0.01) and y1 == pytest.approx(hi[1] + 0.01)
    assert mesh.rest_area.sum() == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-9)


def test_rejects_bad_divisor(geometry):
    for bad in (0, 1, 3, 2.5):
        with pytest.raises(ValueError, match="divisor"):
            MembraneMesh.build(geometry, bad)


def test_bending_rows_equal_the_edge_stencils(geometry):
    from membrane_sim.sim import _bending_rows

    mesh = MembraneMesh.build(geometry, 2)
    free = ~mesh.is_lock_node
    x = mesh.rest_positions + np.random.default_rng(0).normal(0, 0.002, mesh.rest_positions.shape)
    nodes, w, c = mesh.bending_stencils
    s = np.einsum("ek,ekd->ed", w, x[nodes])  # (n_e, 3)
    stencil = np.zeros_like(x)
    np.add.at(stencil, nodes.reshape(-1), (-(c[:, None] * w)[:, :, None] * s[:, None, :])
              .reshape(-1, 3))
    row, col, val = _bending_rows(mesh, free)
    csr = np.stack([-np.add.reduceat(val * x[col, d], row[:-1]) for d in range(3)], axis=1)
    np.testing.assert_allclose(csr, stencil[free], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("divisor", [2, 4])
def test_folded_bending_rows_equal_the_full_operator(geometry, divisor):
    """Folding the rigid lock nodes into their tips (sim._bending_rows_folded) must give
    the same bending action Q x as the full operator whenever every lock node sits at
    its tip plus its fixed offset."""
    from membrane_sim.sim import _bending_rows, _bending_rows_folded

    mesh = MembraneMesh.build(geometry, divisor)
    free = ~mesh.is_lock_node
    rng = np.random.default_rng(divisor)
    tips = geometry.neutral_tips + rng.normal(0, 0.01, geometry.neutral_tips.shape)
    x = mesh.rest_positions + rng.normal(0, 0.003, mesh.rest_positions.shape)
    lock = mesh.lock_tip >= 0
    x[lock] = tips[mesh.lock_tip[lock]] + mesh.lock_offset[lock]
    row, col, val = _bending_rows(mesh, free)
    full = np.stack([np.add.reduceat(val * x[col, d], row[:-1]) for d in range(3)], axis=1)
    nrow, ncol, nval, trow, tcol, tval, const = _bending_rows_folded(mesh, free)
    n_rows = len(nrow) - 1
    assert n_rows == len(row) - 1
    assert len(nval) + len(tval) < len(val)  # the point of folding: fewer entries
    folded = const.copy()
    r_node = np.repeat(np.arange(n_rows), np.diff(nrow))
    np.add.at(folded, r_node, nval[:, None] * x[ncol])
    r_tip = np.repeat(np.arange(n_rows), np.diff(trow))
    np.add.at(folded, r_tip, tval[:, None] * tips[tcol])
    scale = np.abs(full).max()
    np.testing.assert_allclose(folded, full, rtol=0, atol=1e-9 * scale)
