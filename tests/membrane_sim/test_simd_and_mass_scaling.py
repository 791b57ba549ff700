"""The SIMD (8-lane) fabric routine of the fused CPU kernel against the scalar element
routine, and the opt-in selective mass scaling (stable at one 0.5 ms substep at the
strain limit; it changes inertia only, so the static equilibrium is the same)."""

from __future__ import annotations

import numpy as np
import warp as wp

from control.kinematics import ArrayGeometry
from membrane_sim import kernels as K
from membrane_sim.fabric import load_fabric
from membrane_sim.sim import MembraneArraySim, SimConfig


@wp.kernel
def _scalar_forces(model: K.Model, x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
                   f: wp.array2d(dtype=wp.vec3), stiff: wp.array2d(dtype=float), fab: K.Fabric):
    e = wp.tid()
    for k in range(model.act_idx.shape[0]):
        K.accumulate_triangle(e, k, model.act_idx, model.act_coef, model.act_area, x, v, f,
                              stiff, 1, fab)


@wp.kernel
def _simd_forces(model: K.Model, x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
                 f: wp.array2d(dtype=wp.vec3), stiff: wp.array2d(dtype=float), fab: K.Fabric,
                 out: wp.array3d(dtype=K.vec8f), flat: wp.array2d(dtype=float),
                 edges: wp.array3d(dtype=K.vec8f)):
    e = wp.tid()
    K.accumulate_fabric8(e, model, x, v, out, flat, f, stiff, 1, fab, edges)


def _deformed(sim, rng):
    """Rest positions stretched up to ~80 % (every fibre state: slack, taut, past the
    limit), sheared and lifted, with random velocities."""
    x = sim.mesh.rest_positions.copy()
    c = x[:, :2].mean(axis=0)
    x[:, :2] = c + (x[:, :2] - c) * np.array([1.4, 1.25])
    x[:, 0] += 0.2 * (x[:, 1] - c[1])
    x += rng.normal(0, 0.004, x.shape)
    v = rng.normal(0, 0.2, x.shape)
    return x[None].astype(np.float32), v[None].astype(np.float32)


def test_simd_fabric_routine_equals_the_scalar_one(geometry):
    rng = np.random.default_rng(3)
    sim = MembraneArraySim(geometry)
    assert sim._model.tri8_node.shape[0] * K.LANES >= sim._model.act_idx.shape[0]
    x, v = _deformed(sim, rng)
    strains = sim.mesh.strains(x[0].astype(float), 0.0)
    assert strains[:, 0].max() > 0.7 and strains[:, :2].min() < 0.0  # taut and slack fibres
    out = {}
    for name, kern in (("scalar", _scalar_forces), ("simd", _simd_forces)):
        xa = wp.array(x, dtype=wp.vec3)
        va = wp.array(v, dtype=wp.vec3)
        f = wp.zeros((1, sim.mesh.n_nodes), dtype=wp.vec3)
        stiff = wp.zeros((1, sim.mesh.n_nodes), dtype=float)
        extra = ([sim._state.tri8_out, sim._state.tri8_flat, sim._state.tri8_edge]
                 if name == "simd" else [])
        wp.launch(kern, dim=1, inputs=[sim._model, xa, va, f, stiff, sim._fabric_struct] + extra)
        out[name] = (f.numpy()[0], stiff.numpy()[0])
    # the SIMD path gathers per free node (lock nodes' forces are never read)
    free = sim.free_mask
    fs, ks = out["scalar"][0][free], out["scalar"][1][free]
    fv, kv = out["simd"][0][free], out["simd"][1][free]
    scale = np.abs(fs).max()
    np.testing.assert_allclose(fv, fs, atol=2e-6 * scale)
    np.testing.assert_allclose(kv, ks, rtol=1e-5, atol=1e-6 * ks.max())


def test_padded_group_adds_nothing(geometry):
    """A mesh whose active triangle count is not a multiple of the lane count."""
    small = ArrayGeometry.from_config(geometry.config.replace(n_cols=4, n_rows=4))
    sim = MembraneArraySim(small)
    n_act = sim._model.act_idx.shape[0]
    assert n_act % K.LANES != 0
    coef = sim._model.tri8_coef.numpy()
    assert np.all(coef.transpose(0, 2, 1).reshape(-1, 5)[n_act:] == 0.0)
    sim.step(sim.neutral_targets(), 0.05)
    assert np.all(np.isfinite(sim.state().nodes))


def _spread(geometry, factor):
    centre = geometry.neutral_tips.mean(axis=0)
    return centre + (geometry.neutral_tips - centre) * np.array([factor, factor, 1.0])


