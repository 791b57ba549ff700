import numpy as np
import pytest

from control.config import ConfigError
from control.kinematics import ArrayConfig, ArrayGeometry, DeltaKinematics, load_array_config
from control.workspace import sample_workspace


def test_default_config_values(array_config):
    c = array_config
    assert (c.n_cols, c.n_rows) == (8, 8)
    assert c.pitch == pytest.approx(0.0433)
    assert c.actuator_azimuths == pytest.approx((np.pi / 2, 7 * np.pi / 6, 11 * np.pi / 6))
    assert (c.base_radius, c.platform_radius, c.link_length, c.tip_height) == pytest.approx(
        (0.01235, 0.00693, 0.055, 0.024))
    assert c.stroke == pytest.approx(0.1)
    assert c.strain_limit == pytest.approx(0.7)
    assert c.eta == pytest.approx(0.9)
    assert c.span_limit == pytest.approx(0.06625, abs=5e-5)  # paper: 66.25 mm


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ("link_length = 0.055", 'link_length = "abc"', "[delta].link_length"),
        ("pitch = 0.0433", "pitch = -0.0433", "[lattice].pitch"),
        ("n_cols = 8", "n_cols = 8.5", "[lattice].n_cols"),
        ("eta = 0.9", "eta = 1.5", "[projection].eta"),
        ("stroke = 0.100", "stroke = 0.100\nstrok = 1", "strok"),
        ("max_extension = 0.0985", "max_extension = 0.003", "max_extension"),
    ],
)
def test_bad_config_names_key_and_unit(tmp_path, old, new, needle):
    from control.config import asset_path

    text = asset_path("array.toml").read_text()
    assert old in text
    path = tmp_path / "array.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_array_config(path)
    msg = str(err.value)
    assert needle in msg and "array.toml" in msg
    if "unknown" not in msg and "must" not in msg:
        assert " in " in msg  # the unit is named


