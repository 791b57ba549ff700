import json
import subprocess
import sys

import numpy as np
import pytest

from control.kinematics import DeltaKinematics
from control.workspace import (
    PAPER_FIGURES,
    autocorrelation,
    monte_carlo,
    neighbour_strain_slice,
    sample_workspace,
    span_statistics,
    voxelise,
)


def test_autocorrelation_matches_brute_force(rng):
    occ = rng.random((5, 6, 4)) < 0.5
    corr = autocorrelation(occ)
    assert corr.shape == (9, 11, 7)
    pts = np.argwhere(occ)
    brute = np.zeros_like(corr)
    for p in pts:
        for q in pts:
            d = q - p + np.array(occ.shape) - 1
            brute[tuple(d)] += 1
    assert np.array_equal(corr, brute)


@pytest.fixture(scope="module")
def coarse(array_config):
    ws = voxelise(array_config, resolution=2e-3)
    return ws, span_statistics(ws, array_config.pitch)


def test_voxelisation_matches_kinematics(array_config, coarse):
    ws, _ = coarse
    kin = DeltaKinematics(array_config, limits=(0.0, array_config.stroke))
    centres = ws.centres()
    # Voxel centres are in the workspace (up to round-off on its boundary).
    inside = kin.in_workspace(centres, tol=-1e-12)
    assert inside.mean() > 0.999
    # Volume converges with resolution to the continuous volume (column integral).
    fine = voxelise(array_config, resolution=1e-3)
    vol_coarse = ws.n_voxels * ws.resolution**3
    vol_fine = fine.n_voxels * fine.resolution**3
    assert vol_coarse == pytest.approx(vol_fine, rel=0.01)


def test_span_statistics_consistency(array_config, coarse):
    ws, s = coarse
    assert s.pose_pairs == float(ws.n_voxels) ** 2
    assert s.band_fraction.sum() == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.diff(s.curve_fraction) >= -1e-12)
    assert s.curve_fraction[-1] <= 1.0 + 1e-12
    i = int(np.argmin(np.abs(s.curve_eps - 0.7)))
    assert s.curve_fraction[i] == pytest.approx(s.admissible_fraction, abs=2e-3)
    # Closed form for tips at their lattice positions: dz = d sqrt((1+eps)^2 - 1).
    assert s.max_height_diff_exact_m == pytest.approx(0.0433 * np.sqrt(1.7**2 - 1))
    assert s.max_height_diff_exact_m - ws.resolution <= s.max_height_diff_m
    assert s.max_height_diff_m <= s.max_height_diff_exact_m
    assert s.max_gradient_rad == pytest.approx(0.94, abs=0.005)


def test_all_six_neighbours_share_one_distribution(array_config, coarse):
    ws, s = coarse
    for k in range(6):
        sk = span_statistics(ws, array_config.pitch, direction_rad=k * np.pi / 3)
        assert sk.admissible_fraction == pytest.approx(s.admissible_fraction, abs=5e-3)


def test_admissible_fraction_limits(array_config, coarse):
    ws, _ = coarse
    assert span_statistics(ws, array_config.pitch, eps_max=10.0).admissible_fraction == 1.0
    # eps <= 0 keeps exactly the pairs that compress the span: the negative bands.
    s0 = span_statistics(ws, array_config.pitch, eps_max=0.0)
    negative = s0.band_fraction[s0.band_edges[1:] <= 1e-12].sum()
    # (pairs at exactly zero strain sit in the [0, 10 %) band but are admissible)
    assert s0.admissible_fraction == pytest.approx(negative, abs=1e-4)
    assert 0.05 < s0.admissible_fraction < 0.5
    assert span_statistics(ws, array_config.pitch, eps_max=-0.95).admissible_fraction < 1e-3


def test_paper_figures_reproduced_by_96mm_stroke(array_config):
    """The README's explanation: an effective 96 mm stroke gives the paper's figures."""
    ws = voxelise(array_config, resolution=1e-3, stroke=0.096)
    s = span_statistics(ws, array_config.pitch)
    assert s.pose_pairs == pytest.approx(PAPER_FIGURES["pose_pairs"], rel=0.02)
    assert s.admissible_fraction == pytest.approx(PAPER_FIGURES["admissible_fraction"], abs=0.002)
    # The literal 100 mm stroke does not.
    s100 = span_statistics(voxelise(array_config, resolution=1e-3), array_config.pitch)
    assert abs(s100.admissible_fraction - 0.544) > 0.005


def test_sampling_is_uniform_over_workspace(array_config, rng):
    kin = DeltaKinematics(array_config, limits=(0.0, array_config.stroke))
    x = sample_workspace(array_config, 200000, rng)
    assert np.all(kin.in_workspace(kin.neutral_tip + x, tol=-1e-12))
    ws = voxelise(array_config, resolution=1e-3)
    mean_vox = ws.centres().mean(axis=0) - ws.neutral
    assert x.mean(axis=0) == pytest.approx(mean_vox, abs=4e-4)


def test_monte_carlo_seeded_and_bounded(array_config):
    a = monte_carlo(array_config, samples=40000, seed=3)
    b = monte_carlo(array_config, samples=40000, seed=3)
    assert a.admissible_fraction == b.admissible_fraction
    assert 0.0 < a.admissible_fraction < a.pair_fraction
    # Spans sharing a delta are positively correlated: more admissible than independent.
    assert a.admissible_fraction > a.independent_prediction + 3 * a.standard_error
    assert monte_carlo(array_config, samples=2000, eps_max=50.0).admissible_fraction == 1.0
    with pytest.raises(ValueError):
        monte_carlo(array_config, samples=0)


def test_strain_slice(array_config):
    x, y, strain = neighbour_strain_slice(array_config, resolution=2e-3)
    i0 = int(np.argmin(np.abs(x)))
    assert strain[i0, i0] == pytest.approx(0.0, abs=0.05)
    assert np.nanmax(strain) > 0.7


def test_cli_json(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "control.cli", "workspace", "--json", "--samples", "20000",
         "--resolution", "0.002", "--out", str(tmp_path)],
        capture_output=True, text=True, check=True,
    )
    data = json.loads(out.stdout)
    for key in ("voxels", "pose_pairs", "admissible_fraction", "max_height_diff_m",
                "max_gradient_rad", "mc_admissible_fraction", "mc_independent_prediction",
                "mc_standard_error"):
        assert key in data
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "admissible_fraction.png", "strain_histogram.png", "strain_workspace_slice.png"]


def test_cli_rejects_bad_input():
    out = subprocess.run([sys.executable, "-m", "control.cli", "workspace", "--resolution", "-1",
                          "--no-figures"], capture_output=True, text=True)
    assert out.returncode == 2 and "resolution" in out.stderr
