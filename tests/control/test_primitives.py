"""Ring and cell primitives (paper section 5.2, Table II): tables, labelling, symmetry."""

from __future__ import annotations

import numpy as np
import pytest

from control.array import Array, ObjectStates
from control.config import ConfigError
from control.kinematics import ArrayGeometry, load_array_config
from control.projection import SpanProjection
from control.primitives import (
    CellPrimitives,
    hold_times,
    hold_until,
    load_cell_primitives,
    ring_cyclic,
    ring_parabola,
    ring_tilt,
)

GEOMETRY = ArrayGeometry.default()
PRIMS = CellPrimitives(GEOMETRY, admissible=False)  # the literal Table II
ADMISSIBLE = CellPrimitives(GEOMETRY)  # default: nearest span-admissible poses
CELLS = GEOMETRY.cells

# Paper Table II, mm, (a, c, z) per delta.
TABLE_II = {
    "P0": {"Delta_3": (-5, 0, 15), "Delta_1": (0, 15, -10), "Delta_0": (0, -15, -10),
           "Delta_2": (-10, 0, -30)},
    "P1": {"Delta_1": (-3, 10, 25), "Delta_3": (-3, -10, 25), "Delta_0": (0, 0, -20),
           "Delta_4": (-10, -10, -25), "Delta_6": (-10, 10, -25)},
    "P2": {"Delta_1": (-5, 0, 15), "Delta_3": (-10, -17.3, -10), "Delta_0": (0, 20, -10),
           "Delta_5": (10, -17.3, -20), "Delta_6": (-10, 0, -30)},
}


def _all_placements(key):
    """Every (source, slot[, variant]) index with an existing target."""
    targets = PRIMS.targets[key]
    return [tuple(int(v) for v in idx) for idx in zip(*np.nonzero(targets >= 0), strict=True)]


def test_table_in_metres_matches_paper():
    specs = load_cell_primitives()
    assert set(specs) == {"P0", "P1", "P2"}
    assert [specs[k].target for k in ("P0", "P1", "P2")] == ["edge", "node", "deflect"]
    for key, rows in TABLE_II.items():
        got = dict(zip(specs[key].labels, specs[key].offsets, strict=True))
        assert set(got) == set(rows)
        for label, mm in rows.items():
            np.testing.assert_allclose(got[label], np.array(mm) * 1e-3, atol=1e-12)


@pytest.mark.parametrize("key", ["P0", "P1", "P2"])
def test_labelling_roles_on_every_cell(key):
    """Derived labelling (module docstring): who is in the source and the target cell."""
    for index in _all_placements(key):
        p = PRIMS.get(key, *index)
        tip = dict(zip(p.labels, p.tips, strict=True))
        src, dst = set(CELLS[p.source_cell]), set(CELLS[p.target_cell])
        centre = tip["Delta_0"]
        # Every labelled delta is Delta_0 or one of its neighbours (the figure's R_1).
        for label, t in tip.items():
            assert label == "Delta_0" or GEOMETRY.adjacency[centre, t]
        if key == "P0":
            assert {tip["Delta_0"], tip["Delta_1"]} == src & dst  # the shared edge
            assert tip["Delta_3"] in src - dst and tip["Delta_2"] in dst - src
            # Delta_1 on the left of travel, Delta_0 on the right.
            rel = GEOMETRY.lattice_xy[tip["Delta_1"]] - GEOMETRY.lattice_xy[tip["Delta_0"]]
            assert rel @ p.c_hat > 0
        elif key == "P1":
            assert src & dst == {tip["Delta_0"]}
            assert {tip["Delta_1"], tip["Delta_3"]} == src - dst
            assert {tip["Delta_4"], tip["Delta_6"]} == dst - src
        else:
            assert src & dst == {tip["Delta_0"]}
            assert {tip["Delta_1"], tip["Delta_3"]} == src - dst
            assert {tip["Delta_5"], tip["Delta_6"]} == dst - src
            assert GEOMETRY.adjacency[tip["Delta_3"], tip["Delta_5"]]  # the corridor edge
            assert not GEOMETRY.adjacency[tip["Delta_1"], tip["Delta_5"]]


