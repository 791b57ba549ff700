"""Physics check 6: contact. A 15 mm cube inside a 43.3 mm cell rests on the membrane's
triangles (it would fall between nodes spaced 21.65 mm if only nodes collided); it slides
into the neighbouring cell when the tips tilt it there; a disc on a plane tilted at theta
accelerates at g (sin theta - mu cos theta) (Coulomb friction)."""

from __future__ import annotations

import numpy as np
import pytest

from control.kinematics import ArrayGeometry
from membrane_sim.bodies import RigidObject
from membrane_sim.fabric import FabricModel
from membrane_sim.sim import MembraneArraySim, SimConfig


def central_cell(geometry) -> int:
    return int(np.argmin(np.linalg.norm(geometry.cell_centroids
                                        - geometry.lattice_xy.mean(axis=0), axis=1)))


def surface_height(mesh, nodes, xy) -> float:
    """Height (m) of the deformed membrane at the in-plane point xy (m)."""
    x = nodes[mesh.triangles]
    for tri in x:
        a, b, c = tri[:, :2]
        m = np.array([b - a, c - a]).T
        lam = np.linalg.solve(m, xy - a)
        if lam.min() >= -1e-9 and lam.sum() <= 1 + 1e-9:
            w = np.array([1 - lam.sum(), lam[0], lam[1]])
            return float(w @ tri[:, 2])
    raise AssertionError("point outside the membrane")


@pytest.fixture(scope="module")
def cube_scene(geometry):
    cube = RigidObject.box(0.015, density=500.0)
    cell = central_cell(geometry)
    xy = geometry.cell_centroids[cell]
    sim = MembraneArraySim(geometry, objects=[cube])
    sim.reset(object_poses=np.array([[xy[0], xy[1], geometry.z_neutral + 0.0095, 1, 0, 0, 0]]))
    sim.step(geometry.neutral_tips[None], 1.0)
    return sim, cube, cell


def test_small_cube_rests_on_the_fabric_inside_a_cell(geometry, cube_scene):
    sim, cube, cell = cube_scene
    st = sim.state()
    pos = st.object_pos[0, 0]
    assert not st.lost[0, 0]
    assert geometry.cell_at(pos[:2]) == cell
    # The cube is smaller than the node spacing: node-only contact would let it drop
    # through to the cell's lowest point and out; it rests on the triangles instead.
    assert cube.size < sim.mesh.spacing
    under = surface_height(sim.mesh, st.nodes[0], pos[:2])
    bottom = pos[2] - cube.size / 2
    assert abs(bottom - under) < 0.0015, f"gap to the fabric {1e3 * (bottom - under):.2f} mm"
    assert np.linalg.norm(st.object_vel[0, 0]) < 0.01
    # It sits in the cell's pocket, below the dome tops of the cell's tips.
    assert pos[2] < geometry.z_neutral + geometry.config.dome_height + cube.size / 2


def test_small_cube_slides_into_the_tilted_neighbour_cell(geometry, cube_scene):
    sim, cube, cell = cube_scene
    neighbours = geometry.cell_edge_neighbours[cell]
    k = int(np.flatnonzero(neighbours >= 0)[0])
    target = int(neighbours[k])
    verts = geometry.cells[cell]
    shared = {int(verts[k]), int(verts[(k + 1) % 3])}
    opposite = int(verts[(k + 2) % 3])
    far = next(int(v) for v in geometry.cells[target] if int(v) not in shared)
    tips = geometry.neutral_tips.copy()
    tips[opposite, 2] += 0.015
    tips[far, 2] -= 0.015
    sim.step(tips[None], 0.6)
    st = sim.state()
    assert geometry.cell_at(st.object_pos[0, 0, :2]) == target
    assert not st.lost[0, 0]


def test_disc_on_tilted_plane_accelerates_at_coulomb_rate():
    base = ArrayGeometry.default()
    geometry = ArrayGeometry.from_config(base.config.replace(dome_height=0.0))
    theta, mu = np.radians(20.0), 0.2
    # A tilted plane is the flat sheet under gravity tilted by theta; a stiff, pretensioned
    # framed sheet keeps the plane flat under the disc.
    gravity = 9.81 * np.array([0.0, -np.sin(theta), -np.cos(theta)])
    fabric = FabricModel.isotropic_linear(3000.0, pretension=300.0)
    disc = RigidObject.cylinder(0.03, 0.004, mass_kg=0.01)
    sim = MembraneArraySim(geometry, fabric, objects=[disc],
                           config=SimConfig(gravity=tuple(gravity), friction=mu,
                                            pinned_boundary=True))
    c = geometry.lattice_xy.mean(axis=0)
    sim.reset(object_poses=np.array([[c[0], c[1] + 0.06, geometry.z_neutral + 0.0025,
                                      1, 0, 0, 0]]))
    t, y = [], []
    for _ in range(60):
        sim.step(geometry.neutral_tips[None], 0.005)
        st = sim.state()
        t.append(st.time[0])
        y.append(st.object_pos[0, 0, 1])
    t, y = np.asarray(t), np.asarray(y)
    window = (t > 0.05) & (t < 0.3)
    accel = -2.0 * np.polyfit(t[window], y[window], 2)[0]
    expected = 9.81 * (np.sin(theta) - mu * np.cos(theta))
    assert accel == pytest.approx(expected, rel=0.05)


def test_objects_touch_each_other(geometry):
    """A 30 mm box dropped on a 40 mm box comes to rest on it (object-object contact)."""
    lower = RigidObject.box(0.04, mass_kg=0.02)
    upper = RigidObject.box(0.03, mass_kg=0.01)
    sim = MembraneArraySim(geometry, objects=[lower, upper])
    poses = sim.default_object_poses()
    poses[1, :3] = poses[0, :3] + [0.0, 0.0, 0.042]
    sim.reset(object_poses=poses)
    sim.step(geometry.neutral_tips[None], 1.0)
    st = sim.state()
    assert not st.lost.any()
    gap = st.object_pos[0, 1, 2] - st.object_pos[0, 0, 2]
    # Centres 35 mm apart when touching; the sampled faces may interlock by ~1-2 mm.
    assert 0.032 < gap < 0.0365, f"centre separation {gap * 1e3:.2f} mm"
    assert np.linalg.norm(st.object_pos[0, 1, :2] - st.object_pos[0, 0, :2]) < 0.01
    assert np.linalg.norm(st.object_vel[0], axis=1).max() < 0.01
