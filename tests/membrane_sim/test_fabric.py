"""Fabric model and its TOML file."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import ConfigError
from membrane_sim.fabric import FabricModel, load_fabric


def test_default_file_has_the_papers_figures():
    f = load_fabric()
    assert f.kind == "orthotropic"
    assert f.thickness == pytest.approx(0.0004)
    assert f.areal_density == pytest.approx(0.2)
    assert f.strain_limit == pytest.approx(0.7)
    text = open(f"{__import__('control.config').config.asset_path('fabric')}"
                "/nylon_spandex_80_20.toml").read()
    assert text.count("assumed until calibrated") >= 6


def test_curves_are_tension_only_and_stiffen():
    f = load_fabric()
    e = np.linspace(-0.3, 0.7, 101)
    for curve in (f.warp, f.weft):
        t = curve.tension(e)
        assert np.all(t[e <= 0] == 0)
        assert curve.tension(0.7) == pytest.approx(curve.tension_at_limit)
        k = curve.tangent(e[e > 0])
        assert np.all(np.diff(k) > 0)  # soft at first, stiffening towards the limit
        # energy is the integral of the tension
        h = 1e-6
        np.testing.assert_allclose((curve.energy(e[e > 0] + h) - curve.energy(e[e > 0] - h))
                                   / (2 * h), curve.tension(e[e > 0]), rtol=1e-5, atol=1e-8)
    assert f.warp.tension(0.3) != f.weft.tension(0.3)  # anisotropic


def test_compressed_fabric_stores_no_energy():
    f = load_fabric()
    F = np.array([[0.8, 0.1], [0.0, 0.9], [0.0, 0.0]])  # shrunk in every direction
    assert f.energy_density(F) == 0.0


def test_isotropic_special_case():
    iso = FabricModel.isotropic_linear(100.0, poisson_ratio=0.25)
    lam, mu = iso.lame
    assert mu == pytest.approx(100.0 / 2.5)
    F = np.eye(3, 2) * 1.01
    E = 0.5 * (1.01 ** 2 - 1)
    assert iso.energy_density(F) == pytest.approx(0.5 * lam * (2 * E) ** 2 + mu * 2 * E * E)
    with pytest.raises(ValueError, match="youngs_modulus_times_thickness"):
        FabricModel(kind="isotropic")


def test_bad_toml_names_key_and_unit(tmp_path):
    good = open(f"{__import__('control.config').config.asset_path('fabric')}"
                "/nylon_spandex_80_20.toml").read()
    bad = good.replace("initial_modulus = 60.0", "initial_modulus = -3.0")
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    with pytest.raises(ConfigError, match=r"\[warp\]\.initial_modulus.*N/m"):
        load_fabric(p)
    p.write_text(good.replace("thickness = 0.0004", "thicknes = 0.0004"))
    with pytest.raises(ConfigError, match="unknown key"):
        load_fabric(p)
    p.write_text(good.replace("tension_at_limit = 250.0", "tension_at_limit = 10.0"))
    with pytest.raises(ConfigError, match=r"\[warp\]\.tension_at_limit"):
        load_fabric(p)
