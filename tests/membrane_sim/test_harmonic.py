"""Physics check 1: a taut, unloaded membrane is harmonic (paper, 'Departures from the
ideal surface').

Isotropic linear fabric with a uniform pretension T0, no gravity, the sheet's outer edge
held (a framed sheet, so the prestress is in equilibrium), small tip heights: to first
order the heights satisfy T0 lap(z) = 0 with the tips as Dirichlet points. The known
answer is the finite-difference Laplace solution on the same nodes with the cotangent
stencil (on the regular lattice this is the classical 6-point stencil z_i = mean of the
six neighbours).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from control.kinematics import ArrayGeometry
from membrane_sim.fabric import FabricModel
from membrane_sim.mesh import MembraneMesh
from membrane_sim.sim import MembraneArraySim, SimConfig


def cotangent_laplacian(mesh: MembraneMesh) -> sp.csr_matrix:
    xy = mesh.rest_positions[:, :2]
    rows, cols, vals = [], [], []
    for tri in mesh.triangles:
        for k in range(3):
            i, j, o = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            u, v = xy[i] - xy[o], xy[j] - xy[o]
            w = 0.5 * np.dot(u, v) / abs(u[0] * v[1] - u[1] * v[0])
            rows += [i, j, i, j]
            cols += [j, i, i, j]
            vals += [-w, -w, w, w]
    n = mesh.n_nodes
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def test_regular_interior_stencil_is_six_point_average(geometry):
    mesh = MembraneMesh.build(ArrayGeometry.from_config(geometry.config.replace(lock_radius=0.0)))
    L = cotangent_laplacian(mesh).toarray()
    i = mesh.node_at(geometry.lattice_xy[geometry.index(3, 3)] + [mesh.spacing, 0.0])
    nb = np.flatnonzero(np.abs(L[i]) > 1e-12)
    nb = nb[nb != i]
    assert len(nb) == 6
    np.testing.assert_allclose(L[i, nb] / L[i, i], -1.0 / 6.0, rtol=1e-9)


def test_taut_membrane_matches_laplace_solution(geometry):
    geo = ArrayGeometry.from_config(geometry.config.replace(lock_radius=0.0))
    fabric = FabricModel.isotropic_linear(20.0, pretension=50.0, air_damping=400.0,
                                          strain_rate_damping=0.0)
    sim = MembraneArraySim(geo, fabric, config=SimConfig(gravity=(0.0, 0.0, 0.0),
                                                         pinned_boundary=True))
    xy = geo.lattice_xy
    span = xy.max(axis=0) - xy.min(axis=0)
    heights = 0.003 * np.sin(2 * np.pi * xy[:, 0] / span[0]) * np.cos(np.pi * xy[:, 1] / span[1])
    tips = geo.neutral_tips.copy()
    tips[:, 2] += heights
    sim.reset(tip_positions=tips)
    sim.step(tips[None], 0.25)
    z = sim.state().nodes[0, :, 2] - geo.z_neutral

    mesh = sim.mesh
    L = cotangent_laplacian(mesh)
    fixed = ~sim.free_mask
    z_fixed = np.zeros(mesh.n_nodes)
    z_fixed[mesh.tip_nodes] = heights
    free = np.flatnonzero(~fixed)
    fx = np.flatnonzero(fixed)
    z_fd = z_fixed.copy()
    z_fd[free] = spla.spsolve(L[free][:, free].tocsc(), -L[free][:, fx] @ z_fixed[fx])

    err = np.abs(z[free] - z_fd[free]).max()
    assert err < 0.02 * np.abs(heights).max(), f"max deviation {err * 1e3:.4f} mm"
    # It is a real shape, not a flat sheet: interior nodes move by a sizeable fraction.
    assert np.abs(z_fd[free]).max() > 0.3 * np.abs(heights).max()
