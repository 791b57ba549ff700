"""Physics check 4: mesh convergence of the equilibrium under a fixed non-trivial tip
field (full default fabric, gravity, locks) as the spacing goes d/2 -> d/4 -> d/8.

On a 4 x 4 array (geometry is data; the paper's 8 x 8 differs only in size) the
equilibria at d/2, d/4 and d/8 are compared with a d/16 reference at the d/2 lattice
nodes away from the free edge: the RMS error must shrink at each refinement. The
observed orders (printed) were about 1.2 (d/2 -> d/4, the 6 mm locks are under-resolved
at 21.65 mm) and 1.9 (d/4 -> d/8, the asymptotic second order of linear triangles).
"""

from __future__ import annotations

import numpy as np

from control.kinematics import ArrayGeometry
from membrane_sim.fabric import load_fabric
from membrane_sim.sim import MembraneArraySim


def test_equilibrium_converges_under_refinement(geometry):
    small = ArrayGeometry.from_config(geometry.config.replace(n_cols=4, n_rows=4))
    fabric = load_fabric().with_changes(air_damping=200.0)  # same statics, settles faster
    xy = small.lattice_xy
    span = xy.max(axis=0) - xy.min(axis=0)
    centre = small.neutral_tips.mean(axis=0)
    tips = centre + (small.neutral_tips - centre) * np.array([1.1, 1.1, 1.0])
    tips[:, 2] += 0.008 * (np.sin(np.pi * (xy[:, 0] - xy[:, 0].min()) / span[0])
                           * np.sin(np.pi * (xy[:, 1] - xy[:, 1].min()) / span[1]))
    results = {}
    for divisor in (2, 4, 8, 16):
        sim = MembraneArraySim(small, fabric, divisor=divisor)
        sim.reset(tip_positions=tips)
        sim.step(tips[None], 0.25)
        results[divisor] = (sim.mesh, sim.state().nodes[0])
    coarse = results[2][0]
    probe = coarse.rest_positions[coarse.lattice & ~coarse.is_lock_node & ~coarse.boundary, :2]
    assert len(probe) >= 15
    at = {d: nodes[mesh.node_at(probe)] for d, (mesh, nodes) in results.items()}
    assert all((mesh.node_at(probe) >= 0).all() for mesh, _ in results.values())
    err = {d: float(np.sqrt(np.mean(np.sum((at[d] - at[16]) ** 2, axis=1)))) for d in (2, 4, 8)}
    orders = (np.log2(err[2] / err[4]), np.log2(err[4] / err[8]))
    print(f"RMS error vs d/16 (mm): d/2 {err[2] * 1e3:.4f}, d/4 {err[4] * 1e3:.4f}, "
          f"d/8 {err[8] * 1e3:.4f}; observed orders {orders[0]:.2f}, {orders[1]:.2f}")
    assert err[2] > err[4] > err[8]
    assert orders[1] > 1.0
    # The field is non-trivial: nodes move by far more than the discretisation error.
    assert np.abs(at[16] - coarse.rest_positions[coarse.node_at(probe)]).max() > 10 * err[2]
