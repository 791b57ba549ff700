"""Solver properties: time-step halving, batch independence, the fused CPU kernel versus
the parallel (CUDA-layout) kernels, the stability estimate, error reporting and the API."""

from __future__ import annotations

import numpy as np
import pytest

from control.array import Array
from membrane_sim.bodies import RigidObject
from membrane_sim.cli import travelling_wave
from membrane_sim.sim import MembraneArraySim, SimConfig, SimulationError

CONTROL = 0.01  # s between wave commands


def drive(sim: MembraneArraySim, duration: float) -> list[np.ndarray]:
    """Run the travelling wave; return the object positions after every command."""
    out = []
    for k in range(int(round(duration / CONTROL))):
        tips = travelling_wave(sim.geometry, k * CONTROL, amplitude=0.01, wavelength=0.1,
                               frequency=1.0)
        sim.step(np.broadcast_to(tips, (sim.n_envs,) + tips.shape), CONTROL)
        out.append(sim.state().object_pos.copy())
    return out


@pytest.fixture(scope="module")
def box():
    return RigidObject.box(0.05, mass_kg=0.05)


def wave_trajectory(sim, duration, amplitude, frequency):
    """Object positions and node positions after every command of a travelling wave."""
    objs, nodes = [], []
    for k in range(int(round(duration / CONTROL))):
        tips = travelling_wave(sim.geometry, k * CONTROL, amplitude=amplitude, wavelength=0.1,
                               frequency=frequency)
        sim.step(tips[None], CONTROL)
        st = sim.state()
        objs.append(st.object_pos[0].copy())
        nodes.append(st.nodes[0].copy())
    return np.array(objs), np.array(nodes)


def test_halving_the_time_step_keeps_a_2s_membrane_trajectory(geometry):
    """Standard 10 mm wave, membrane alone, 2 s: stated tolerance 0.2 mm RMS and 1 mm at
    the 99.9th percentile over every node and every 10 ms sample."""
    coarse = MembraneArraySim(geometry)
    fine = MembraneArraySim(geometry, config=SimConfig(substeps=2 * coarse.substeps))
    _, a = wave_trajectory(coarse, 2.0, 0.01, 1.0)
    _, b = wave_trajectory(fine, 2.0, 0.01, 1.0)
    dev = np.linalg.norm(a - b, axis=-1)
    rms, p99 = np.sqrt(np.mean(dev ** 2)), np.percentile(dev, 99.9)
    # Slack flaps at the free edge can wrinkle either way (multi-stable), so the bound is
    # on the RMS and the 99.9th percentile rather than the single worst node.
    assert rms < 2e-4 and p99 < 1e-3, (
        f"rms {rms * 1e3:.3f} mm, 99.9 % {p99 * 1e3:.3f} mm, max {dev.max() * 1e3:.3f} mm")


def test_halving_the_time_step_keeps_a_2s_object_trajectory(geometry, box):
    """A 50 g box riding a gentle wave (4 mm, 0.5 Hz) for 2 s: stated tolerance 1 mm.
    (Under the standard 10 mm wave the box rocks over the domes chaotically: a 0.1 mm
    change of its start moves it tens of mm within a second, so no pointwise tolerance
    can hold there, whatever the time step.)"""
    coarse = MembraneArraySim(geometry, objects=[box])
    fine = MembraneArraySim(geometry, objects=[box],
                            config=SimConfig(substeps=2 * coarse.substeps))
    a, _ = wave_trajectory(coarse, 2.0, 0.004, 0.5)
    b, _ = wave_trajectory(fine, 2.0, 0.004, 0.5)
    assert np.abs(a[:, 0, 2] - a[0, 0, 2]).max() > 0.002  # it rides the wave
    dev = np.linalg.norm(a - b, axis=-1).max()
    assert dev < 1e-3, f"deviation {dev * 1e3:.2f} mm"


def test_bending_impulses_keep_the_trajectory(geometry, box):
    """Bending applied as an impulse once per physics step (the derived default at d/2)
    against every substep: the standard wave's 2 s membrane trajectory and the gentle
    wave's box trajectory agree within the time-step-halving tests' tolerances (measured:
    0.018 mm RMS, 0.14 mm at the 99.9th percentile, box 0.40 mm; halving the substep
    moves them 0.032 mm, 0.37 mm and 0.64 mm)."""
    held = MembraneArraySim(geometry)
    assert held.bending_every == held.substeps == 2
    every = MembraneArraySim(geometry, config=SimConfig(bending_every=1))
    _, a = wave_trajectory(held, 2.0, 0.01, 1.0)
    _, b = wave_trajectory(every, 2.0, 0.01, 1.0)
    dev = np.linalg.norm(a - b, axis=-1)
    rms, p99 = np.sqrt(np.mean(dev ** 2)), np.percentile(dev, 99.9)
    assert rms < 1e-4 and p99 < 1e-3, f"rms {rms * 1e3:.3f} mm, 99.9 % {p99 * 1e3:.3f} mm"
    oa, _ = wave_trajectory(MembraneArraySim(geometry, objects=[box]), 2.0, 0.004, 0.5)
    ob, _ = wave_trajectory(MembraneArraySim(geometry, objects=[box],
                                             config=SimConfig(bending_every=1)), 2.0, 0.004, 0.5)
    dev = np.linalg.norm(oa - ob, axis=-1).max()
    assert dev < 1e-3, f"box deviation {dev * 1e3:.2f} mm"
    with pytest.raises(ValueError, match="must divide"):
        MembraneArraySim(geometry, config=SimConfig(substeps=3, bending_every=2))
    with pytest.raises(ValueError, match="bending_every"):
        SimConfig(bending_every=0)


