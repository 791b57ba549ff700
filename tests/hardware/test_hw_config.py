"""Board map and calibration files: validated, errors name the key and the unit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from control.config import ConfigError
from hardware.config import (
    default_board_map_path, load_board_map, load_calibration, tiled_board_map,
)


def test_shipped_board_map_covers_every_actuator_once(geometry):
    bm = load_board_map(n_tips=geometry.n_tips)
    assert len(bm.boards) == 16 and bm.serial.vid == 0x239A and bm.serial.pid == 0x800B
    assert bm.serial.baud == 57600 and bm.serial.ack_timeout == 6.0
    flat = np.sort(bm.flat_index.reshape(-1))
    assert np.array_equal(flat, np.arange(geometry.n_tips * 3))
    # Each board is a 2 x 2 unit of neighbouring deltas.
    for b in bm.boards:
        cols, rows = geometry.col_row[list(b.tips)].T
        assert np.ptp(cols) == 1 and np.ptp(rows) == 1
    ext = np.random.default_rng(0).uniform(0.01, 0.09, (geometry.n_tips, 3))
    assert np.array_equal(bm.from_boards(bm.to_boards(ext)), ext)
    tiled = tiled_board_map(geometry.n_cols, geometry.n_rows)
    assert np.array_equal(tiled.flat_index, bm.flat_index) and tiled.ids == bm.ids


def _write(tmp_path, text):
    p = tmp_path / "boards.toml"
    p.write_text(text)
    return p


BASE = default_board_map_path().read_text()


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace("baud = 57600", "baud = 'fast'"),
     r"\[serial\].baud: expected an integer in bit/s"),
    (lambda t: t.replace("ack_timeout = 6.0", "ack_timeout = -1.0"),
     r"\[serial\].ack_timeout: expected a number in s \(> 0"),
    (lambda t: t.replace("tips = [0, 1, 8, 9]", "tips = [0, 1, 8, 99]"),
     r"\[board 0\].tips: expected integers 0..63 \(tip index\)"),
    (lambda t: t.replace("tips = [0, 1, 8, 9]", "tips = [0, 1, 8, 10]"),
     r"actuator 0 of tip 10 is driven by more than one motor"),
    (lambda t: t.replace("tips = [0, 1, 8, 9]", "tips = [0, 1, 8, 9]\nmotor = 3"),
     r"\[board 0\] has unknown key\(s\) motor"),
    (lambda t: t.replace("id = 835444420", "id = 0"),
     r"\[board 0\].id: expected an integer in board id \(>= 1"),
    (lambda t: t.replace("id = 773969597", "id = 835444420"), r"duplicate board id"),
    (lambda t: t.replace("tips = [0, 1, 8, 9]", "tips = [0, 1, 8, 9]\n"
                         "motors = [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2], [2, 0], "
                         "[2, 1], [2, 2], [3, 0], [3, 1], [3, 3]]"),
     r"\[board 0\].motors\[11\]\[1\]: expected integers 0..2 \(actuator index\)"),
    (lambda t: t.replace("[serial]", "[serail]"), r"unknown table\(s\) serail"),
])
def test_board_map_errors_name_key_and_unit(tmp_path, geometry, edit, message):
    text = edit(BASE)
    assert text != BASE
    with pytest.raises(ConfigError, match=message):
        load_board_map(_write(tmp_path, text), n_tips=geometry.n_tips)


def test_missing_board_leaves_actuators_undriven(tmp_path, geometry):
    text = BASE[: BASE.rindex("[[board]]")]
    with pytest.raises(ConfigError, match="driven by no board .12 actuators undriven"):
        load_board_map(_write(tmp_path, text), n_tips=geometry.n_tips)


def test_motor_mapping_override_is_honoured(tmp_path, geometry):
    swapped = ("motors = [[1, 0], [1, 1], [1, 2], [0, 0], [0, 1], [0, 2], [2, 0], [2, 1], "
               "[2, 2], [3, 2], [3, 1], [3, 0]]")
    text = BASE.replace("tips = [0, 1, 8, 9]", "tips = [0, 1, 8, 9]\n" + swapped)
    bm = load_board_map(_write(tmp_path, text), n_tips=geometry.n_tips)
    b0 = bm.boards[0].motor_targets()
    assert b0[0].tolist() == [1, 0] and b0[3].tolist() == [0, 0] and b0[9].tolist() == [9, 2]


def _calibration(**over):
    data = {"board_id": 835444420, "note": "x", "brake_at_setpoint": True,
            "motors": [{"deadband": 0.0003, "bias_fwd": 40, "bias_back": 35}] * 12}
    data.update(over)
    return data


@pytest.mark.parametrize("data,message", [
    (_calibration(motors=[{"deadband": 0.0003, "bias_fwd": 40, "bias_back": 35}] * 11),
     "motors: expected a list of 12 objects"),
    (_calibration(motors=[{"deadband": 0.5, "bias_fwd": 40, "bias_back": 35}] * 12),
     r"motors\[0\].deadband: expected a number in m"),
    (_calibration(motors=[{"deadband": 0.0003, "bias_fwd": 300, "bias_back": 35}] * 12),
     r"motors\[0\].bias_fwd: expected an integer PWM 0..255"),
    (_calibration(board_id="abc"), "board_id: expected an integer board id"),
    (_calibration(brake_at_setpoint="yes"), "brake_at_setpoint: expected true or false"),
    (_calibration(extra=1), r"unknown key\(s\) extra"),
])
def test_calibration_errors(tmp_path, data, message):
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=message):
        load_calibration(p)


def test_calibration_for_the_wrong_board_is_refused(tmp_path):
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(_calibration()))
    with pytest.raises(ConfigError, match="file is for board 835444420, expected 7"):
        load_calibration(p, board_id=7)
    cal = load_calibration(p, board_id=835444420)
    msgs = cal.messages()
    assert len(msgs) == 12
    assert [m.joint.set_config.motor_index for m in msgs] == list(range(12))
    assert msgs[0].joint.set_config.bias_fwd == 40
