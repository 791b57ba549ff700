"""The MuJoCo flex comparison scene (membrane_sim.mujoco_flex): builds, is stable at 2 kHz,
tips follow the first-order servo lag, and the membrane sags under its own weight.

Skipped when the optional ``mujoco`` package is not installed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from control.kinematics import ArrayGeometry  # noqa: E402
from membrane_sim.mujoco_flex import (  # noqa: E402
    FlexMaterial,
    MujocoFlexBatch,
    MujocoFlexScene,
    flex_mesh,
    load_flex_material,
)

G = 9.81


@pytest.fixture(scope="module")
def geometry() -> ArrayGeometry:
    return ArrayGeometry.default()


@pytest.fixture(scope="module")
def bare_scene(geometry) -> MujocoFlexScene:
    return MujocoFlexScene(geometry, with_object=False)


def travelling_wave(geometry: ArrayGeometry, t: float, amplitude: float = 0.01,
                    wavelength: float = 0.2, period: float = 1.0) -> np.ndarray:
    """Tip targets (n_tips, 3) m: a travelling wave along +x."""
    x = geometry.lattice_xy[:, 0]
    tips = geometry.neutral_tips.copy()
    tips[:, 2] += amplitude * np.sin(2 * np.pi * (x / wavelength - t / period))
    return tips


def test_mesh_is_the_refined_tip_lattice(geometry):
    mesh = flex_mesh(geometry, 2)
    d = geometry.pitch
    # Tips are nodes 0..n_tips-1, at their lattice positions.
    np.testing.assert_allclose(mesh.rest_xy[mesh.tip_nodes], geometry.lattice_xy, atol=1e-12)
    # Footprint = the tips' bounding box (325 x 263 mm for the paper's array).
    lo, hi = mesh.rest_xy.min(axis=0), mesh.rest_xy.max(axis=0)
    np.testing.assert_allclose(lo, geometry.lattice_xy.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi, geometry.lattice_xy.max(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi - lo, [0.32475, 0.26249], atol=1e-5)
    # The sheet is covered exactly once: triangle areas sum to the box area.
    assert mesh.node_area.sum() == pytest.approx(np.prod(hi - lo), rel=1e-9)
    # Every edge is d/2 long in the lattice interior; boundary ones are no longer than d/2.
    tri = mesh.triangles
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    lengths = np.linalg.norm(mesh.rest_xy[e[:, 0]] - mesh.rest_xy[e[:, 1]], axis=1)
    assert lengths.max() == pytest.approx(d / 2, rel=1e-9)
    assert np.median(lengths) == pytest.approx(d / 2, rel=1e-9)
    assert mesh.spacing == pytest.approx(0.02165)
    # d/4 has four times the triangles.
    assert len(flex_mesh(geometry, 4).triangles) == 4 * len(tri)
    with pytest.raises(ValueError, match="power of two"):
        flex_mesh(geometry, 3)


def test_material_follows_the_fabric_file():
    mat = load_flex_material()
    assert mat.thickness == pytest.approx(4e-4)
    assert mat.areal_density == pytest.approx(0.2)
    # E t = mean of warp and weft initial moduli (N/m) of the orthotropic file.
    from membrane_sim.fabric import load_fabric

    fab = load_fabric()
    et = 0.5 * (fab.warp.initial_modulus + fab.weft.initial_modulus)
    assert mat.membrane_stiffness == pytest.approx(et)
    assert mat.damping == pytest.approx(fab.strain_rate_damping / et)
    with pytest.raises(ValueError, match="poisson_ratio"):
        FlexMaterial(poisson_ratio=0.5)


def test_scene_builds_with_the_paper_settings(geometry):
    scene = MujocoFlexScene(geometry)
    m = scene.model
    assert m.opt.timestep == pytest.approx(5e-4)  # 2 kHz
    assert scene.integrator == "discrete"
    assert m.nflex == 1 and m.flex_vertnum[0] == scene.mesh.n_nodes
    assert m.nu == 3 * geometry.n_tips
    pos, quat = scene.object_pose()
    assert pos.shape == (3,) and quat.shape == (4,)
    np.testing.assert_allclose(scene.tips(), geometry.neutral_tips, atol=1e-9)
    assert scene.surface_nodes().shape == (scene.mesh.n_nodes, 3)


def test_stable_for_one_second_of_a_wave_at_2khz(geometry):
    scene = MujocoFlexScene(geometry)
    control_dt = 0.02
    steps = int(round(1.0 / control_dt))
    for i in range(steps):
        scene.step(travelling_wave(geometry, i * control_dt), control_dt)
    assert scene.time == pytest.approx(1.0)
    nodes = scene.surface_nodes()
    assert np.all(np.isfinite(nodes))
    # Nothing flew off: every node within a few wave amplitudes of the neutral plane.
    assert np.abs(nodes[:, 2] - geometry.z_neutral).max() < 0.05
    # Tips lag the moving target by about tau: within 2 x amplitude x omega x tau.
    err = np.linalg.norm(scene.tips() - travelling_wave(geometry, 1.0 - control_dt), axis=1)
    assert err.max() < 2 * 0.01 * 2 * np.pi * 0.05 + 1e-3
    assert not scene.object_lost()
    pos, _ = scene.object_pose()
    assert pos[2] > geometry.z_neutral - 0.02  # resting on the sheet, not fallen through


def test_tips_follow_a_first_order_lag(bare_scene, geometry):
    """Known answer: a step of the target gives z(t) = A (1 - exp(-t / tau))."""
    scene = bare_scene
    tau = scene.servo_time_constant
    assert tau == pytest.approx(geometry.config.servo_time_constant)
    scene.reset()
    scene.step(geometry.neutral_tips, 0.05)
    k = geometry.index(3, 4)
    start = scene.tips()[k].copy()
    target = geometry.neutral_tips.copy()
    amp = 0.01
    target[k, 2] += amp
    dt = 0.0025
    t = np.arange(1, int(round(4 * tau / dt)) + 1) * dt
    z = np.empty_like(t)
    for i in range(len(t)):
        scene.step(target, dt)
        z[i] = (scene.tips()[k, 2] - start[2]) / amp
    expected = 1.0 - np.exp(-t / tau)
    # The discrete-time position servo adds about one physics step of delay.
    assert np.abs(z - expected).max() < 0.03
    fitted_tau = -np.sum(t * t) / np.sum(t * np.log(np.clip(1.0 - z, 1e-9, None)))
    assert fitted_tau == pytest.approx(tau, rel=0.05)
    # The other tips stay put (the servo is stiff against the membrane's pull).
    others = np.delete(np.arange(geometry.n_tips), k)
    drift = np.linalg.norm(scene.tips()[others] - geometry.neutral_tips[others], axis=1)
    assert drift.max() < 1e-4


def test_membrane_sags_under_gravity(bare_scene, geometry):
    """At rest the sheet hangs between the tips, and the tips carry exactly its weight."""
    scene = bare_scene
    scene.reset()
    scene.step(geometry.neutral_tips, 1.0)
    nodes = scene.surface_nodes()
    assert np.all(np.isfinite(nodes))
    free = scene.mesh.free_nodes
    sag = geometry.z_neutral - nodes[free, 2]
    assert np.all(sag > 0)  # every free node hangs below the tips
    interior = free[np.all((scene.mesh.rest_xy[free] > geometry.lattice_xy.min(0) + 0.03)
                           & (scene.mesh.rest_xy[free] < geometry.lattice_xy.max(0) - 0.03),
                           axis=1)]
    assert 1e-4 < np.median(geometry.z_neutral - nodes[interior, 2]) < 0.02
    # Static balance: the tip servos (gravity-compensated bodies) hold the weight of
    # the free nodes; the tip nodes' own share rides on the tip bodies.
    d = scene.data
    z_act = scene.batch._ctrl[:, 2]
    lift = d.actuator_force[z_act].sum()
    weight = scene.mesh.node_area[free].sum() * scene.material.areal_density * G
    assert lift == pytest.approx(weight, rel=0.02)


def test_static_surface_holds_the_commanded_tips(bare_scene, geometry):
    x, y = geometry.lattice_xy.T
    targets = geometry.neutral_tips.copy()
    targets[:, 2] += 0.01 * (x - x.mean()) / np.ptp(x)
    nodes = bare_scene.static_surface(targets, 0.3)
    np.testing.assert_allclose(nodes[:geometry.n_tips], targets, atol=2e-4)
    # Between the tips the surface follows the tilt (a plane is harmonic).
    mid = bare_scene.mesh.free_nodes
    tilt = 0.01 * (bare_scene.mesh.rest_xy[mid, 0] - x.mean()) / np.ptp(x) + geometry.z_neutral
    assert np.median(np.abs(nodes[mid, 2] - tilt)) < 0.01


def test_batch_envs_are_independent_and_deterministic(geometry):
    batch = MujocoFlexBatch(geometry, 3, with_object=False)
    targets = np.broadcast_to(geometry.neutral_tips, (3, geometry.n_tips, 3)).copy()
    targets[2, :, 2] += 0.005
    batch.step(targets, 0.05)
    nodes = batch.surface_nodes()
    assert nodes.shape == (3, batch.n_nodes, 3)
    np.testing.assert_array_equal(nodes[0], nodes[1])
    assert np.abs(nodes[2, :, 2] - nodes[0, :, 2]).max() > 1e-3
    batch.reset(env_ids=[2])
    np.testing.assert_allclose(batch.time, [0.05, 0.05, 0.0], atol=1e-12)


def test_bad_input_is_rejected(bare_scene, geometry):
    with pytest.raises(ValueError, match="shape"):
        bare_scene.step(np.zeros((3, 3)), 0.01)
    with pytest.raises(ValueError, match="multiple of the timestep"):
        bare_scene.step(geometry.neutral_tips, 0.0101)
    bad = geometry.neutral_tips.copy()
    bad[0, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        bare_scene.step(bad, 0.01)
    with pytest.raises(ValueError, match="object_mass"):
        MujocoFlexScene(geometry, object_mass=-1.0)


def test_divergence_raises_naming_the_env(geometry):
    """Explicit Euler cannot hold flex elasticity at 2 kHz (MuJoCo's docs; measured): the
    scene must raise, naming env and time, rather than return a reset or NaN state."""
    from membrane_sim.mujoco_flex import SimulationDiverged

    scene = MujocoFlexBatch(geometry, 2, with_object=False, integrator="Euler",
                            servo_stiffness=2e3)
    with pytest.raises(SimulationDiverged, match=r"env 0 .*t = "):
        scene.step(geometry.neutral_tips, 0.1)


def test_array_interface_projects_and_steps(geometry):
    from membrane_sim.mujoco_flex import MujocoFlexArray

    arr = MujocoFlexArray(MujocoFlexBatch(geometry, 2, with_object=True))
    targets = arr.neutral_targets()
    targets[1, 0, 0] -= 0.012  # tips 0 and 1 pulled 24 mm apart: span 67.3 mm > 66.25 mm
    targets[1, 1, 0] += 0.012
    rho = arr.command(targets)
    assert rho[0] == pytest.approx(1.0) and 0.0 < rho[1] < 1.0
    spans = geometry.spans(arr._targets[1])
    assert spans.max() <= geometry.config.span_limit + 1e-9
    arr.wait(0.05)
    np.testing.assert_allclose(arr.batch.time, 0.05)
    objs = arr.read_objects()
    assert objs.position.shape == (2, 1, 3) and objs.yaw.shape == (2, 1)
    assert not objs.lost.any()
    # Tip 0 of env 1 is on its way out (first-order lag: ~63 % of the way after tau).
    moved = geometry.neutral_tips[0, 0] - arr.read_tips()[1, 0, 0]
    assert 0.5 * 0.012 * rho[1] < moved < 0.012