def test_batched_envs_match_single_env_runs(geometry, box):
    rng = np.random.default_rng(3)
    poses = np.broadcast_to(MembraneArraySim(geometry, objects=[box]).default_object_poses(),
                            (8, 1, 7)).copy()
    poses[:, 0, :2] += rng.uniform(-0.03, 0.03, size=(8, 2))
    batch = MembraneArraySim(geometry, objects=[box], n_envs=8)
    batch.reset(object_poses=poses)
    traj = np.array(drive(batch, 0.2))
    for e in (0, 5):
        single = MembraneArraySim(geometry, objects=[box], n_envs=1)
        single.reset(object_poses=poses[e])
        one = np.array(drive(single, 0.2))
        np.testing.assert_allclose(traj[:, e], one[:, 0], atol=1e-7)
        np.testing.assert_allclose(batch.state().nodes[e], single.state().nodes[0], atol=1e-7)


def test_parallel_kernels_match_fused_kernel(geometry, box):
    """The CUDA layout (one thread per element, atomics), run on the CPU, agrees with the
    fused per-environment kernel within float32 summation-order noise (measured 1.5e-8 m
    for the box and 4.2e-7 m for the nodes after 0.05 s; 1.4e-5 m for the nodes while the
    fused node pass still moved nodes before their neighbours' bending rows read them)."""
    fused = MembraneArraySim(geometry, objects=[box], n_envs=2)
    parallel = MembraneArraySim(geometry, objects=[box], n_envs=2, config=SimConfig(fused=False))
    assert fused.fused and not parallel.fused
    a = np.array(drive(fused, 0.05))
    b = np.array(drive(parallel, 0.05))
    np.testing.assert_allclose(a, b, atol=2e-7)
    np.testing.assert_allclose(fused.state().nodes, parallel.state().nodes, atol=3e-6)


def test_derived_substeps_are_stable_at_the_strain_limit(geometry):
    """Spread tips put the sheet at and beyond the 70 % strain limit; the derived
    substep count stays stable, one substep (0.5 ms) does not."""
    centre = geometry.neutral_tips.mean(axis=0)
    tips = centre + (geometry.neutral_tips - centre) * np.array([1.5, 1.5, 1.0])
    sim = MembraneArraySim(geometry)
    sim.reset(tip_positions=tips)
    sim.step(tips[None], 0.1)
    sim.set_node_velocities(np.random.default_rng(0).normal(0, 0.05, (1, sim.mesh.n_nodes, 3)))
    sim.step(tips[None], 0.1)
    assert sim.state().triangle_strain[0, :, :2].max() > 0.7
    bad = MembraneArraySim(geometry, config=SimConfig(substeps=1))
    bad.reset(tip_positions=tips)
    with pytest.raises(SimulationError, match=r"env 0 at physics step \d+"):
        bad.step(tips[None], 0.1)


def test_explosion_names_env_and_step(geometry):
    sim = MembraneArraySim(geometry, n_envs=3)
    v = np.zeros((3, sim.mesh.n_nodes, 3))
    v[1, np.flatnonzero(sim.free_mask)[:5], 2] = 1e4  # env 1 blows up, the others are fine
    sim.set_node_velocities(v)
    with pytest.raises(SimulationError, match=r"env 1 at physics step 0"):
        sim.step(sim.neutral_targets(), 0.01)


def test_api_validation_and_array_interface(geometry, box):
    sim = MembraneArraySim(geometry, objects=[box], n_envs=2)
    assert isinstance(sim, Array)
    assert sim.physics_dt == pytest.approx(5e-4)
    with pytest.raises(ValueError, match="multiple of physics_dt"):
        sim.step(sim.neutral_targets(), 0.0003)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((3, geometry.n_tips, 3)), 0.001)
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.full((2, geometry.n_tips, 3), np.nan), 0.001)
    with pytest.raises(ValueError, match="object_poses"):
        sim.reset(object_poses=np.zeros((2, 3, 7)))
    far = sim.neutral_targets()
    far[:, :, 2] += 1.0  # unreachable: command clamps into the workspace
    rho = sim.command(far)
    assert rho.shape == (2,)
    sim.wait(0.05)
    tips = sim.read_tips()
    assert np.all(tips[..., 2] < geometry.neutral_tips[:, 2] + 0.2)
    objs = sim.read_objects()
    assert objs.position.shape == (2, 1, 3) and objs.lost.shape == (2, 1)
    st = sim.state()
    assert st.triangle_strain.shape == (2, sim.mesh.n_triangles, 3)
    assert st.object_quat.shape == (2, 1, 4) and st.time.shape == (2,)
    np.testing.assert_allclose(np.linalg.norm(st.object_quat, axis=-1), 1.0, atol=1e-5)
    # Resetting one env leaves the other alone.
    before = sim.state().nodes[1].copy()
    sim.reset(env_ids=[0])
    np.testing.assert_array_equal(sim.state().nodes[1], before)
    assert sim.state().time[0] == 0.0 and sim.state().time[1] > 0.0


