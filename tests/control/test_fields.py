"""Surface fields (paper section 5): modes, strokes, phase fields, lambda_min, aliasing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import fields as F
from control.kinematics import ArrayGeometry, load_array_config

GEOMETRY = ArrayGeometry.default()
D = GEOMETRY.pitch
XY = GEOMETRY.lattice_xy
CENTRE = XY.mean(axis=0)


def test_twelve_modes_with_units():
    assert len(F.MODES) == 12 and set(F.MODE_UNITS) == set(F.MODES)
    basis = F.mode_basis(GEOMETRY, centre=CENTRE)
    assert basis.shape == (12, GEOMETRY.n_tips, 3)
    # Six out-of-plane modes have v = 0, six in-plane modes have w = 0 (Table I).
    assert np.all(basis[:6, :, :2] == 0) and np.all(basis[6:, :, 2] == 0)
    # Linearly independent over the 8 x 8 lattice.
    assert np.linalg.matrix_rank(basis.reshape(12, -1)) == 12


def test_table_I_formulas_at_a_point():
    """Each mode at one tip against the paper's formula, with a rotated d_hat."""
    theta = 0.4
    d_hat = np.array([np.cos(theta), np.sin(theta)])
    n_hat = np.array([-np.sin(theta), np.cos(theta)])
    centre = np.array([0.1, 0.05])
    i = 27
    r = XY[i] - centre
    X, Y = r @ d_hat, r @ n_hat
    basis = F.mode_basis(GEOMETRY, centre=centre, direction=d_hat)[:, i]
    w = basis[:, 2]
    np.testing.assert_allclose(w[:6], [1, X, Y, (X**2 + Y**2) / 2, (X**2 - Y**2) / 2, X * Y],
                               atol=1e-15)

    def rot(vx, vy):
        return vx * d_hat + vy * n_hat

    expected_v = [rot(1, 0), rot(0, 1), rot(X, Y), rot(-Y, X), rot(X, -Y), rot(Y, X)]
    np.testing.assert_allclose(basis[6:, :2], expected_v, atol=1e-15)


def test_physical_meaning_of_modes():
    tilt = F.QuasiStaticField.from_modes(tilt_x=0.1, centre=CENTRE).displacement(GEOMETRY)
    np.testing.assert_allclose(tilt[:, 2], 0.1 * (XY[:, 0] - CENTRE[0]))
    rot = F.QuasiStaticField.from_modes(rotation=0.01, centre=CENTRE).displacement(GEOMETRY)
    r = XY - CENTRE
    # Infinitesimal rotation: v perpendicular to r, |v| = Omega |r|.
    np.testing.assert_allclose(np.sum(rot[:, :2] * r, axis=1), 0.0, atol=1e-16)
    np.testing.assert_allclose(np.linalg.norm(rot[:, :2], axis=1),
                               0.01 * np.linalg.norm(r, axis=1))
    dil = F.QuasiStaticField.from_modes(dilation=0.05, centre=CENTRE).displacement(GEOMETRY)
    np.testing.assert_allclose(dil[:, :2], 0.05 * r)
    # Parabola: bowl with minimum at the centre, curvature kappa.
    bowl = F.QuasiStaticField.from_modes(parabola=2.0, centre=XY[27]).displacement(GEOMETRY)
    assert np.argmin(bowl[:, 2]) == 27 and bowl[27, 2] == 0.0
    assert bowl[28, 2] == pytest.approx(0.5 * 2.0 * D**2)


def test_linear_combination_and_batch():
    a = F.QuasiStaticField.from_modes(heave=0.01, tilt_y=0.05, centre=CENTRE)
    b = F.QuasiStaticField.from_modes(shear=0.02, centre=CENTRE)
    np.testing.assert_allclose((a + b).displacement(GEOMETRY),
                               a.displacement(GEOMETRY) + b.displacement(GEOMETRY))
    np.testing.assert_allclose((2 * a).displacement(GEOMETRY), 2 * a.displacement(GEOMETRY))
    # Batched amplitudes, centres and directions (one per env).
    rng = np.random.default_rng(1)
    amp = rng.normal(size=(4, 12)) * 0.01
    centres = rng.uniform(0, 0.3, size=(4, 2))
    dirs = rng.normal(size=(4, 2))
    batched = F.QuasiStaticField(amp, centres, dirs).displacement(GEOMETRY)
    assert batched.shape == (4, GEOMETRY.n_tips, 3)
    for e in range(4):
        single = F.QuasiStaticField(amp[e], centres[e], dirs[e]).displacement(GEOMETRY)
        np.testing.assert_allclose(batched[e], single, atol=1e-15)
    with pytest.raises(ValueError, match="different centres"):
        _ = a + F.QuasiStaticField.from_modes(heave=0.01)


