"""Physics check 7: the fabric over a lock patch does not strain; the patch moves
rigidly with its tip."""

from __future__ import annotations

import numpy as np

from membrane_sim.mesh import MembraneMesh
from membrane_sim.sim import MembraneArraySim


def test_lock_patches_are_resolved_at_every_spacing(geometry):
    for divisor in (2, 4, 8):
        mesh = MembraneMesh.build(geometry, divisor)
        for tip in (0, geometry.index(3, 3)):
            on_lock = np.flatnonzero(mesh.lock_tip == tip)
            r = np.linalg.norm(mesh.lock_offset[on_lock, :2], axis=1)
            rim = r > 0
            assert rim.sum() >= 6 or tip == 0  # corner tips lose clipped rim nodes
            np.testing.assert_allclose(r[rim], geometry.config.lock_radius, rtol=1e-9,
                                       atol=1e-12) if tip != 0 else None
        assert mesh.lock_triangles.sum() >= 4 * geometry.n_tips


def test_fabric_over_locks_does_not_strain(geometry):
    sim = MembraneArraySim(geometry)
    centre = int(geometry.index(3, 4))
    tips = geometry.neutral_tips.copy()
    ring = geometry.neighbours(centre)
    tips[ring, :2] = tips[centre, :2] + 1.3 * (tips[ring, :2] - tips[centre, :2])
    tips[centre, 2] += 0.015
    sim.step(tips[None], 0.3)
    st = sim.state()
    mesh = sim.mesh
    strain = st.triangle_strain[0]
    lock = mesh.lock_triangles
    assert np.abs(strain[lock]).max() < 1e-5
    # ... while the fabric just outside the centre lock is strongly strained.
    tri_tip = mesh.lock_tip[mesh.triangles]
    touching = (tri_tip == centre).any(axis=1) & ~lock
    assert strain[touching, :2].max() > 0.1
    # Rigid motion: every lock node sits at its tip plus the rest offset.
    on = mesh.is_lock_node
    want = st.tips[0][mesh.lock_tip[on]] + mesh.lock_offset[on]
    np.testing.assert_allclose(st.nodes[0][on], want, atol=2e-6)
