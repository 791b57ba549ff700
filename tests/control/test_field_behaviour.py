"""Fields and primitives in the simulator (paper section 5): behaviour with known answers.

Each test runs the Warp simulator (``membrane_sim.sim.MembraneArraySim``) open loop on the
CPU, batching its cases as environments so the module stays within its CI budget, and
checks the outcome the paper reports: travelling waves carry a 70 mm disc along the
commanded heading, an R_1 tilt moves an object from a tip to the neighbouring node, a
parabola collects two objects, and each cell primitive moves a 15 mm cube from C_0 into
its target cell in most trials.
"""

from __future__ import annotations

import numpy as np
import pytest

from control import fields as F
from control.field_cli import build_scene, make_object, play
from control.kinematics import ArrayGeometry
from control.primitives import CellPrimitives, hold_until, ring_parabola, ring_tilt

GEOMETRY = ArrayGeometry.default()
D = GEOMETRY.pitch
CENTRE = 0.5 * (GEOMETRY.bounds[0] + GEOMETRY.bounds[1])

# Open-loop travelling wave used for the heading test (elliptical stroke along d_hat).
WAVE_STROKE = F.EllipticalStroke(per_cycle_displacement=0.012, height=0.012, duty=0.5)
WAVE_FREQUENCY = 1.5  # Hz
WAVE_DURATION = 2.5  # s


def wave_field(heading: float, *, k_offset: float = np.pi / 2) -> F.CyclicField:
    """Elliptical gait along d_hat = heading, wave vector at heading + k_offset (rad),
    at that heading's lambda_min (paper Fig. 'perpendicular translation')."""
    k_heading = heading + k_offset
    return F.CyclicField(
        WAVE_STROKE,
        F.DirectionField("uniform", direction=(np.cos(heading), np.sin(heading))),
        F.PhaseField.travelling_wave(GEOMETRY, heading=k_heading,
                                     wavelength=float(F.lambda_min(k_heading, GEOMETRY))),
        frequency=WAVE_FREQUENCY, ramp=0.3)


def test_travelling_waves_move_disc_along_heading():
    headings = np.radians([0.0, 30.0, 90.0])
    fields = [wave_field(h) for h in headings]
    disc = make_object("disc", 0.070)
    sim = build_scene(GEOMETRY, [disc], CENTRE[None], n_envs=len(headings))
    traj = play(sim, lambda t: np.stack([f.displacement(GEOMETRY, t) for f in fields]),
                duration=WAVE_DURATION)
    assert not traj.lost.any()
    travel = np.linalg.norm(traj.displacement[:, 0, :2], axis=-1)
    err = np.degrees(np.abs(np.angle(np.exp(1j * (traj.heading()[:, 0] - headings)))))
    print("travel mm", travel * 1e3, "heading error deg", err)
    assert np.all(travel > 0.015), travel  # moved, not jitter
    assert np.all(err < 15.0), err


def test_ring_tilt_moves_object_to_neighbouring_node():
    """A 30 mm block resting on tip i slides to the neighbouring node the R_1 tilt lowers.

    (A ball balanced on a dome cap stays there: the caps stay level, since a delta's
    platform is always parallel to its base; a flat block rests on the fabric as well.)
    """
    centre = int(GEOMETRY.nearest_tip(CENTRE))
    neighbours = GEOMETRY.neighbours(centre)[[0, 3]]
    fields = [ring_tilt(GEOMETRY, centre, int(n), slope=0.35).displacement(GEOMETRY)
              for n in neighbours]
    block = make_object("cube", 0.030)
    sim = build_scene(GEOMETRY, [block], GEOMETRY.lattice_xy[centre][None],
                      n_envs=len(neighbours), settle=0.3)
    traj = play(sim, lambda t: np.stack(fields), duration=1.2)
    start = traj.positions[0, :, 0, :2]
    end = traj.positions[-1, :, 0, :2]
    nearest = GEOMETRY.nearest_tip(end)
    print("ended at tips", nearest, "wanted", neighbours)
    assert np.all(GEOMETRY.nearest_tip(start) == centre)
    np.testing.assert_array_equal(nearest, neighbours)
    assert np.all(np.linalg.norm(end - GEOMETRY.lattice_xy[neighbours], axis=1) < D / 3)


def test_parabola_collects_two_objects():
    """Two 25 mm balls on opposite sides of tip i roll together into the R_1 bowl."""
    centre = int(GEOMETRY.nearest_tip(CENTRE))
    c = GEOMETRY.lattice_xy[centre]
    starts = np.array([c + [-0.63 * D, 0.18 * D], c + [0.6 * D, -0.25 * D]])
    balls = [make_object("sphere", 0.025), make_object("sphere", 0.025)]
    sim = build_scene(GEOMETRY, balls, starts, settle=0.3)
    bowl = ring_parabola(GEOMETRY, centre, curvature=20.0, ring=1).displacement(GEOMETRY)
    traj = play(sim, lambda t: bowl, duration=1.0)
    before = np.linalg.norm(traj.positions[0, 0, :, :2] - c, axis=-1)
    after = np.linalg.norm(traj.positions[-1, 0, :, :2] - c, axis=-1)
    gap_before = np.linalg.norm(np.diff(traj.positions[0, 0, :, :2], axis=0))
    gap_after = np.linalg.norm(np.diff(traj.positions[-1, 0, :, :2], axis=0))
    print("distance to centre mm", before * 1e3, "->", after * 1e3, "gap", gap_after * 1e3)
    assert np.all(after < 0.75 * before)
    assert gap_after < 0.6 * gap_before
    assert gap_after < 0.030  # together: the balls (25 mm) are touching or nearly


