"""Physics check 3: tension-only fabric. A region whose tips move together carries no
compressive stress and sags under gravity instead of staying flat."""

from __future__ import annotations

import numpy as np

from membrane_sim.fabric import load_fabric
from membrane_sim.sim import MembraneArraySim


def tension_tensor(fabric, F: np.ndarray) -> np.ndarray:
    """In-plane tension tensor (N/m, current frame) ``P F^T / J`` from the model's energy by
    central differences of W with respect to F (3 x 2)."""
    P = np.zeros((3, 2))
    h = 1e-7
    for i in range(3):
        for j in range(2):
            Fp, Fm = F.copy(), F.copy()
            Fp[i, j] += h
            Fm[i, j] -= h
            P[i, j] = (fabric.energy_density(Fp) - fabric.energy_density(Fm)) / (2 * h)
    n = np.cross(F[:, 0], F[:, 1])
    return P @ F.T / np.linalg.norm(n)


def test_slack_region_sags_and_carries_no_compression(geometry):
    fabric = load_fabric().with_changes(air_damping=100.0)  # settles faster, same statics
    centre = int(geometry.index(3, 4))
    ring = geometry.neighbours(centre)
    assert len(ring) == 6

    def settle(tips):
        sim = MembraneArraySim(geometry, fabric)
        sim.reset(tip_positions=tips)
        sim.step(tips[None], 0.4)
        return sim, sim.state()

    sim, neutral = settle(geometry.neutral_tips)
    tips = geometry.neutral_tips.copy()
    tips[ring, :2] = tips[centre, :2] + 0.6 * (tips[ring, :2] - tips[centre, :2])
    sim, squeezed = settle(tips)

    mesh = sim.mesh
    near = np.linalg.norm(mesh.rest_positions[:, :2] - geometry.lattice_xy[centre], axis=1)
    free = sim.free_mask & (near < 0.7 * geometry.pitch)
    sag_neutral = -(neutral.nodes[0, free, 2] - geometry.z_neutral).min()
    sag_squeezed = -(squeezed.nodes[0, free, 2] - geometry.z_neutral).min()
    # It sags: the slack fabric hangs, far below where the taut neutral sheet sits.
    assert sag_squeezed > 0.005, f"slack region sags only {sag_squeezed * 1e3:.2f} mm"
    assert sag_squeezed > 5 * sag_neutral

    # No compressive stress: every principal tension in the region is >= 0.
    cent = mesh.triangle_centroids()[:, :2]
    region = np.flatnonzero((np.linalg.norm(cent - geometry.lattice_xy[centre], axis=1)
                             < 0.6 * geometry.pitch) & ~mesh.lock_triangles)
    assert len(region) >= 6
    x = squeezed.nodes[0][mesh.triangles[region]]
    ds = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], axis=-1)
    F = ds @ mesh.inverse_rest[region]
    lowest = min(np.linalg.eigvalsh(tension_tensor(fabric, Fk)).min() for Fk in F)
    # The fibre terms are strictly tension-only; the gated shear term can leave a residual
    # compression of order tau^2 / T (see membrane_sim.fabric). Stated bound: below 1 % of
    # the warp tension at 10 % strain.
    bound = 0.01 * float(fabric.warp.tension(0.1))
    assert lowest > -bound, f"compressive principal tension {lowest:.4f} N/m (bound {bound:.3f})"
    # The fibres there are slack or barely taut (not pushed into compression).
    assert squeezed.triangle_strain[0, region, :2].max() < 0.01