def test_missing_key_and_syntax_error(tmp_path):
    from control.config import asset_path

    text = asset_path("array.toml").read_text()
    path = tmp_path / "a.toml"
    path.write_text(text.replace("tip_height = 0.024", ""))
    expected = r"\[delta\]\.tip_height: missing; expected a number in m"
    with pytest.raises(ConfigError, match=expected):
        load_array_config(path)
    path.write_text("[lattice\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_array_config(path)


@pytest.mark.parametrize("which", ["geometry", "small_geometry"])
def test_lattice_structure(request, which):
    g: ArrayGeometry = request.getfixturevalue(which)
    n = g.n_tips
    assert g.neutral_tips.shape == (n, 3)
    # Neighbours are exactly one pitch apart, 6 for interior tips.
    assert np.allclose(np.linalg.norm(g.edge_vectors, axis=-1), g.pitch)
    interior = (g.col_row[:, 0] > 0) & (g.col_row[:, 0] < g.n_cols - 1) & (
        g.col_row[:, 1] > 0) & (g.col_row[:, 1] < g.n_rows - 1)
    assert np.all(g.degree[interior] == 6)
    assert np.all(g.degree <= 6)
    # Euler's formula for a triangulated disc: V - E + F = 1.
    assert n - len(g.edges) + g.n_cells == 1
    # Each cell's three tips are mutually adjacent, counter-clockwise.
    c = g.cells
    assert np.all(g.adjacency[c[:, 0], c[:, 1]] & g.adjacency[c[:, 1], c[:, 2]]
                  & g.adjacency[c[:, 0], c[:, 2]])
    p = g.lattice_xy[c]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert np.allclose(cross, np.sqrt(3) / 2 * g.pitch**2)
    # Triangular lattice positions per the design convention.
    k = g.index(1, 1)
    assert g.lattice_xy[k] == pytest.approx([1.5 * g.pitch, np.sqrt(3) / 2 * g.pitch])


def test_lattice_counts(geometry, small_geometry):
    assert geometry.n_tips == 64 and small_geometry.n_tips == 24
    # Edge count against a direct pairwise count.
    for g in (geometry, small_geometry):
        d = np.linalg.norm(g.lattice_xy[:, None] - g.lattice_xy[None], axis=-1)
        assert len(g.edges) == int(np.sum(np.isclose(d, g.pitch)) // 2)


@pytest.mark.parametrize("which", ["geometry", "small_geometry"])
def test_rings(request, which):
    g: ArrayGeometry = request.getfixturevalue(which)
    interior2 = [k for k in range(g.n_tips)
                 if 2 <= g.col_row[k, 0] <= g.n_cols - 3 and 2 <= g.col_row[k, 1] <= g.n_rows - 3]
    interior1 = [k for k in range(g.n_tips) if g.degree[k] == 6]
    for k in interior1:
        r1 = g.ring(k, 1)
        assert len(r1) == 7 and k in r1
        assert set(r1) == {k, *g.neighbours(k)}
    for k in interior2:
        assert len(g.ring(k, 2)) == 19
    corner = g.index(0, 0)
    assert len(g.ring(corner, 1)) == 1 + g.degree[corner] < 7
    # ring(n) contains ring(n-1); every member within n * pitch.
    for k in range(g.n_tips):
        r2 = g.ring(k, 2)
        assert set(g.ring(k, 1)) <= set(r2)
        assert np.all(np.linalg.norm(g.lattice_xy[r2] - g.lattice_xy[k], axis=-1)
                      <= 2 * g.pitch + 1e-12)
    assert np.array_equal(g.ring_mask(1)[5], np.isin(np.arange(g.n_tips), g.ring(5, 1)))


@pytest.mark.parametrize("which", ["geometry", "small_geometry"])
def test_cell_primitive_targets(request, which):
    g: ArrayGeometry = request.getfixturevalue(which)
    shared = lambda a, b: len(set(g.cells[a]) & set(g.cells[b]))  # noqa: E731
    n_p0 = n_p1 = n_p2 = 0
    for c in range(g.n_cells):
        for k in range(3):
            t = g.cell_edge_neighbours[c, k]
            if t >= 0:
                n_p0 += 1
                edge = {g.cells[c, k], g.cells[c, (k + 1) % 3]}
                assert set(g.cells[t]) >= edge and shared(c, t) == 2
            t = g.cell_node_neighbours[c, k]
            if t >= 0:
                n_p1 += 1
                tip = g.cells[c, k]
                assert set(g.cells[c]) & set(g.cells[t]) == {tip}
                # Opposite across the tip: centroids mirror through it.
                assert np.allclose(g.cell_centroids[c] + g.cell_centroids[t],
                                   2 * g.lattice_xy[tip])
            for m in range(2):
                t = g.cell_deflect_neighbours[c, k, m]
                if t >= 0:
                    n_p2 += 1
                    tip = g.cells[c, k]
                    assert set(g.cells[c]) & set(g.cells[t]) == {tip}
                    assert t != g.cell_node_neighbours[c, k]
                    assert not g.cell_adjacency[c, t]
    assert n_p0 > 0 and n_p1 > 0 and n_p2 > 0
    # An interior cell has 3 edge targets.
    full = np.all(g.cell_edge_neighbours >= 0, axis=1)
    assert full.any()
    assert np.array_equal(g.cell_adjacency, g.cell_adjacency.T)


def test_cell_at(geometry):
    g = geometry
    assert np.array_equal(g.cell_at(g.cell_centroids), np.arange(g.n_cells))
    assert g.cell_at(np.array([-1.0, -1.0])) == -1


def test_ik_fk_round_trip(array_config, rng):
    kin = DeltaKinematics(array_config)
    disp = sample_workspace(array_config, 20000, rng, stroke=array_config.stroke)
    tips = kin.neutral_tip + disp
    inside = kin.in_workspace(tips)
    assert inside.mean() > 0.5
    q = kin.inverse(tips[inside])
    assert np.all(np.isfinite(q))
    assert np.all((q >= kin.q_min) & (q <= kin.q_max))
    back = kin.forward(q)
    assert np.max(np.abs(back - tips[inside])) < 1e-9
    # And from joint space: FK then IK.
    q2 = kin.inverse(kin.forward(q))
    assert np.max(np.abs(q2 - q)) < 1e-9


def test_neutral_pose(array_config, geometry):
    kin = geometry.kinematics
    assert kin.neutral_tip[:2] == pytest.approx([0, 0], abs=1e-12)
    assert kin.inverse(kin.neutral_tip) == pytest.approx([array_config.neutral_extension] * 3)
    ext = np.full((geometry.n_tips, 3), array_config.neutral_extension)
    assert np.allclose(geometry.forward(ext), geometry.neutral_tips)
    assert np.allclose(geometry.inverse(geometry.neutral_tips), ext)


def test_workspace_c3v_symmetry(array_config, rng):
    kin = DeltaKinematics(array_config)
    pts = kin.neutral_tip + rng.uniform([-0.06, -0.06, -0.08], [0.06, 0.06, 0.06], (40000, 3))
    inside = kin.in_workspace(pts)
    assert 0.1 < inside.mean() < 0.9

    def rot(p, ang):
        c, s = np.cos(ang), np.sin(ang)
        return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], -1)

    # C3 about z.
    for ang in (2 * np.pi / 3, 4 * np.pi / 3):
        assert np.array_equal(kin.in_workspace(rot(pts, ang)), inside)
    # Mirror planes through z and each actuator azimuth.
    for theta in array_config.actuator_azimuths:
        u = np.array([np.cos(theta), np.sin(theta)])
        xy = pts[:, :2]
        mirrored = 2 * (xy @ u)[:, None] * u - xy
        m = np.concatenate([mirrored, pts[:, 2:]], axis=-1)
        assert np.array_equal(kin.in_workspace(m), inside)
    # Not symmetric under a generic rotation (so the test can fail).
    assert not np.array_equal(kin.in_workspace(rot(pts, np.pi / 3)), inside)