def _primitive_trials(prims: CellPrimitives, cells) -> list[tuple[str, int, int, int | None]]:
    trials = []
    for cell in cells:
        for key, slot, variant, _target in prims.moves(int(cell)):
            trials.append((key, int(cell), slot, variant))
    return trials


def _transfer_rates(table: str, keys=("P0", "P1", "P2")) -> dict[str, float]:
    """From one interior cell: every primitive of ``keys`` at every heading (P0 x3, P1 x3,
    P2 x6) with the primitive table ``table``, a 15 mm cube at C_0's centroid, each pose
    held until the cube is in the target cell."""
    prims = CellPrimitives(GEOMETRY, table=table)
    cell = int(GEOMETRY.cell_at(CENTRE + [0.0, 0.005]))
    trials = [t for t in _primitive_trials(prims, [cell]) if t[0] in keys]
    assert len(trials) == sum({"P0": 3, "P1": 3, "P2": 6}[k] for k in keys)
    targets = np.array([prims.get(k, c, s, v).target_cell for k, c, s, v in trials])
    disp = np.stack([prims.get(k, c, s, v).displacement(GEOMETRY) for k, c, s, v in trials])
    cube = make_object("cube", 0.015)
    sim = build_scene(GEOMETRY, [cube], GEOMETRY.cell_centroids[cell][None],
                      n_envs=len(trials), settle=0.3)
    ok, _ = hold_until(sim, sim.neutral_targets() + disp,
                       lambda o: (GEOMETRY.cell_at(o.position[:, 0, :2]) == targets)
                       & ~o.lost[:, 0], timeout=1.5, poll=0.05)
    names = np.array([k for k, _, _, _ in trials])
    rates = {key: float(ok[names == key].mean()) for key in keys}
    print(f"cell transfer success ({table} table)", rates)
    return rates


@pytest.fixture(scope="module")
def cell_transfers():
    """Paper Table II, every primitive (12 transfers from one cell)."""
    return _transfer_rates("paper")


@pytest.fixture(scope="module")
def sim_deflect():
    """The simulator's table (assets/primitives_sim.toml): its retuned P2 (6 transfers)."""
    return _transfer_rates("sim", keys=("P2",))


@pytest.mark.parametrize("key", ["P0", "P1"])
def test_cell_primitive_moves_cube_into_target_cell(cell_transfers, key):
    assert cell_transfers[key] > 0.5, cell_transfers


@pytest.mark.xfail(strict=True, reason=(
    "Table II's P2 (deflect) as printed does not reach C_3 in this simulator (the retuned P2 "
    "of assets/primitives_sim.toml does: test_retuned_deflect_moves_cube_into_target_cell). "
    "On the production d/2 mesh at the assumed friction "
    "mu = 0.4 (benchmarks/bench_cell_primitives.py: 0/60 transfers of a 15 mm cube, all 60 "
    "ending in the intermediate cell M = (Delta_0, Delta_3, Delta_5); P0, P1 30/30). "
    "Measured cause: Table II's heights (Delta_0, Delta_3 -10, Delta_5 -20 mm) make M fall "
    "toward Delta_5, not round the pivot: its unloaded slope is 0.13-0.17, 64-74 deg off the "
    "M -> C_3 direction (0.04-0.07 toward C_3), below mu, so the cube arriving from C_0 "
    "stops in M. The mapping is verified (test_primitives.py); dome caps off, tau 0.2 s, "
    "6 s holds: no change; mu 0.3: 0/60, mu 0.2: 14/60 (rest flung past C_3). The d/2 mesh "
    "under-resolves M (d/4 slope 0.19-0.21), but a finer mesh does not fix P2: at d/4 the "
    "cube no longer stops in M but crosses C_3 in under 0.1 s and runs on to Delta_6's dome "
    "cap, Delta_5 or off the array (bench --divisor 4: 7/60 at 0.1 s polls; 35/60 at 0.05 s "
    "polls; d/8 = d/4 = 4/6 on this cell). No slope along the turn exceeds mu and C_3 has no "
    "basin that captures the cube. Not the span limit either: Table II as printed, sent "
    "unprojected (spans up to 81.8 mm, fabric at 140 % strain), also gives 0/30. A larger "
    "cube feels the whole corridor: 25 mm 0/60, 40 mm 34/60 (bench --sizes)."))
def test_cell_primitive_deflect_moves_cube_into_target_cell(cell_transfers):
    assert cell_transfers["P2"] > 0.5, cell_transfers


def test_retuned_deflect_moves_cube_into_target_cell(sim_deflect):
    """P2 of the simulator's table (Table II's in-plane offsets, heights retuned by
    ``waves tune-primitive`` on other cells than this one) turns the cube into C_3."""
    assert sim_deflect["P2"] > 0.5, sim_deflect