def test_servo_tips_follow_first_order_lag(geometry):
    sim = MembraneArraySim(geometry)
    target = geometry.neutral_tips.copy()
    target[:, 2] += 0.01
    tau = geometry.config.servo_time_constant
    sim.step(target[None], tau)
    rise = (sim.read_tips()[0, :, 2] - geometry.neutral_tips[:, 2]) / 0.01
    np.testing.assert_allclose(rise, 1 - np.exp(-1.0), rtol=1e-4)


def test_object_leaving_the_array_is_lost(geometry):
    ball = RigidObject.sphere(0.03, mass_kg=0.02)
    sim = MembraneArraySim(geometry, objects=[ball])
    x_max = sim.mesh.footprint[1]
    y_mid = geometry.lattice_xy[:, 1].mean()
    sim.reset(object_poses=np.array([[x_max + 0.01, y_mid, geometry.z_neutral + 0.05,
                                      1, 0, 0, 0]]))
    sim.step(geometry.neutral_tips[None], 0.4)
    st = sim.state()
    assert st.lost[0, 0]
    assert sim.read_objects().lost[0, 0]


def test_cuda_kernels_compile(tmp_path):
    """No GPU here: compile the CUDA side (PTX, sm_90) with NVRTC so the parallel path's
    code generation is checked; its numerics are checked on the CPU by
    test_parallel_kernels_match_fused_kernel."""
    import warp as wp

    import membrane_sim.kernels as K

    wp.init()
    try:
        paths = wp.compile_aot_module(K, arch=90, module_dir=str(tmp_path), use_ptx=True)
    except Exception as exc:  # pragma: no cover - NVRTC missing from this Warp build
        if "nvrtc" in str(exc).lower() or "cuda" in str(exc).lower():
            pytest.skip(f"CUDA compilation unavailable: {exc}")
        raise
    assert paths and all(p.stat().st_size > 10000 for p in paths)
    assert "contacts_parallel" in paths[0].read_text()


def test_command_applies_the_span_projection(geometry):
    sim = MembraneArraySim(geometry)
    targets = sim.neutral_targets()
    centre = int(geometry.index(3, 3))
    targets[0, geometry.neighbours(centre), 2] -= 0.03
    targets[0, centre, 2] += 0.03  # 60 mm step to every neighbour: spans ~74 mm > 66.25 mm
    rho = sim.command(targets)
    assert rho[0] < 1.0
    spans = geometry.spans(sim._targets_np)
    assert spans.max() <= geometry.config.span_limit + 1e-6


def test_motion_bounded_rebuilds_find_the_same_contacts(geometry, box):
    """Contact lists rebuilt only when the motion bound reaches the margin give the same
    trajectory as exact lists rebuilt before every substep with no margin (the lists only
    filter candidates, so any complete list gives the same contacts)."""
    lazy = MembraneArraySim(geometry, objects=[box])
    eager = MembraneArraySim(geometry, objects=[box],
                             config=SimConfig(broadphase_every=1, broadphase_margin=1e-9))
    a = np.array(drive(lazy, 0.3))
    b = np.array(drive(eager, 0.3))
    n_lazy, n_eager = lazy._state.rebuilds.numpy()[0], eager._state.rebuilds.numpy()[0]
    # (the default 2.5 mm margin: 62 lazy rebuilds in these 0.3 s against 1200)
    assert n_eager == 600 * eager.substeps and n_lazy < n_eager / 10, (n_lazy, n_eager)
    np.testing.assert_allclose(a, b, atol=1e-7)


def test_arrays_read_raw_must_be_contiguous(geometry):
    """The fused kernel reads its arrays through raw accessors that assume a contiguous
    last dimension; a strided view must be refused, not read wrongly."""
    import warp as wp

    from membrane_sim import sim as sim_module

    sim = MembraneArraySim(geometry)
    K, model, state = sim._K, sim._model, sim._state
    sim_module._check_contiguous(K, model, state)  # as built: fine
    wide = wp.zeros((1, 2 * sim.mesh.n_nodes), dtype=wp.vec3)
    saved = state.v
    try:
        state.v = wide[:, ::2]  # every other node: stride 24 bytes, not 12
        with pytest.raises(RuntimeError, match="State.v must be contiguous"):
            sim_module._check_contiguous(K, model, state)
    finally:
        state.v = saved