@pytest.mark.parametrize("key", ["P0", "P1", "P2"])
def test_offsets_are_table_in_primitive_frame(key):
    """Applied by symmetry: every placement reproduces Table II in its own frame, with
    a_hat toward the target and c_hat = z x a_hat (P2: toward Delta_0)."""
    for index in _all_placements(key):
        p = PRIMS.get(key, *index)
        step = GEOMETRY.cell_centroids[p.target_cell] - GEOMETRY.cell_centroids[p.source_cell]
        np.testing.assert_allclose(p.a_hat, step / np.linalg.norm(step), atol=1e-12)
        local = np.stack([p.offsets[:, :2] @ p.a_hat, p.offsets[:, :2] @ p.c_hat,
                          p.offsets[:, 2]], axis=-1)
        expected = np.array([TABLE_II[key][lab] for lab in p.labels]) * 1e-3
        np.testing.assert_allclose(local, expected, atol=1e-12)
        z_cross_a = np.array([-p.a_hat[1], p.a_hat[0]])
        pivot = GEOMETRY.lattice_xy[p.tips[p.labels.index("Delta_0")]]
        centroid = GEOMETRY.cell_centroids[p.source_cell]
        if key == "P2":
            assert (pivot - centroid) @ p.c_hat > 0  # c_hat toward Delta_0
            # Variant 0 is the table's own (counter-clockwise) turn, variant 1 its mirror.
            assert np.allclose(p.c_hat, z_cross_a if index[2] == 0 else -z_cross_a)
        else:
            np.testing.assert_allclose(p.c_hat, z_cross_a, atol=1e-12)


@pytest.mark.parametrize("key", ["P0", "P1", "P2"])
def test_literal_table_exceeds_span_limit_admissible_does_not(key):
    """Table II overstretches some spans; the default poses fit everywhere, stay close to
    the table, keep its structure (same tips, same frame) and keep its far rows."""
    projection = SpanProjection(GEOMETRY)
    placements = _all_placements(key)
    literal = np.stack([PRIMS.get(key, *i).targets(GEOMETRY) for i in placements])
    fitted = np.stack([ADMISSIBLE.get(key, *i).targets(GEOMETRY) for i in placements])
    assert np.all(projection(literal).rho < 1.0)
    assert np.all(GEOMETRY.spans(fitted) <= GEOMETRY.config.span_limit)
    result = projection(fitted)
    assert np.all(result.rho == 1.0) and not result.clamped.any()
    np.testing.assert_array_equal(ADMISSIBLE.tips[key], PRIMS.tips[key])
    change = np.abs(ADMISSIBLE.specs[key].offsets - PRIMS.specs[key].offsets)
    assert change.max() < 0.011  # m: within about 10 mm of Table II per component
    # The heights, which drive the descent, change by at most about 1 mm.
    assert change[:, 2].max() < 0.0012
    # Table rows that touch no overstretched span are kept exactly (e.g. the far vertex).
    far = {"P0": "Delta_2", "P1": "Delta_4", "P2": "Delta_6"}[key]
    row = ADMISSIBLE.specs[key].labels.index(far)
    np.testing.assert_allclose(ADMISSIBLE.specs[key].offsets[row],
                               PRIMS.specs[key].offsets[row], atol=1e-6)


def test_deflect_opens_corridor_radially_from_pivot():
    """Derivation check: in P2, Delta_3 and Delta_5 move 20 mm radially away from Delta_0."""
    for index in _all_placements("P2")[:20]:
        p = PRIMS.get("P2", *index)
        tip = dict(zip(p.labels, range(len(p.labels)), strict=True))
        pivot = GEOMETRY.lattice_xy[p.tips[tip["Delta_0"]]]
        for label in ("Delta_3", "Delta_5"):
            radial = GEOMETRY.lattice_xy[p.tips[tip[label]]] - pivot
            radial /= np.linalg.norm(radial)
            off = p.offsets[tip[label], :2]
            assert off @ radial == pytest.approx(0.020, abs=5e-5)
            assert abs(off[0] * radial[1] - off[1] * radial[0]) < 5e-5


