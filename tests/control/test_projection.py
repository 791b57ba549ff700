"""Span projection (paper section 7): property tests over random fields."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.kinematics import ArrayGeometry, load_array_config
from control.projection import ProjectionResult, SpanProjection

GEOMETRY = ArrayGeometry.default()
PROJECTION = SpanProjection(GEOMETRY)
LIMIT = GEOMETRY.config.span_limit


def _field(seed: int, scale: float, batch: int = 3) -> np.ndarray:
    """Random commanded tips: neutral + Gaussian displacements of std ``scale`` m."""
    rng = np.random.default_rng(seed)
    disp = rng.normal(0.0, scale, size=(batch, GEOMETRY.n_tips, 3))
    return GEOMETRY.neutral_tips + disp


def _spans(tips: np.ndarray) -> np.ndarray:
    return GEOMETRY.spans(tips)


def test_default_limit_is_eta_s_max():
    assert PROJECTION.span_limit == pytest.approx(0.9 * 1.7 * 0.0433)
    assert PROJECTION.span_limit == pytest.approx(0.06625, abs=1e-5)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-4, 0.08))
def test_output_spans_within_limit_and_workspace(seed, scale):
    result = PROJECTION(_field(seed, scale))
    assert isinstance(result, ProjectionResult)
    assert result.tips.shape == (3, GEOMETRY.n_tips, 3)
    assert result.rho.shape == (3,)
    assert result.clamped.shape == (3, GEOMETRY.n_tips)
    assert np.all(np.isfinite(result.tips))
    assert np.all(_spans(result.tips) <= LIMIT + 1e-12)
    assert np.all((result.rho >= 0.0) & (result.rho <= 1.0))
    local = GEOMETRY.to_delta_frame(result.tips)
    assert np.all(GEOMETRY.kinematics.in_workspace(local))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-4, 0.08))
def test_rho_is_one_exactly_when_admissible(seed, scale):
    tips = _field(seed, scale)
    result = PROJECTION(tips)
    # Admissibility of the workspace-clamped field (what the span scaling sees).
    clamped_local, _ = GEOMETRY.kinematics.project(GEOMETRY.to_delta_frame(tips))
    clamped = GEOMETRY.to_array_frame(clamped_local)
    admissible = np.all(_spans(clamped) <= LIMIT, axis=-1)
    np.testing.assert_array_equal(result.rho == 1.0, admissible)
    # Where admissible the clamped field passes through untouched.
    np.testing.assert_array_equal(result.tips[admissible], clamped[admissible])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(0.005, 0.08))
def test_rho_is_maximal(seed, scale):
    tips = _field(seed, scale)
    result = PROJECTION(tips)
    clamped_local, _ = GEOMETRY.kinematics.project(GEOMETRY.to_delta_frame(tips))
    disp = GEOMETRY.to_array_frame(clamped_local) - GEOMETRY.neutral_tips
    for b in np.flatnonzero(result.rho < 1.0):
        larger = GEOMETRY.neutral_tips + result.rho[b] * (1.0 + 1e-6) * disp[b]
        assert np.max(_spans(larger)) > LIMIT


def test_small_admissible_field_unchanged():
    disp = np.zeros((GEOMETRY.n_tips, 3))
    disp[:, 2] = 0.01 * np.sin(GEOMETRY.lattice_xy[:, 0] / 0.05)
    tips = GEOMETRY.neutral_tips + disp
    result = PROJECTION(tips)
    assert result.rho == 1.0
    assert not result.clamped.any()
    np.testing.assert_array_equal(result.tips, tips)


def test_known_answer_single_edge_pull():
    """Move one interior tip 40 mm along +x, all others at neutral: the worst span is to
    its -x neighbour, s = d + rho * 40 mm, so rho = (L - d) / 40 mm."""
    k = int(GEOMETRY.index(3, 3))
    disp = np.zeros((GEOMETRY.n_tips, 3))
    disp[k, 0] = 0.040
    rho = PROJECTION.rho_for(disp)
    expected = (LIMIT - GEOMETRY.pitch) / 0.040
    assert rho == pytest.approx(expected, rel=1e-12)


def test_uniform_translation_is_free():
    disp = np.broadcast_to([0.02, -0.01, 0.015], (GEOMETRY.n_tips, 3))
    assert PROJECTION.rho_for(disp) == 1.0


def test_non_finite_replaced_by_neutral_and_flagged():
    tips = GEOMETRY.neutral_tips.copy()
    tips[5, 1] = np.nan
    tips[9, 2] = np.inf
    result = PROJECTION(tips[None])
    assert np.all(np.isfinite(result.tips))
    np.testing.assert_allclose(result.tips[0, 5], GEOMETRY.neutral_tips[5])
    np.testing.assert_allclose(result.tips[0, 9], GEOMETRY.neutral_tips[9])
    assert result.clamped[0, 5] and result.clamped[0, 9]
    assert result.clamped.sum() == 2


def test_rho_for_refuses_non_finite_and_bad_shape():
    disp = np.zeros((GEOMETRY.n_tips, 3))
    disp[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        PROJECTION.rho_for(disp)
    with pytest.raises(ValueError, match="shape"):
        PROJECTION(np.zeros((GEOMETRY.n_tips, 2)))


def test_span_limit_below_pitch_refused():
    with pytest.raises(ValueError, match="pitch"):
        SpanProjection(GEOMETRY, span_limit=0.9 * GEOMETRY.pitch)


def test_workspace_clamp_flags_unreachable_tip():
    tips = GEOMETRY.neutral_tips.copy()
    tips[10, 2] += 1.0  # 1 m up: far outside the stroke
    result = PROJECTION(tips)
    assert result.clamped[10] and result.clamped.sum() == 1
    assert GEOMETRY.kinematics.in_workspace(GEOMETRY.to_delta_frame(result.tips)).all()


def test_other_geometry():
    cfg = load_array_config().replace(n_cols=4, n_rows=6, pitch=0.05)
    geometry = ArrayGeometry.from_config(cfg)
    projection = SpanProjection(geometry)
    rng = np.random.default_rng(0)
    tips = geometry.neutral_tips + rng.normal(0, 0.04, size=(5, geometry.n_tips, 3))
    result = projection(tips)
    assert result.tips.shape == (5, 24, 3)
    assert np.all(geometry.spans(result.tips) <= cfg.span_limit + 1e-12)
