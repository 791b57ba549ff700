"""The primitive tuner: compass search, table writing, and the shipped sim table."""

from __future__ import annotations

import numpy as np
import pytest

from control.config import ConfigError
from control.kinematics import ArrayGeometry
from control.primitives import (
    CellPrimitives,
    load_cell_primitives,
    primitive_table_path,
)
from control.tune_cli import pattern_search, table_toml

GEOMETRY = ArrayGeometry.default()


def test_pattern_search_finds_the_maximum_of_a_quadratic_with_batched_rounds():
    target = np.array([0.03, -0.0125, 0.005])
    calls = []

    def score(c):
        calls.append(c.shape)
        return -np.sum((c - target) ** 2, axis=1)

    res = pattern_search(score, np.zeros(3), step=0.01, min_step=0.0025)
    np.testing.assert_allclose(res.x, target, atol=0.0025 / 2 + 1e-12)
    # One call per round (plus the start), each with every +-step candidate.
    assert calls[0] == (1, 3) and all(s == (6, 3) for s in calls[1:])
    assert res.evaluations == 1 + 6 * (len(calls) - 1)
    assert res.score == pytest.approx(-np.sum((res.x - target) ** 2))


def test_pattern_search_keeps_fixed_coordinates_and_the_bound():
    target = np.array([0.1, 0.1])
    res = pattern_search(lambda c: -np.sum((c - target) ** 2, axis=1), np.zeros(2),
                         step=0.01, min_step=0.005, free=[True, False], bound=0.04)
    assert res.x[1] == 0.0
    assert res.x[0] == pytest.approx(0.04)  # stopped at the bound, not at 0.1


def test_pattern_search_stays_put_without_improvement_and_halves_to_min_step():
    res = pattern_search(lambda c: np.zeros(len(c)), np.ones(2), step=0.04, min_step=0.01)
    np.testing.assert_array_equal(res.x, np.ones(2))
    assert len(res.history) == 3  # 0.04, 0.02, 0.01, then below min_step
    assert all("no improvement" in line for line in res.history)


@pytest.mark.parametrize("kwargs", [dict(step=0.0, min_step=0.0), dict(step=0.01, min_step=0.02),
                                    dict(step=0.01, min_step=0.001, free=[False, False])])
def test_pattern_search_rejects_bad_settings(kwargs):
    with pytest.raises(ValueError):
        pattern_search(lambda c: np.zeros(len(c)), np.zeros(2), **kwargs)


def test_written_table_extends_the_paper_and_overrides_one_primitive(tmp_path):
    paper = load_cell_primitives()
    specs = dict(paper)
    rows = paper["P2"].rows
    from control.primitives import CellPrimitiveSpec, PrimitiveRow

    changed = tuple(PrimitiveRow(r.label, r.position, r.offset + [0.0, 0.0, 0.0025 * i])
                    for i, r in enumerate(rows))
    specs["P2"] = CellPrimitiveSpec("P2", "deflect", "deflect", changed)
    out = tmp_path / "tuned.toml"
    text = table_toml(specs, ["P2"], extends=str(primitive_table_path("paper")),
                      header=["test table", "", "second line"])
    out.write_text(text)
    got = load_cell_primitives(out)
    assert set(got) == {"P0", "P1", "P2"}
    for key in ("P0", "P1"):
        np.testing.assert_array_equal(got[key].offsets, paper[key].offsets)
    np.testing.assert_allclose(got["P2"].offsets, specs["P2"].offsets, atol=1e-9)
    np.testing.assert_allclose(got["P2"].positions, paper["P2"].positions, atol=1e-9)
    assert got["P2"].labels == paper["P2"].labels


def test_extends_errors_name_the_problem(tmp_path):
    loop = tmp_path / "loop.toml"
    loop.write_text('extends = "loop.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_cell_primitives(loop)
    bad = tmp_path / "bad.toml"
    bad.write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="extends"):
        load_cell_primitives(bad)
    with pytest.raises(ValueError, match="unknown primitive table"):
        load_cell_primitives(table="hardware")


def test_shipped_sim_table_changes_only_p2_heights():
    """assets/primitives_sim.toml (written by waves tune-primitive) keeps P0, P1 and the
    in-plane columns of P2 as Table II, and maps onto the lattice like it."""
    paper, sim = load_cell_primitives(table="paper"), load_cell_primitives(table="sim")
    assert set(sim) == set(paper)
    for key in ("P0", "P1"):
        np.testing.assert_array_equal(sim[key].offsets, paper[key].offsets)
    assert sim["P2"].labels == paper["P2"].labels
    np.testing.assert_allclose(sim["P2"].offsets[:, :2], paper["P2"].offsets[:, :2], atol=1e-9)
    assert not np.allclose(sim["P2"].offsets[:, 2], paper["P2"].offsets[:, 2])
    prims_sim = CellPrimitives(GEOMETRY, table="sim")
    prims_paper = CellPrimitives(GEOMETRY, table="paper")
    assert prims_sim.table == "sim"
    for key in ("P0", "P1", "P2"):
        np.testing.assert_array_equal(prims_sim.tips[key], prims_paper.tips[key])
        np.testing.assert_array_equal(prims_sim.targets[key], prims_paper.targets[key])


def test_evaluate_tables_scores_a_working_and_a_neutral_table_in_one_batch():
    """P0 as printed moves the cube (success 1, quick); an all-zero table leaves it in C_0
    (success 0, slowness 1, a miss of one edge-neighbour centroid step: d / sqrt(3) over
    2 d = 0.289)."""
    from control.tune_cli import evaluate_tables

    specs = load_cell_primitives()
    cell = int(CellPrimitives(GEOMETRY).interior_cells()[0])
    tables = np.stack([specs["P0"].offsets, np.zeros_like(specs["P0"].offsets)])
    success, miss, slowness = evaluate_tables(GEOMETRY, specs, "P0", tables, [cell],
                                              timeout=1.0, poll=0.05)
    assert success.tolist() == [1.0, 0.0]
    assert miss[0] == 0.0 and miss[1] == pytest.approx(1 / (2 * np.sqrt(3)), abs=0.03)
    assert slowness[0] < 0.8 and slowness[1] == 1.0


def test_waves_tune_primitive_writes_a_loadable_table(tmp_path, capsys):
    """A one-round search over one height: the written file loads, extends Table II and
    differs from it at most in the searched coordinate."""
    from control.cli import main as waves

    out = tmp_path / "tuned.toml"
    assert waves(["tune-primitive", "--primitive", "P2", "--rows", "Delta_3", "--cells", "1",
                  "--size", "0.015", "--friction", "0.4", "--step", "0.02", "--min-step",
                  "0.02", "--max-rounds", "1", "--timeout", "0.4", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    paper, got = load_cell_primitives(), load_cell_primitives(out)
    for key in ("P0", "P1"):
        np.testing.assert_array_equal(got[key].offsets, paper[key].offsets)
    diff = np.abs(got["P2"].offsets - paper["P2"].offsets) > 1e-9
    assert not diff[[0, 2, 3, 4]].any() and not diff[1, :2].any()
    assert "Written by `waves tune-primitive`" in out.read_text()