def test_deflect_target_is_two_cells_round_pivot_and_mirror_reflects():
    """Independent check of the P2 mapping: C_3 is reached from C_0 by two edge steps
    round Delta_0 through the intermediate cell (Delta_0, Delta_3, Delta_5), a_hat runs
    between the centroids (distance d), and the two variants are mirror images in the
    line from Delta_0 through C_0's centroid (tips reflected, c_hat flipped)."""
    cell_of = {frozenset(int(t) for t in c): i for i, c in enumerate(CELLS)}
    d = GEOMETRY.pitch
    for src, slot, variant in _all_placements("P2"):
        p = PRIMS.get("P2", src, slot, variant)
        tip = dict(zip(p.labels, (int(t) for t in p.tips), strict=True))
        assert tip["Delta_0"] == CELLS[src][slot]  # pivot = vertex `slot` of C_0
        via = cell_of.get(frozenset((tip["Delta_0"], tip["Delta_3"], tip["Delta_5"])))
        assert via is not None  # the intermediate cell exists
        assert len(set(CELLS[via]) & set(CELLS[src])) == 2  # edge-adjacent to C_0
        assert len(set(CELLS[via]) & set(CELLS[p.target_cell])) == 2  # and to C_3
        step = GEOMETRY.cell_centroids[p.target_cell] - GEOMETRY.cell_centroids[src]
        assert np.linalg.norm(step) == pytest.approx(d, rel=1e-9)
        # Its mirror (the other variant, if it exists) reflects every row's tip.
        other = PRIMS.targets["P2"][src, slot, 1 - variant]
        if other < 0:
            continue
        q = PRIMS.get("P2", src, slot, 1 - variant)
        pivot = GEOMETRY.lattice_xy[tip["Delta_0"]]
        axis = pivot - GEOMETRY.cell_centroids[src]
        axis /= np.linalg.norm(axis)

        def reflect(x, pivot=pivot, axis=axis):
            r = x - pivot
            return pivot + 2 * (r @ axis)[..., None] * axis - r

        np.testing.assert_allclose(reflect(GEOMETRY.lattice_xy[p.tips]),
                                   GEOMETRY.lattice_xy[q.tips], atol=1e-9)
        np.testing.assert_allclose(q.c_hat, reflect(pivot + p.c_hat) - pivot, atol=1e-9)
        np.testing.assert_allclose(q.a_hat, reflect(pivot + p.a_hat) - pivot, atol=1e-9)


def test_targets_match_geometry_tables():
    np.testing.assert_array_equal(PRIMS.targets["P0"], GEOMETRY.cell_edge_neighbours)
    np.testing.assert_array_equal(PRIMS.targets["P1"], GEOMETRY.cell_node_neighbours)
    np.testing.assert_array_equal(PRIMS.targets["P2"], GEOMETRY.cell_deflect_neighbours)
    assert np.all(PRIMS.tips["P0"][PRIMS.targets["P0"] < 0] == -1)


def test_batched_displacement_matches_single():
    placements = _all_placements("P2")[::17]
    src = [p[0] for p in placements]
    slots = [p[1] for p in placements]
    variants = [p[2] for p in placements]
    batch = PRIMS.displacement("P2", src, slots, variants)
    assert batch.shape == (len(placements), GEOMETRY.n_tips, 3)
    for e, index in enumerate(placements):
        np.testing.assert_array_equal(batch[e], PRIMS.get("P2", *index).displacement(GEOMETRY))
    with pytest.raises(ValueError, match="variant"):
        PRIMS.displacement("P2", src, slots)


