"""The board emulator behaves like the firmware, opened as a real serial device."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
import serial

from hardware import protocol as P
from hardware.emulator import BoardEmulator, Faults, emulator_serial
from hardware.protocol import pb


@pytest.fixture
def emu():
    with BoardEmulator(index=3, time_constant=0.05, initial=0.05) as e:
        yield e


@pytest.fixture
def link(emu):
    port = serial.Serial(emu.device, 57600, timeout=0.02)
    lk = P.BoardLink(port, name=emu.device, ack_timeout=1.0)
    yield lk
    lk.close()


def raw_exchange(link: P.BoardLink, msg: pb.DeltaMessage) -> pb.DeltaMessage:
    """Send a message bypassing the host's safety gate (to test the board's own checks)."""
    link.port.write(P.encode_frame(msg.SerializeToString()))
    return link._await("ack", 1.0, "raw")


def test_opens_as_a_serial_device_and_answers_whoami(emu, link):
    assert emu.device.startswith("/dev/") and os.path.exists(emu.device)
    assert emu.board_id == P.board_id_from_serial(emulator_serial(3))
    assert link.whoami() == emu.board_id          # asked on id 0, answered with the real id


def test_move_ack_done_pose(emu, link):
    link.whoami()
    target = np.linspace(0.02, 0.09, 12)
    link.move(target)                             # ACK_OK or this raises
    assert link.done()                            # the done request waits out the move
    assert np.allclose(link.pose(), target, atol=emu.deadband[0] + 1e-6)
    tel = link.telemetry()
    assert np.allclose(tel["error"], tel["position"] - target, atol=1e-6)
    assert np.all(np.abs(tel["pwm"]) <= 255)


def test_first_order_response_known_answer():
    e = BoardEmulator(time_constant=0.1, initial=0.05)
    e._t = 0.0
    e._target = np.full(12, 0.08)
    e._advance(0.1)                               # one time constant
    assert np.allclose(e._pos, 0.08 - 0.03 * math.exp(-1.0))
    e._advance(0.3)
    assert np.allclose(e._pos, 0.08 - 0.03 * math.exp(-3.0))


def test_trajectory_runs_rows_in_order(emu, link):
    link.whoami()
    rows = np.stack([np.full(12, 0.03), np.full(12, 0.07), np.full(12, 0.04)])
    link.trajectory(rows)
    assert link.done()
    assert np.allclose(link.pose(), 0.04, atol=emu.deadband[0] + 1e-6)


def test_board_rejects_bad_commands_with_validation_fail(emu, link):
    link.whoami()
    cases = []
    m = pb.DeltaMessage(id=emu.board_id)
    m.joint.move.joint_pos.extend([0.05] * 11)               # wrong joint count
    cases.append(m)
    m = pb.DeltaMessage(id=emu.board_id)
    m.joint.move.joint_pos.extend([0.05] * 11 + [0.2])       # out of range
    cases.append(m)
    m = pb.DeltaMessage(id=emu.board_id)
    m.joint.traj.joint_pos.extend([0.05] * 12 * 21)          # 21 rows
    cases.append(m)
    m = pb.DeltaMessage(id=emu.board_id)
    m.joint.set_pwm.motor_index = 12
    cases.append(m)
    for msg in cases:
        assert raw_exchange(link, msg).ack.status == pb.ACK_VALIDATION_FAIL
    empty = pb.DeltaMessage(id=emu.board_id)
    empty.joint.SetInParent()
    assert raw_exchange(link, empty).ack.status == pb.ACK_UNKNOWN_COMMAND
    assert np.allclose(emu.targets, 0.05)                    # nothing was executed
    assert emu.stats.out_of_range == 1


def test_host_sees_nack_as_error(emu, link):
    link.whoami()
    emu.faults.nack = pb.ACK_VALIDATION_FAIL
    with pytest.raises(P.NackError, match=f"board {emu.board_id} on .*ACK_VALIDATION_FAIL"):
        link.move(np.full(12, 0.05))


def test_other_ids_are_ignored(emu, link):
    link.board_id = emu.board_id + 1
    link.reply_timeout = 0.2
    with pytest.raises(P.BoardSilentError):
        link.pose()


def test_set_config_and_stop_and_reset(emu, link):
    link.whoami()
    link.set_config(motor_index=4, deadband=0.001, bias_fwd=50, bias_back=45)
    assert emu.deadband[4] == pytest.approx(0.001) and emu.deadband[3] != pytest.approx(0.001)
    assert emu.bias_fwd[4] == 50 and emu.bias_back[4] == 45
    link.set_config(deadband=0.0004)                          # all motors
    assert np.allclose(emu.deadband, 0.0004)
    link.stop()
    assert np.allclose(emu.targets, emu.positions, atol=1e-9)
    link.move(np.full(12, 0.08))
    link.reset()
    assert np.allclose(emu.targets, emu.home)


def test_set_pwm_moves_open_loop_then_releases(emu, link):
    link.whoami()
    before = emu.positions[2]
    link.set_pwm(2, 255, 200)
    time.sleep(0.3)
    moved = emu.positions[2] - before
    assert moved == pytest.approx(0.023 * 0.2, rel=0.25)      # ~full speed for 200 ms
    assert link.done()


def test_garbage_and_drops_are_injectable(emu, link):
    link.whoami()
    emu.faults.garbage_rate = 1.0
    for _ in range(5):
        assert link.pose().shape == (12,)                     # the host resynchronises
    assert emu.stats.garbage_bytes > 0
    emu.faults = Faults(drop_rate=1.0)
    link.reply_timeout = 0.2
    with pytest.raises(P.BoardSilentError):
        link.pose()
