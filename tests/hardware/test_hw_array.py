"""HardwareArray on 16 emulated boards: mapping, round trips, safety, closed-loop rate."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.projection import ProjectionResult
from hardware import protocol as P
from hardware.array import HardwareArray, UnsafeCommandError
from hardware.config import load_calibration, tiled_board_map
from hardware.emulator import EmulatorBank



def short_timeouts(board_map, ack_timeout: float = 0.5):
    return board_map.with_timeouts(ack_timeout, done_timeout=2.0, poll_interval=0.01)


def no_unsafe_value_reached_a_board(bank) -> bool:
    return all(b.stats.out_of_range == 0 for b in bank.boards)


def test_connect_discovers_every_board_and_pushes_calibration(array, bank, board_map):
    assert sorted(array.links) == sorted(board_map.ids)
    for board_id, link in array.links.items():
        assert link.name == bank.devices[board_id]             # keyed by id, not port order
    spec = next(b for b in board_map.boards if b.calibration is not None)
    cal = load_calibration(spec.calibration, board_id=spec.board_id)
    emu = bank.by_id(spec.board_id)
    assert np.allclose(emu.deadband, [m.deadband for m in cal.motors])
    assert list(emu.bias_fwd) == [m.bias_fwd for m in cal.motors]
    assert list(emu.bias_back) == [m.bias_back for m in cal.motors]


def test_board_map_routes_each_actuator_to_its_motor(array, bank, board_map, geometry):
    """Known answer: a pose whose every actuator extension is distinct; each emulated
    motor's set-point must be the extension of the (tip, actuator) the map assigns it."""
    rng = np.random.default_rng(0)
    tips = geometry.neutral_tips + np.concatenate(
        [rng.uniform(-0.004, 0.004, (geometry.n_tips, 2)),
         rng.uniform(-0.01, 0.01, (geometry.n_tips, 1))], axis=1)
    assert float(array.command(tips[None])[0]) == 1.0
    ext = geometry.inverse(tips)
    for spec in board_map.boards:
        emu = bank.by_id(spec.board_id)
        for m, (slot, act) in enumerate(spec.motors):
            assert emu.targets[m] == pytest.approx(ext[spec.tips[slot], act], abs=1e-7)


def test_command_then_read_tips_round_trip(array, geometry):
    target = array.neutral_targets()
    target[0, :, 2] += 0.01 * np.sin(geometry.lattice_xy[:, 0] / 0.05)
    target[0, :, 0] += 0.003 * np.cos(geometry.lattice_xy[:, 1] / 0.05)
    array.command(target)
    array.wait_done()
    measured = array.read_tips()
    assert measured.shape == (1, geometry.n_tips, 3)
    # Within the motors' deadband (0.3 mm per actuator) through forward kinematics.
    assert np.abs(measured - target).max() < 1.5e-3
    tel = array.read_telemetry()
    assert tel["error"].shape == (geometry.n_tips, 3)
    assert np.abs(tel["error"]).max() <= 0.0003 + 1e-6


def test_trajectory_ends_at_the_last_row(array, geometry):
    neutral = array.neutral_targets()[0]
    path = np.stack([neutral + [0, 0, dz] for dz in (0.005, -0.005, 0.008)])
    rho = array.command_trajectory(path)
    assert rho.shape == (3,) and np.all(rho == 1.0)
    array.wait_done()
    assert np.abs(array.read_tips()[0, :, 2] - path[-1, :, 2]).max() < 1.5e-3


def test_projection_scales_wild_targets_and_nothing_unsafe_is_sent(array, bank, geometry):
    target = array.neutral_targets()
    target[0, ::2, 2] += 0.04                 # alternate tips 40 mm up and down:
    target[0, 1::2, 2] -= 0.04                # neighbouring spans ~91 mm > 66.25 mm
    target[0, 5] = np.nan
    rho = array.command(target)
    assert 0.0 <= rho[0] < 1.0
    sent = array.last_extensions[0]
    assert np.all((sent >= P.MIN_EXTENSION) & (sent <= P.MAX_EXTENSION))
    tips = geometry.forward(sent)
    assert geometry.spans(tips).max() <= geometry.config.span_limit + 1e-7
    assert no_unsafe_value_reached_a_board(bank)


@settings(max_examples=25, deadline=None)
@given(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.integers(0, 2**31))
def test_random_targets_stay_safe(array_factory, dx, dy, dz, seed):
    array, bank, geometry = array_factory
    rng = np.random.default_rng(seed)
    target = array.neutral_targets() + rng.normal(0, 1, (1, geometry.n_tips, 3)) * [dx, dy, dz]
    array.command(target)
    sent = array.last_extensions[0]
    assert np.all((sent >= P.MIN_EXTENSION) & (sent <= P.MAX_EXTENSION))
    assert geometry.spans(geometry.forward(sent)).max() <= geometry.config.span_limit + 1e-7
    assert no_unsafe_value_reached_a_board(bank)


@pytest.fixture(scope="module")
def array_factory(request):
    """One long-lived array for the hypothesis test (fixtures are not reset per example)."""
    from control.kinematics import ArrayGeometry
    from hardware.config import load_board_map

    geometry = ArrayGeometry.default()
    board_map = short_timeouts(load_board_map(n_tips=geometry.n_tips))
    bank = EmulatorBank(ids=board_map.ids, time_constant=0.01).start()
    array = HardwareArray.connect(geometry, board_map, paths=list(bank.devices.values()))
    yield array, bank, geometry
    array.close()
    bank.close()