def test_unreachable_targets_reported_and_projected(array_config):
    kin = DeltaKinematics(array_config)
    targets = kin.neutral_tip + np.array([
        [0.2, 0.0, 0.0],        # far beyond the links
        [0.0, 0.0, 0.2],        # above the stroke
        [0.0, 0.0, -0.2],       # below
        [0.01, -0.005, 0.003],  # reachable
        [np.nan, 0.0, 0.0],     # garbage
        [np.inf, 0.0, 0.0],
    ])
    inside = kin.in_workspace(targets)
    assert inside.tolist() == [False, False, False, True, False, False]
    with np.errstate(invalid="ignore"):
        q = kin.inverse(targets[:1])
    assert np.isnan(q).any()  # IK of an unreachable tip is flagged, not silently clipped
    projected, flagged = kin.project(targets)
    assert np.all(np.isfinite(projected))
    assert flagged.tolist() == [True, True, True, False, True, True]
    assert np.all(kin.in_workspace(projected))
    assert np.allclose(projected[3], targets[3])
    # The projection keeps the direction from neutral and reaches the boundary.
    d0 = projected[0] - kin.neutral_tip
    assert np.cross(d0, targets[0] - kin.neutral_tip) == pytest.approx(np.zeros(3), abs=1e-12)
    assert not kin.in_workspace(kin.neutral_tip + 1.001 * d0)
    q = kin.inverse(projected)
    assert np.all(np.isfinite(q))
    assert np.all(q >= kin.q_min - 1e-12) and np.all(q <= kin.q_max + 1e-12)


def test_replace_validates(array_config):
    with pytest.raises(ConfigError):
        array_config.replace(neutral_extension=0.5)
    assert isinstance(array_config.replace(pitch=0.05), ArrayConfig)