def test_for_transfer_and_moves():
    c = int(GEOMETRY.cell_at(GEOMETRY.lattice_xy.mean(axis=0) + 0.004))
    moves = PRIMS.moves(c)
    assert len(moves) == 12  # interior cell: 3 edge + 3 node + 6 deflect
    targets = {m[3] for m in moves}
    assert len(targets) == 12  # all different cells
    edge = int(GEOMETRY.cell_edge_neighbours[c, 1])
    p = PRIMS.for_transfer(c, edge)
    assert p.key == "P0" and p.target_cell == edge
    with pytest.raises(ValueError, match="no cell primitive"):
        PRIMS.for_transfer(c, c)
    with pytest.raises(ValueError, match="leaves the array"):
        corner = int(np.flatnonzero((GEOMETRY.cell_edge_neighbours < 0).any(axis=1))[0])
        slot = int(np.flatnonzero(GEOMETRY.cell_edge_neighbours[corner] < 0)[0])
        PRIMS.get("P0", corner, slot)


def test_other_geometry_maps():
    g = ArrayGeometry.from_config(load_array_config().replace(n_cols=4, n_rows=6, pitch=0.05))
    prims = CellPrimitives(g)
    for key in ("P0", "P1", "P2"):
        assert np.all((prims.tips[key] >= 0) == (prims.targets[key] >= 0)[..., None])


