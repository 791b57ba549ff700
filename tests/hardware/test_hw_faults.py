"""Every injected fault ends in the documented safe state, with nothing out of range sent.

Documented safe state: ``HardwareFault`` whose message names the failing board; every
board was sent StopCommand (all healthy boards acknowledged it and hold their position);
the array refuses further commands until ``clear_fault()``; no emulated board ever
received a joint value outside 0.005..0.0985 m. Garbage bytes on the line are not a
fault: the reader resynchronises and the command goes through.
"""

from __future__ import annotations

import numpy as np
import pytest

from control.cli import main as waves
from hardware.array import HardwareFault
from hardware.emulator import Faults

OUTCOMES: list[str] = []
VICTIM = 5          # index of the board that misbehaves


def _wave_target(array, geometry, amplitude=0.006):
    t = array.neutral_targets()
    t[0, :, 2] += amplitude * np.sin(geometry.lattice_xy[:, 0] / 0.04)
    return t


FAULTS = {
    "dropped frames": (Faults(drop_rate=1.0), "no ack to joint.move"),
    "corrupted CRC": (Faults(corrupt_rate=1.0), "failed their CRC"),
    "delayed ACK": (Faults(ack_delay=1.0), "no ack to joint.move within 0.5 s"),
    "NACK": (Faults(nack=1), "ACK_VALIDATION_FAIL"),
}


def _check_safe_state(array, bank, victim, exc, geometry):
    assert exc.board_id == victim.board_id
    assert f"board {victim.board_id}" in str(exc)
    assert "StopCommand" in str(exc)
    for emu in bank.boards:
        assert emu.stats.out_of_range == 0
        if emu is victim:
            continue
        assert emu.stats.kinds.get("joint.stop", 0) >= 1, emu.board_id
        assert np.allclose(emu.targets, emu.positions, atol=1e-9)      # holding
        assert emu.board_id not in exc.stop_failures
    with pytest.raises(HardwareFault, match="holding after a fault"):
        array.command(array.neutral_targets())


@pytest.mark.parametrize("name", list(FAULTS))
def test_injected_fault_ends_safe(name, array, bank, geometry, capsys):
    faults, expected = FAULTS[name]
    victim = bank.boards[VICTIM]
    array.command(_wave_target(array, geometry))          # a healthy step first
    array.wait_done()
    victim.faults = faults
    with pytest.raises(HardwareFault, match=expected) as info:
        array.command(_wave_target(array, geometry, -0.006))
    _check_safe_state(array, bank, victim, info.value, geometry)
    n = len(bank.boards)
    OUTCOMES.append(f"{name:<16} -> HardwareFault naming board {victim.board_id}; "
                    f"{n - len(info.value.stop_failures)}/{n} boards acknowledged StopCommand "
                    f"and hold; unacknowledged: {sorted(info.value.stop_failures)}")
    # Once fixed, the array can be used again.
    victim.faults = Faults()
    array.clear_fault()
    array.command(array.neutral_targets())
    array.wait_done()
    assert np.abs(array.read_tips() - array.neutral_targets()).max() < 1.5e-3


def test_board_goes_silent_mid_run(array, bank, geometry):
    victim = bank.boards[VICTIM]
    victim.faults = Faults(silent_after=victim.stats.frames + 6)
    with pytest.raises(HardwareFault) as info:
        for i in range(20):
            array.command(_wave_target(array, geometry, 0.004 * (-1) ** i))
            array.read_tips()
    assert i >= 1                                         # it failed mid-run, not at once
    assert "no " in str(info.value) and "within 0.5 s" in str(info.value)
    _check_safe_state(array, bank, victim, info.value, geometry)
    assert victim.board_id in info.value.stop_failures    # a silent board cannot ack the stop
    OUTCOMES.append(f"{'silent mid-run':<16} -> HardwareFault naming board "
                    f"{victim.board_id} after {i} good steps; others stopped+holding")


def test_garbage_on_the_line_is_tolerated(array, bank, geometry):
    for emu in bank.boards:
        emu.faults = Faults(garbage_rate=1.0, garbage_max=200, seed=emu.board_id)
    for i in range(4):
        target = _wave_target(array, geometry, 0.005 * (-1) ** i)
        array.command(target)
        array.wait_done()
        assert np.abs(array.read_tips() - target).max() < 1.5e-3
    assert array.fault is None
    assert all(emu.stats.garbage_bytes > 0 for emu in bank.boards)
    assert all(emu.stats.out_of_range == 0 for emu in bank.boards)
    OUTCOMES.append(f"{'garbage bytes':<16} -> tolerated: reader resynchronised, "
                    f"{sum(e.stats.garbage_bytes for e in bank.boards)} junk bytes, no fault")


def test_silent_board_during_done_polling(array, bank, geometry):
    victim = bank.boards[2]
    array.command(_wave_target(array, geometry))
    victim.faults = Faults(silent_after=0)
    array.done_timeout = 0.5
    with pytest.raises(HardwareFault, match=f"board {victim.board_id}.*done request"):
        array.wait_done()
    _check_safe_state(array, bank, victim, array.fault, geometry)


def test_waves_hardware_stop_works_from_any_state(array, bank, geometry, capsys):
    """After a fault, mid-move, with one board silent: `waves hardware stop` stops every
    board that can hear it and says which one could not."""
    victim = bank.boards[VICTIM]
    victim.faults = Faults(nack=1)
    with pytest.raises(HardwareFault):
        array.command(_wave_target(array, geometry))
    ports = ",".join(bank.devices.values())
    before = {e.board_id: e.stats.kinds.get("joint.stop", 0) for e in bank.boards}
    victim.faults = Faults(silent_after=0)
    capsys.readouterr()
    rc = waves(["hardware", "--ports", ports, "--ack-timeout", "0.5", "stop"])
    out = capsys.readouterr().out
    assert rc == 1                                        # one board did not answer
    assert out.count("stopped (board") == len(bank.boards) - 1
    assert f"FAILED: board (id unknown) on {victim.device}" in out
    for emu in bank.boards:
        if emu is not victim:
            assert emu.stats.kinds.get("joint.stop", 0) == before[emu.board_id] + 1
    # And from a healthy idle state: everyone answers.
    victim.faults = Faults()
    rc = waves(["hardware", "--ports", ports, "--ack-timeout", "0.5", "stop"])
    assert rc == 0
    assert capsys.readouterr().out.count("stopped (board") == len(bank.boards)


def test_zz_print_fault_outcomes(capsys):
    with capsys.disabled():
        print("\nFAULT OUTCOMES (16 emulated boards, ACK timeout 0.5 s):")
        for line in OUTCOMES:
            print("  " + line)
    assert len(OUTCOMES) >= 5


def test_unplugged_board_is_a_fault(array, bank, geometry):
    """The device disappears (emulator closed: the pty's other end is gone)."""
    victim = bank.boards[VICTIM]
    victim.close()
    with pytest.raises(HardwareFault, match=f"board {victim.board_id}") as info:
        array.command(_wave_target(array, geometry))
        array.read_tips()
    _check_safe_state(array, bank, victim, info.value, geometry)
