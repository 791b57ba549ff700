"""Rigid objects: mass properties and contact samples."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from membrane_sim.bodies import RigidObject


def test_box_mass_inertia_and_samples():
    b = RigidObject.box(0.05, mass_kg=0.05)
    assert b.inertia[0, 0] == pytest.approx(0.05 * (2 * 0.05 ** 2) / 12)
    # the sample spheres reproduce the box: outermost extent = half edge
    reach = np.abs(b.samples).max(axis=0) + b.sample_radius
    np.testing.assert_allclose(reach, 0.025, atol=1e-12)
    # spacing fine enough that a 15 mm cube has several samples per face
    small = RigidObject.box(0.015, density=500.0)
    assert small.mass == pytest.approx(500 * 0.015 ** 3)
    bottom = small.samples[:, 2] == small.samples[:, 2].min()
    assert bottom.sum() >= 9


def test_mesh_object_matches_primitive():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    obj = RigidObject.from_mesh(sphere, 0.04, 1000.0)
    exact = 1000.0 * 4 / 3 * np.pi * 0.02 ** 3
    assert obj.mass == pytest.approx(exact, rel=0.02)
    assert obj.inertia[0, 0] == pytest.approx(0.4 * exact * 0.02 ** 2, rel=0.03)
    r = np.linalg.norm(obj.samples, axis=1) + obj.sample_radius
    assert r.max() == pytest.approx(0.02, rel=0.05)


def test_mesh_from_file(tmp_path):
    path = tmp_path / "cube.obj"
    trimesh.creation.box(extents=(1.0, 2.0, 0.5)).export(path)
    obj = RigidObject.from_mesh(path, 0.1, 500.0)
    np.testing.assert_allclose(obj.extents, [0.05, 0.1, 0.025], rtol=1e-6)
    assert obj.mass == pytest.approx(500.0 * 0.05 * 0.1 * 0.025, rel=1e-6)


def test_bad_sizes_are_rejected():
    with pytest.raises(ValueError, match="mm"):
        RigidObject.box(2.0, mass_kg=1.0)
    with pytest.raises(ValueError, match="exactly one"):
        RigidObject.box(0.05)
    with pytest.raises(ValueError, match="kg"):
        RigidObject.sphere(0.03, mass_kg=-1.0)