def test_array_layer_refuses_poses_outside_the_connected_workspace(bank, board_map, geometry):
    """Even with a projection that lets everything through, the array refuses."""
    def identity(tips):
        return ProjectionResult(np.asarray(tips, float), np.ones(np.shape(tips)[:-2]),
                                np.zeros(np.shape(tips)[:-1], bool))

    arr = HardwareArray.connect(geometry, board_map, paths=list(bank.devices.values()),
                                projection=identity, push_calibration=False)
    try:
        before = sum(b.stats.kinds.get("joint.move", 0) for b in bank.boards)
        span = arr.neutral_targets()
        span[0, 0, 0] -= 0.03                  # tip 0 pulled 30 mm away: span 73 mm > 66 mm
        with pytest.raises(UnsafeCommandError, match="connected-workspace limit"):
            arr.command(span)
        reach = arr.neutral_targets()
        reach[0, 9, 2] += 0.2                  # beyond the stroke
        with pytest.raises(UnsafeCommandError, match="tip 9 is outside its delta's workspace"):
            arr.command(reach)
        assert sum(b.stats.kinds.get("joint.move", 0) for b in bank.boards) == before
    finally:
        arr.close()


def test_lowest_layer_refuses_even_if_the_array_layer_is_bypassed(array, bank, monkeypatch):
    def broken(tips):
        ext = np.full(tips.shape, 0.05)
        ext[..., 3, 1] = 0.1                  # 100 mm: beyond 98.5 mm
        return ext, np.ones(tips.shape[:-2])

    monkeypatch.setattr(array, "safe_extensions", broken)
    before = sum(b.stats.joint_values for b in bank.boards)
    with pytest.raises(UnsafeCommandError, match="outside 0.005..0.0985 m"):
        array.command(array.neutral_targets())
    assert no_unsafe_value_reached_a_board(bank)
    # The board holding tip 3 got nothing; the others may have been sent a valid move.
    assert sum(b.stats.joint_values for b in bank.boards) - before <= 12 * 15


def test_another_geometry_4x6(small_geometry):
    """Nothing assumes 8 x 8: a 4 x 6 array at 50 mm pitch on 6 tiled boards."""
    board_map = short_timeouts(tiled_board_map(small_geometry.n_cols, small_geometry.n_rows))
    assert len(board_map.boards) == 6
    with EmulatorBank(ids=board_map.ids) as bank:
        arr = HardwareArray.connect(small_geometry, board_map,
                                    paths=list(bank.devices.values()))
        try:
            target = arr.neutral_targets()
            target[0, :, 2] += 0.004
            arr.command(target)
            arr.wait_done()
            assert np.abs(arr.read_tips() - target).max() < 1.5e-3
        finally:
            arr.close()


def test_closed_loop_field_at_5_hz_on_16_boards(array, bank, geometry, capsys):
    """A travelling wave (control.fields when present) closed over measured tips at 5 Hz:
    the loop keeps its rate and the tips follow the commanded field."""
    from hardware.cli import wave_displacement

    disp, source = wave_displacement(geometry, height=0.01, length=0.006, wavelength=0.15,
                                     heading=0.0, frequency=0.5)
    rate, steps = 5.0, 15
    neutral = array.neutral_targets()
    lags, periods = [], []
    start = time.monotonic()
    last = start
    for i in range(steps):
        target = neutral + disp(i / rate)[None]
        assert array.command(target)[0] == pytest.approx(1.0)
        measured = array.read_tips()
        lags.append(np.abs(measured - target).max())
        deadline = start + (i + 1) / rate
        if deadline > time.monotonic():
            array.wait(deadline - time.monotonic())
        now = time.monotonic()
        periods.append(now - last)
        last = now
    achieved = steps / (time.monotonic() - start)
    with capsys.disabled():
        print(f"\nclosed loop ({source}) on {len(bank.boards)} emulated boards: "
              f"{achieved:.2f} Hz (target {rate:g} Hz), worst period {max(periods) * 1e3:.0f} ms,"
              f" max tip lag {max(lags) * 1e3:.2f} mm")
    assert achieved > 0.95 * rate
    assert max(periods) < 1.5 / rate
    assert max(lags) < 2e-3          # measured tips track the field within 2 mm at 5 Hz
    assert no_unsafe_value_reached_a_board(bank)


def test_discovery_by_vid_pid(monkeypatch, bank):
    """Ports are chosen by USB VID:PID (nothing else is opened) and keyed by whoami id."""
    from types import SimpleNamespace

    from serial.tools import list_ports

    from hardware.discovery import discover, list_board_ports

    devices = list(bank.devices.values())
    fake = [SimpleNamespace(device=d, vid=0x239A, pid=0x800B) for d in devices[:3]]
    fake += [SimpleNamespace(device="/dev/not-a-board", vid=0x1234, pid=0x800B),
             SimpleNamespace(device="/dev/no-usb", vid=None, pid=None)]
    monkeypatch.setattr(list_ports, "comports", lambda: fake)
    assert list_board_ports() == sorted(devices[:3])
    found = discover()
    try:
        assert sorted(found.links) == sorted(bank.boards[i].board_id for i in range(3))
        assert not found.errors
    finally:
        found.close()
    # A port that answers nothing is reported, not fatal.
    found = discover(["/dev/does-not-exist"])
    assert not found.links and "cannot open" in found.errors["/dev/does-not-exist"]


def test_boards_are_driven_concurrently(array, bank):
    """Each board takes 0.1 s to ACK: 16 boards in sequence would take 1.6 s, one thread
    per port takes about 0.1 s."""
    from hardware.emulator import Faults

    for emu in bank.boards:
        emu.faults = Faults(ack_delay=0.1)
    t = time.monotonic()
    array.command(array.neutral_targets())
    took = time.monotonic() - t
    assert took < 0.5, took
    for emu in bank.boards:
        emu.faults = Faults()