def test_local_field_confined_to_tips():
    ring = GEOMETRY.ring(27, 1)
    f = F.QuasiStaticField.from_modes(heave=0.01, tips=ring).displacement(GEOMETRY)
    assert np.all(f[ring, 2] == 0.01)
    outside = np.setdiff1d(np.arange(GEOMETRY.n_tips), ring)
    assert np.all(f[outside] == 0.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown mode"):
        F.QuasiStaticField.from_modes(twist=1.0)
    with pytest.raises(ValueError, match="non-zero"):
        F.QuasiStaticField.from_modes(heave=0.01, direction=(0, 0))
    with pytest.raises(ValueError, match="12"):
        F.QuasiStaticField(np.zeros(11))
    with pytest.raises(ValueError, match="tip indices"):
        F.QuasiStaticField.from_modes(heave=0.01, tips=[999]).displacement(GEOMETRY)


# --- strokes ---------------------------------------------------------------------
@pytest.mark.parametrize("stroke", [
    F.EllipticalStroke(0.01, 0.006, duty=0.5),
    F.EllipticalStroke(0.01, 0.006, duty=0.3),
    F.FourPhaseStroke(0.012, 0.008, duty=0.4),
])
def test_strokes_closed_and_sized(stroke):
    psi = np.linspace(0, 2 * np.pi, 20001)
    s = stroke(psi)
    np.testing.assert_allclose(s[0], s[-1], atol=1e-12)  # returns to start
    np.testing.assert_allclose(stroke(psi + 2 * np.pi), s, atol=1e-12)  # periodic
    assert s[:, 0].max() - s[:, 0].min() == pytest.approx(stroke.per_cycle_displacement, 1e-6)
    assert s[:, 2].max() - s[:, 2].min() == pytest.approx(stroke.height, rel=1e-6)
    # Continuous (no jumps bigger than the sampling step allows).
    assert np.max(np.linalg.norm(np.diff(s, axis=0), axis=1)) < 1e-5
    # Forward (+a) while up: the loaded part carries an object along +d_hat, and the
    # fraction of the cycle moving forward at the top is the duty ratio.
    da = np.diff(s[:, 0])
    up = s[:-1, 2] > 0.25 * stroke.height * 0.5
    assert np.all(da[up & (np.abs(da) > 1e-12)] > 0)
    forward = np.mean((da > 1e-12) & (s[:-1, 2] >= 0))
    assert forward == pytest.approx(stroke.duty, abs=0.01)


def test_stroke_validation():
    with pytest.raises(ValueError, match="duty"):
        F.EllipticalStroke(0.01, 0.01, duty=1.0)
    with pytest.raises(ValueError, match="m"):
        F.FourPhaseStroke(-0.01, 0.01)
    with pytest.raises(ValueError, match="transition"):
        F.FourPhaseStroke(0.01, 0.01, duty=0.6, transition=0.25)


# --- direction fields --------------------------------------------------------------
def test_direction_fields():
    c = XY[27]
    r = XY - c
    uni = F.DirectionField("uniform", direction=(0, 2))(GEOMETRY)
    np.testing.assert_allclose(uni, np.broadcast_to([0, 1], uni.shape))
    rad = F.DirectionField("radial", centre=c)(GEOMETRY)
    np.testing.assert_allclose(rad[27], 0.0)
    others = np.arange(GEOMETRY.n_tips) != 27
    np.testing.assert_allclose(rad[others], r[others] / np.linalg.norm(r[others], axis=1)[:, None])
    tan = F.DirectionField("tangential", centre=c)(GEOMETRY)
    np.testing.assert_allclose(np.sum(tan * r, axis=1), 0.0, atol=1e-15)
    assert np.all(r[others, 0] * tan[others, 1] - r[others, 1] * tan[others, 0] > 0)  # ccw
    inward = F.DirectionField("radial", centre=c, sense=-1)(GEOMETRY)
    np.testing.assert_allclose(inward, -rad)
    shear = F.DirectionField("shear", centre=c)(GEOMETRY)
    np.testing.assert_allclose(np.linalg.norm(shear[others], axis=1), 1.0)
    with pytest.raises(ValueError, match="unknown direction"):
        F.DirectionField("spiral")


# --- lambda_min and aliasing -------------------------------------------------------
def test_lambda_min_matches_paper_equation():
    theta = np.linspace(-np.pi, np.pi, 721)
    lm = F.lambda_min(theta, GEOMETRY)
    # Paper eq. (lambda_min) with the hexagon rotated by pi/6 (this frame: rows along x).
    i = np.arange(3)
    paper = np.sqrt(3) * D * np.max(np.abs(np.cos(theta[:, None] - np.pi / 6 - i * np.pi / 3)),
                                    axis=1)
    np.testing.assert_allclose(lm, paper, rtol=1e-12)
    assert lm.min() == pytest.approx(1.5 * D) and lm.max() == pytest.approx(np.sqrt(3) * D)
    assert F.lambda_min(0.0, GEOMETRY) == pytest.approx(1.5 * D)  # along a row
    assert F.lambda_min(np.pi / 2, GEOMETRY) == pytest.approx(np.sqrt(3) * D)
    # The paper's frame is this one rotated by 90 deg (its x axis across the rows).
    paper_frame = np.sqrt(3) * D * np.max(np.abs(np.cos(theta[:, None] - i * np.pi / 3)), axis=1)
    np.testing.assert_allclose(F.lambda_min(theta + np.pi / 2, GEOMETRY), paper_frame,
                               rtol=1e-12)


def test_boundary_wave_puts_neighbours_in_antiphase():
    """At lambda_min perpendicular to a row, adjacent rows are exactly in antiphase."""
    k = F.wave_vector(np.pi / 2, F.lambda_min(np.pi / 2, GEOMETRY))
    F.check_wave_vector(k, GEOMETRY)  # on the boundary: accepted
    adv = GEOMETRY.edge_vectors[:, :2] @ k
    assert np.all(np.isclose(np.abs(adv), np.pi) | np.isclose(adv, 0.0, atol=1e-12))


def test_aliasing_refused_and_folded():
    k = F.wave_vector(0.0, 0.9 * F.lambda_min(0.0, GEOMETRY))
    with pytest.raises(F.AliasingError, match="lambda_min"):
        F.check_wave_vector(k, GEOMETRY)
    with pytest.raises(F.AliasingError):
        F.PhaseField.travelling_wave(GEOMETRY, heading=0.0, wavelength=0.05)
    folded = F.check_wave_vector(k, GEOMETRY, fold=True)
    assert np.linalg.norm(folded) < np.linalg.norm(k)
    F.check_wave_vector(folded, GEOMETRY)  # inside now
    # Same phase at every tip (mod 2 pi): the alias is what the lattice renders.
    np.testing.assert_allclose(np.exp(1j * XY @ folded), np.exp(1j * XY @ k), atol=1e-9)
    # A reciprocal-lattice vector moves every tip in unison: it folds to k = 0.
    for g in F.reciprocal_vectors(GEOMETRY):
        np.testing.assert_allclose(F.fold_wave_vector(g, GEOMETRY), 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(theta=st.floats(-np.pi, np.pi), scale=st.floats(0.3, 3.0))
def test_fold_always_lands_inside(theta, scale):
    k = F.wave_vector(theta, scale * F.lambda_min(theta, GEOMETRY))
    folded = F.check_wave_vector(k, GEOMETRY, fold=True)
    F.check_wave_vector(folded, GEOMETRY)
    np.testing.assert_allclose(np.exp(1j * XY @ folded), np.exp(1j * XY @ k), atol=1e-8)


def test_lambda_min_other_lattice():
    cfg = load_array_config().replace(n_cols=4, n_rows=6, pitch=0.05)
    g = ArrayGeometry.from_config(cfg)
    assert F.lambda_min(0.0, g) == pytest.approx(0.075)
    assert F.lambda_min(np.pi / 2, g) == pytest.approx(np.sqrt(3) * 0.05)


# --- phase and cyclic fields --------------------------------------------------------
def test_travelling_wave_phase_and_gait():
    lam, theta = 0.08, np.radians(30)
    wave = F.PhaseField.travelling_wave(GEOMETRY, heading=theta, wavelength=lam)
    k = F.wave_vector(theta, lam)
    np.testing.assert_allclose(np.exp(1j * wave.values), np.exp(1j * XY @ k), atol=1e-12)
    assert np.all((wave.values >= 0) & (wave.values < 2 * np.pi))
    gait = F.PhaseField.n_phase_gait(GEOMETRY, n_phases=3, heading=0.0, wavelength=3 * D)
    assert len(np.unique(np.round(gait.values, 9))) == 3
    # Along a row the advance is 2 pi/3, to the next row pi/3: exact for 6 phases, not 3.
    assert F.PhaseField.is_exact_gait(GEOMETRY, n_phases=6, heading=0.0, wavelength=3 * D)
    assert not F.PhaseField.is_exact_gait(GEOMETRY, n_phases=3, heading=0.0, wavelength=3 * D)
    exact = F.PhaseField.n_phase_gait(GEOMETRY, n_phases=6, heading=0.0, wavelength=3 * D)
    continuous = F.PhaseField.travelling_wave(GEOMETRY, heading=0.0, wavelength=3 * D)
    np.testing.assert_allclose(np.exp(1j * exact.values), np.exp(1j * continuous.values),
                               atol=1e-9)


def test_cyclic_field_executes_sigma_of_omega_t_plus_phi():
    stroke = F.EllipticalStroke(0.01, 0.008)
    d_hat = np.array([0.0, 1.0])
    phase = F.PhaseField.travelling_wave(GEOMETRY, heading=np.pi / 2, wavelength=0.075)
    field = F.CyclicField(stroke, F.DirectionField("uniform", direction=d_hat), phase,
                          frequency=2.0)
    t = np.array([0.0, 0.13, 0.4])
    disp = field.displacement(GEOMETRY, t)
    assert disp.shape == (3, GEOMETRY.n_tips, 3)
    local = stroke(field.omega * t[:, None] + phase.values)
    np.testing.assert_allclose(disp[..., :2], local[..., 0:1] * d_hat, atol=1e-15)
    np.testing.assert_allclose(disp[..., 2], local[..., 2])
    # Periodic in time; crests travel along -k_hat (module docstring sign convention).
    np.testing.assert_allclose(field.displacement(GEOMETRY, 0.13 + field.period), disp[1],
                               atol=1e-12)
    # What tip p shows at t + dt, the point p + (omega dt / |k|) k_hat showed at t: the
    # pattern moves along -k_hat.
    dt = 0.01
    k = F.wave_vector(np.pi / 2, 0.075)
    shift = field.omega * dt / np.linalg.norm(k) * k / np.linalg.norm(k)
    ahead = F.CyclicField(stroke, field.directions, F.PhaseField((XY + shift) @ k), 2.0)
    np.testing.assert_allclose(field.displacement(GEOMETRY, dt), ahead.displacement(GEOMETRY, 0.0),
                               atol=1e-12)
    assert not np.allclose(field.displacement(GEOMETRY, dt), disp[0])


def test_cyclic_field_local_and_ramp():
    stroke = F.FourPhaseStroke(0.01, 0.01)
    ring = GEOMETRY.ring(27, 2)
    field = F.CyclicField(stroke, F.DirectionField("tangential", centre=XY[27]),
                          F.PhaseField.uniform(GEOMETRY), frequency=1.0, tips=ring, ramp=0.5)
    disp = field.displacement(GEOMETRY, np.array([0.0, 0.25, 1.0]))
    outside = np.setdiff1d(np.arange(GEOMETRY.n_tips), ring)
    assert np.all(disp[:, outside] == 0.0)
    assert np.all(disp[0] == 0.0)  # ramp starts from neutral
    full = F.CyclicField(stroke, field.directions, field.phase, 1.0, tips=ring)
    np.testing.assert_allclose(disp[1], 0.5 * full.displacement(GEOMETRY, 0.25))
    with pytest.raises(ValueError, match="Hz"):
        F.CyclicField(stroke, field.directions, field.phase, frequency=0.0)


# --- `waves field` option handling (no simulator needed) --------------------------------
@pytest.mark.parametrize("mode", ["heave", "rotation", "shear_xy", "wave", "gait", "ring-tilt",
                                  "ring-parabola", "P0", "P1", "P2"])
def test_field_cli_builds_every_kind(mode):
    import argparse

    from control import field_cli

    parser = argparse.ArgumentParser()
    field_cli.add_arguments(parser)
    args = parser.parse_args(["--mode", mode, "--heading", "30"])
    args.centre = list(CENTRE + 0.003)
    displacement_at, text = field_cli.build_field(args, GEOMETRY)
    disp = displacement_at(0.7)
    assert disp.shape == (GEOMETRY.n_tips, 3) and np.all(np.isfinite(disp))
    assert np.abs(disp).max() > 0 and text


def test_field_cli_wave_defaults_to_lambda_min_and_refuses_aliasing():
    import argparse

    from control import field_cli

    parser = argparse.ArgumentParser()
    field_cli.add_arguments(parser)
    args = parser.parse_args(["--mode", "wave", "--heading", "90"])
    args.centre = list(CENTRE)
    _, text = field_cli.build_field(args, GEOMETRY)
    assert f"{np.sqrt(3) * D * 1e3:.1f} mm" in text
    args = parser.parse_args(["--mode", "wave", "--wavelength", "0.05"])
    args.centre = list(CENTRE)
    with pytest.raises(F.AliasingError):
        field_cli.build_field(args, GEOMETRY)