def test_bad_table_names_key_and_unit(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text('[P0]\nname = "edge"\ntarget = "edge"\n[[P0.delta]]\nlabel = "Delta_0"\n'
                   'position = [0.0, 0.0]\noffset = [0.0, 0.0]\n')
    with pytest.raises(ConfigError, match=r"offset.*m"):
        load_cell_primitives(bad)
    bad.write_text('[P0]\nname = "edge"\ntarget = "sideways"\n[[P0.delta]]\nlabel = "D"\n'
                   'position = [0.0, 0.0]\noffset = [0.0, 0.0, 0.0]\n')
    with pytest.raises(ConfigError, match="target"):
        load_cell_primitives(bad)
    bad.write_text('[P0]\nname = "edge"\ntarget = "edge"\n[[P0.delta]]\nlabel = "D"\n'
                   'position = [0.1, 0.1]\noffset = [0.0, 0.0, 0.0]\n')
    with pytest.raises(ConfigError, match="lattice tips"):
        CellPrimitives(GEOMETRY, load_cell_primitives(bad))


# --- ring primitives ------------------------------------------------------------------
def test_ring_tilt_lowers_toward_neighbour():
    centre = int(GEOMETRY.index(3, 3))
    toward = int(GEOMETRY.index(4, 3))
    field = ring_tilt(GEOMETRY, centre, toward, slope=0.2)
    w = field.displacement(GEOMETRY)[:, 2]
    ring = GEOMETRY.ring(centre, 1)
    assert w[centre] == 0.0
    assert w[toward] == pytest.approx(-0.2 * GEOMETRY.pitch)
    assert w[int(GEOMETRY.index(2, 3))] == pytest.approx(0.2 * GEOMETRY.pitch)
    assert np.argmin(w) == toward
    assert np.all(w[np.setdiff1d(np.arange(GEOMETRY.n_tips), ring)] == 0.0)
    with pytest.raises(ValueError, match="neighbour"):
        ring_tilt(GEOMETRY, centre, int(GEOMETRY.index(6, 3)), slope=0.2)
    with pytest.raises(ValueError, match="m/m"):
        ring_tilt(GEOMETRY, centre, toward, slope=-0.1)


def test_ring_parabola_collects_and_disperses():
    centre = int(GEOMETRY.index(3, 4))
    bowl = ring_parabola(GEOMETRY, centre, curvature=20.0, ring=2).displacement(GEOMETRY)[:, 2]
    ring2 = GEOMETRY.ring(centre, 2)
    assert np.argmin(bowl) == centre
    assert bowl[centre] == pytest.approx(-0.5 * 20.0 * (2 * GEOMETRY.pitch) ** 2)
    assert np.all(bowl[ring2] <= 1e-15)
    r = np.linalg.norm(GEOMETRY.lattice_xy[ring2] - GEOMETRY.lattice_xy[centre], axis=1)
    order = np.argsort(r)
    assert np.all(np.diff(bowl[ring2][order]) >= -1e-15)  # rises outward
    dome = ring_parabola(GEOMETRY, centre, curvature=-20.0, ring=2).displacement(GEOMETRY)
    np.testing.assert_allclose(dome[:, 2], -bowl)


def test_ring_cyclic_confined():
    from control import fields as F

    base = F.CyclicField(F.EllipticalStroke(0.01, 0.01), F.DirectionField(),
                         F.PhaseField.uniform(GEOMETRY), frequency=1.0)
    local = ring_cyclic(GEOMETRY, 20, base, ring=1)
    disp = local.displacement(GEOMETRY, 0.3)
    ring = GEOMETRY.ring(20, 1)
    np.testing.assert_allclose(disp[ring], base.displacement(GEOMETRY, 0.3)[ring])
    assert np.all(np.delete(disp, ring, axis=0) == 0.0)


# --- hold_until ---------------------------------------------------------------------
class _ScriptedArray(Array):
    """A fake array whose single object advances 10 mm along x per 0.1 s held."""

    def __init__(self, n_envs=2):
        self.geometry = GEOMETRY
        self._n = n_envs
        self.pos = np.zeros((n_envs, 1, 3))
        self.commanded = None
        self.time = 0.0

    @property
    def n_envs(self):
        return self._n

    def command(self, tip_targets):
        self.commanded = np.array(tip_targets)
        return np.ones(self._n)

    def wait(self, duration):
        self.time += duration
        self.pos[:, 0, 0] += 0.1 * duration * np.arange(1, self._n + 1)

    def read_tips(self):
        return self.commanded

    def read_objects(self):
        return ObjectStates(self.pos.copy(), np.zeros((self._n, 1)), np.zeros((self._n, 1), bool))


def test_hold_until_confirms_or_times_out():
    arr = _ScriptedArray()
    targets = arr.neutral_targets()
    ok, elapsed = hold_until(arr, targets, lambda o: o.position[:, 0, 0] >= 0.02,
                             timeout=1.0, poll=0.05)
    assert ok.all() and elapsed == pytest.approx(0.2)  # the slower env needs 0.2 s
    np.testing.assert_array_equal(arr.commanded, targets)
    arr = _ScriptedArray()
    ok, elapsed = hold_until(arr, targets, lambda o: o.position[:, 0, 0] >= 0.03,
                             timeout=0.2, poll=0.05)
    assert ok.tolist() == [False, True] and elapsed == pytest.approx(0.2)


def test_hold_times_gives_when_each_env_was_first_seen_done():
    arr = _ScriptedArray(n_envs=3)  # envs move 10, 20, 30 mm per 0.1 s
    times, elapsed = hold_times(arr, arr.neutral_targets(),
                                lambda o: o.position[:, 0, 0] >= 0.02, timeout=1.0, poll=0.05)
    np.testing.assert_allclose(times, [0.2, 0.1, 0.1])  # polled: 0.067 s is seen at 0.1 s
    assert elapsed == pytest.approx(0.2)
    times, _ = hold_times(_ScriptedArray(), arr.neutral_targets(),
                          lambda o: o.position[:, 0, 0] >= 0.03, timeout=0.2, poll=0.05)
    assert times[0] == np.inf and times[1] == pytest.approx(0.15)


def test_play_records_trajectory():
    from control.field_cli import play

    arr = _ScriptedArray()
    seen = []

    def field(t):
        seen.append(t)
        return np.zeros((GEOMETRY.n_tips, 3))

    traj = play(arr, field, duration=0.5, control_dt=0.1)
    assert seen == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert traj.positions.shape == (6, 2, 1, 3) and traj.rho.shape == (5, 2)
    np.testing.assert_allclose(traj.displacement[:, 0, 0], [0.05, 0.10])
    np.testing.assert_allclose(traj.speed()[:, 0], [0.1, 0.2])
    np.testing.assert_allclose(traj.heading(), 0.0)


def test_interior_cells_have_every_heading_of_every_primitive():
    inside = set(ADMISSIBLE.interior_cells().tolist())
    assert inside and len(inside) < GEOMETRY.n_cells
    for cell in range(GEOMETRY.n_cells):
        assert (len(ADMISSIBLE.moves(cell)) == 12) == (cell in inside)