def test_mass_scaling_is_stable_at_one_substep_beyond_the_strain_limit(geometry):
    """One 0.5 ms substep, which the plain explicit update cannot take at the strain limit
    (test_solver: test_derived_substeps_are_stable_at_the_strain_limit)."""
    tips = _spread(geometry, 1.5)
    sim = MembraneArraySim(geometry, config=SimConfig(mass_scaling=True))
    assert sim.substeps == 1
    sim.reset(tip_positions=tips)
    sim.step(tips[None], 0.1)
    sim.set_node_velocities(np.random.default_rng(0).normal(0, 0.05, (1, sim.mesh.n_nodes, 3)))
    sim.step(tips[None], 0.2)
    st = sim.state()
    assert st.triangle_strain[0, :, :2].max() > 0.7
    assert np.all(np.isfinite(st.nodes))
    scale = st.node_inertia_scale[0][sim.free_mask]
    assert scale.max() > 1.5  # the scaling really acted


def test_mass_scaling_keeps_the_static_equilibrium(geometry):
    """Inertia does not enter statics: the settled sheet under gravity with a tip field
    is the same with and without mass scaling (0.1 mm)."""
    tips = _spread(geometry, 1.1)
    xy = geometry.lattice_xy
    tips[:, 2] += 0.01 * np.sin(2 * np.pi * xy[:, 0] / 0.3)
    fabric = load_fabric()
    nodes = []
    for scaling in (False, True):
        sim = MembraneArraySim(geometry, fabric, config=SimConfig(mass_scaling=scaling))
        sim.reset(tip_positions=tips)
        sim.step(tips[None], 1.0)
        nodes.append(sim.state().nodes[0])
        if scaling:
            assert sim.state().node_inertia_scale[0].max() > 1.0
    dev = np.linalg.norm(nodes[0] - nodes[1], axis=1)
    assert np.percentile(dev, 99) < 1e-4, f"{np.percentile(dev, 99) * 1e3:.3f} mm"


@wp.kernel
def _groups(model: K.Model, x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
            fab: K.Fabric, out: wp.array3d(dtype=K.vec8f), edges: wp.array3d(dtype=K.vec8f),
            from_edges: int, inv_dt: float):
    e = wp.tid()
    for g in range(model.tri8_node.shape[0]):
        K.fabric_group8(e, g, model, x, v, out, 0, fab, edges, from_edges, inv_dt)


def test_strain_rates_from_stored_edges_equal_the_velocity_ones(geometry):
    """The fused kernel's substeps after the first take the fabric's strain rates from the
    edge vectors stored at the previous substep; the integrator moves every node by dt v,
    so that must give the velocity-based forces, to rounding."""
    rng = np.random.default_rng(5)
    sim = MembraneArraySim(geometry)
    x, v = _deformed(sim, rng)
    dt = 2.5e-4
    model, fab = sim._model, sim._fabric_struct
    groups = model.tri8_node.shape[0]
    results = {}
    for name in ("velocities", "edges"):
        out = wp.zeros((1, groups, K.TRI8_SLOTS), dtype=K.vec8f)
        edges = wp.zeros((1, groups, 6), dtype=K.vec8f)
        va = wp.array(v, dtype=wp.vec3)
        if name == "edges":  # the previous substep at x - dt v stores its edges
            wp.launch(_groups, dim=1, inputs=[model, wp.array(x - dt * v, dtype=wp.vec3), va,
                                              fab, out, edges, 0, 1.0 / dt])
        wp.launch(_groups, dim=1, inputs=[model, wp.array(x, dtype=wp.vec3), va, fab, out,
                                          edges, int(name == "edges"), 1.0 / dt])
        results[name] = out.numpy()[0, :, :9]
    ref, got = results["velocities"], results["edges"]
    # the damping's share of the forces: the same state without velocities
    out = wp.zeros((1, groups, K.TRI8_SLOTS), dtype=K.vec8f)
    wp.launch(_groups, dim=1, inputs=[model, wp.array(x, dtype=wp.vec3),
                                      wp.zeros((1, x.shape[1]), dtype=wp.vec3), fab, out,
                                      wp.zeros((1, groups, 6), dtype=K.vec8f), 0, 1.0 / dt])
    damping = np.abs(out.numpy()[0, :, :9] - ref).max()
    assert damping > 1e-2  # N: 0.027 here (v ~ 0.2 m/s)
    # float32 edges of ~2 cm differ by ~1e-8 m over dt: measured 1.5e-5 N (0.06 % of it)
    np.testing.assert_allclose(got, ref, atol=1e-2 * damping)
