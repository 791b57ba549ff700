"""Hardware configuration: serial settings, the board map and per-board calibration.

``assets/hardware/boards.toml`` (beside ``assets/array.toml``) says which board drives
which actuators; nothing about it is code. Layout::

    [serial]
    vid = 0x239A            # USB vendor id (Adafruit)
    pid = 0x800B            # USB product id (Feather M0)
    baud = 57600            # bit/s
    ack_timeout = 6.0       # s
    ...
    [[board]]
    id = 835444420          # the board's id (``waves hardware discover`` prints them)
    tips = [0, 1, 8, 9]     # the 4 deltas of this 2x2 unit, as tip indices k = row*n_cols + col
    motors = [[0, 0], [0, 1], ...]   # optional, 12 x [slot in tips, actuator 0..2];
                                     # default motor m -> (m // 3, m % 3)
    port = "/dev/ttyACM3"   # optional: pin a port instead of discovering it
    calibration = "calibration_835444420.json"   # optional, relative to this file

``BoardMap`` validates it against an ``ArrayGeometry`` (every actuator of every delta
driven by exactly one motor) and turns it into index arrays, so the array's extensions
``(n_tips, 3)`` become per-board 12-vectors and back without Python loops.

Calibration files (JSON, one per board)::

    {"board_id": int, "note": str, "brake_at_setpoint": bool,
     "motors": [12 x {"deadband": m, "bias_fwd": pwm 0..255, "bias_back": pwm 0..255}]}

are validated by ``load_calibration`` and pushed with one SetConfigCommand per motor.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.config import ConfigError, Field, asset_path, load_toml, read_section
from hardware.protocol import DEFAULT_ACK_TIMEOUT, N_MOTORS

__all__ = ["SerialSettings", "BoardSpec", "BoardMap", "Calibration", "MotorCalibration",
           "load_board_map", "load_calibration", "default_board_map_path",
           "tiled_board_map"]

_SERIAL = [
    Field("vid", "int", "USB vendor id", low=0, high=0xFFFF, default=0x239A, required=False),
    Field("pid", "int", "USB product id", low=0, high=0xFFFF, default=0x800B, required=False),
    Field("baud", "int", "bit/s", low=1200, high=4_000_000, default=57600, required=False),
    Field("ack_timeout", "float", "s", low=0.0, high=60.0, low_open=True,
          default=DEFAULT_ACK_TIMEOUT, required=False),
    Field("reply_timeout", "float", "s", low=0.0, high=60.0, low_open=True,
          default=DEFAULT_ACK_TIMEOUT, required=False),
    Field("done_timeout", "float", "s", low=0.0, high=600.0, low_open=True, default=6.0,
          required=False),
    Field("poll_interval", "float", "s", low=0.0, high=1.0, low_open=True, default=0.02,
          required=False),
    Field("crc_burst", "int", "count", low=1, high=1000, default=3, required=False),
]
_BOARD = [
    Field("id", "int", "board id", low=1, high=0x7FFFFFFF),
    Field("tips", "floats", "tip index", low=0),
    Field("port", "str", "device path", required=False),
    Field("calibration", "str", "path", required=False),
]


def default_board_map_path() -> Path:
    return asset_path("hardware", "boards.toml")


@dataclass(frozen=True)
class SerialSettings:
    """The ``[serial]`` table (SI: s, bit/s)."""

    vid: int = 0x239A
    pid: int = 0x800B
    baud: int = 57600
    ack_timeout: float = DEFAULT_ACK_TIMEOUT
    reply_timeout: float = DEFAULT_ACK_TIMEOUT
    done_timeout: float = 6.0
    poll_interval: float = 0.02
    crc_burst: int = 3


@dataclass(frozen=True)
class BoardSpec:
    """One ``[[board]]``: id, its deltas (tip indices), motor -> (slot, actuator), port,
    calibration file (absolute path or None)."""

    board_id: int
    tips: tuple[int, ...]
    motors: tuple[tuple[int, int], ...]
    port: str | None
    calibration: Path | None

    def motor_targets(self) -> np.ndarray:
        """``(12, 2)`` int: (tip index, actuator index) driven by each motor."""
        return np.array([[self.tips[slot], act] for slot, act in self.motors], dtype=int)


@dataclass(frozen=True)
class BoardMap:
    """All boards plus the serial settings; ``flat_index (n_boards, 12)`` indexes the
    flattened extensions ``(n_tips * 3,)`` (tip * 3 + actuator) of each motor."""

    serial: SerialSettings
    boards: tuple[BoardSpec, ...]
    n_tips: int
    source: str = "boards.toml"

    @property
    def ids(self) -> list[int]:
        return [b.board_id for b in self.boards]

    @property
    def flat_index(self) -> np.ndarray:
        out = np.stack([b.motor_targets() for b in self.boards])  # (n_boards, 12, 2)
        return out[..., 0] * 3 + out[..., 1]

    def to_boards(self, extensions: np.ndarray) -> np.ndarray:
        """Extensions ``(..., n_tips, 3)`` m -> per-board joints ``(..., n_boards, 12)`` m."""
        ext = np.asarray(extensions, dtype=float)
        flat = ext.reshape(ext.shape[:-2] + (self.n_tips * 3,))
        return flat[..., self.flat_index]

    def from_boards(self, joints: np.ndarray) -> np.ndarray:
        """Per-board joints ``(..., n_boards, 12)`` m -> extensions ``(..., n_tips, 3)`` m."""
        joints = np.asarray(joints, dtype=float)
        flat = np.full(joints.shape[:-2] + (self.n_tips * 3,), np.nan)
        flat[..., self.flat_index.reshape(-1)] = joints.reshape(joints.shape[:-2] + (-1,))
        return flat.reshape(joints.shape[:-2] + (self.n_tips, 3))

    def with_timeouts(self, ack_timeout: float, *, reply_timeout: float | None = None,
                      done_timeout: float | None = None,
                      poll_interval: float | None = None) -> "BoardMap":
        """A copy with other timeouts (s); ``reply_timeout`` defaults to ``ack_timeout``."""
        from dataclasses import replace

        s = self.serial
        serial = replace(s, ack_timeout=float(ack_timeout),
                         reply_timeout=float(ack_timeout if reply_timeout is None
                                             else reply_timeout),
                         done_timeout=s.done_timeout if done_timeout is None else done_timeout,
                         poll_interval=s.poll_interval if poll_interval is None
                         else poll_interval)
        for name, value in (("ack_timeout", serial.ack_timeout),
                            ("reply_timeout", serial.reply_timeout),
                            ("done_timeout", serial.done_timeout),
                            ("poll_interval", serial.poll_interval)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0 s, got {value}")
        return replace(self, serial=serial)

    def by_id(self, board_id: int) -> BoardSpec:
        for b in self.boards:
            if b.board_id == board_id:
                return b
        raise KeyError(f"board {board_id} is not in {self.source}")


def _int_list(values: list[float], where: str, unit: str, low: int, high: int) -> list[int]:
    out = []
    for v in values:
        if not float(v).is_integer() or not low <= v <= high:
            raise ConfigError(f"{where}: expected integers {low}..{high} ({unit}), got {v!r}")
        out.append(int(v))
    return out


def load_board_map(path: str | Path | None = None, *, n_tips: int) -> BoardMap:
    """Load and validate a board map (default ``assets/hardware/boards.toml``) for an
    array of ``n_tips`` deltas. Errors name the file, the key and the unit."""
    path = Path(default_board_map_path() if path is None else path)
    table, source = load_toml(path)
    extra = sorted(set(table) - {"serial", "board"})
    if extra:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(extra)}; expected [serial] "
                          f"and [[board]]")
    serial = SerialSettings(**read_section(table, "serial", _SERIAL, source=source))
    entries = table.get("board")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{source}: missing [[board]] tables (one per board)")
    boards: list[BoardSpec] = []
    for i, entry in enumerate(entries):
        section = f"board {i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{source}: [{section}] must be a table")
        # ``motors`` is a list of pairs, checked by hand below.
        plain = {k: v for k, v in entry.items() if k != "motors"}
        raw = read_section({section: plain}, section, _BOARD, source=source)
        where = f"{source}: [{section}]"
        tips = _int_list(raw["tips"], f"{where}.tips", "tip index", 0, n_tips - 1)
        if len(set(tips)) != len(tips) or not 1 <= len(tips) <= N_MOTORS // 3:
            raise ConfigError(f"{where}.tips: expected 1..{N_MOTORS // 3} distinct tip "
                              f"indices, got {tips}")
        motors_raw = entry.get("motors")
        if motors_raw is None:
            if len(tips) * 3 != N_MOTORS:
                raise ConfigError(f"{where}.motors: required when tips has fewer than "
                                  f"{N_MOTORS // 3} entries")
            motors = [(m // 3, m % 3) for m in range(N_MOTORS)]
        else:
            if (not isinstance(motors_raw, list) or len(motors_raw) != N_MOTORS
                    or not all(isinstance(p, list) and len(p) == 2 for p in motors_raw)):
                raise ConfigError(f"{where}.motors: expected {N_MOTORS} pairs "
                                  f"[slot in tips, actuator 0..2]")
            motors = []
            for m, (slot, act) in enumerate(motors_raw):
                s_ = _int_list([slot], f"{where}.motors[{m}][0]", "slot in tips", 0,
                               len(tips) - 1)[0]
                a_ = _int_list([act], f"{where}.motors[{m}][1]", "actuator index", 0, 2)[0]
                motors.append((s_, a_))
            if len(set(motors)) != len(motors):
                raise ConfigError(f"{where}.motors: two motors drive the same actuator")
        calibration = None
        if raw["calibration"]:
            calibration = (path.parent / raw["calibration"]).resolve()
        boards.append(BoardSpec(board_id=raw["id"], tips=tuple(tips), motors=tuple(motors),
                                port=raw["port"], calibration=calibration))
    ids = [b.board_id for b in boards]
    if len(set(ids)) != len(ids):
        dup = sorted({b for b in ids if ids.count(b) > 1})
        raise ConfigError(f"{source}: [[board]].id: duplicate board id(s) {dup}")
    driven = np.concatenate([b.motor_targets() for b in boards])
    flat = driven[:, 0] * 3 + driven[:, 1]
    counts = np.bincount(flat, minlength=n_tips * 3)
    if np.any(counts > 1):
        k = int(np.flatnonzero(counts > 1)[0])
        raise ConfigError(f"{source}: [[board]]: actuator {k % 3} of tip {k // 3} is driven "
                          f"by more than one motor")
    if np.any(counts == 0):
        k = int(np.flatnonzero(counts == 0)[0])
        raise ConfigError(f"{source}: [[board]]: actuator {k % 3} of tip {k // 3} is driven "
                          f"by no board ({int(np.sum(counts == 0))} actuators undriven)")
    return BoardMap(serial=serial, boards=tuple(boards), n_tips=n_tips, source=source)


# --- calibration files ------------------------------------------------------------------


@dataclass(frozen=True)
class MotorCalibration:
    deadband: float     # m
    bias_fwd: int       # PWM 0..255
    bias_back: int      # PWM 0..255


@dataclass(frozen=True)
class Calibration:
    """One board's calibration file. ``brake_at_setpoint`` is kept for the record: the
    protocol's SetConfigCommand has no field for it, so it is not pushed."""

    board_id: int
    note: str
    brake_at_setpoint: bool
    motors: tuple[MotorCalibration, ...]

    def messages(self):
        """One SetConfigCommand per motor (``hardware.protocol.set_config_message``)."""
        from hardware.protocol import set_config_message

        return [set_config_message(self.board_id, motor_index=i, deadband=m.deadband,
                                   bias_fwd=m.bias_fwd, bias_back=m.bias_back)
                for i, m in enumerate(self.motors)]


def _calib_error(source: str, key: str, expected: str, got: Any) -> ConfigError:
    return ConfigError(f"{source}: {key}: expected {expected}, got {got!r}")


def load_calibration(path: str | Path, *, board_id: int | None = None) -> Calibration:
    """Load and validate a calibration JSON file. ``board_id``: the id it must be for."""
    path = Path(path)
    source = path.name
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"calibration file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{source}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a JSON object")
    unknown = sorted(set(data) - {"board_id", "note", "brake_at_setpoint", "motors"})
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)}")
    bid = data.get("board_id")
    if isinstance(bid, bool) or not isinstance(bid, int) or not 1 <= bid <= 0x7FFFFFFF:
        raise _calib_error(source, "board_id", "an integer board id 1..2^31-1", bid)
    if board_id is not None and bid != board_id:
        raise ConfigError(f"{source}: board_id: file is for board {bid}, expected {board_id}")
    note = data.get("note", "")
    if not isinstance(note, str):
        raise _calib_error(source, "note", "a string", note)
    brake = data.get("brake_at_setpoint", False)
    if not isinstance(brake, bool):
        raise _calib_error(source, "brake_at_setpoint", "true or false", brake)
    motors = data.get("motors")
    if not isinstance(motors, list) or len(motors) != N_MOTORS:
        raise _calib_error(source, "motors", f"a list of {N_MOTORS} objects", motors)
    out = []
    for i, m in enumerate(motors):
        key = f"motors[{i}]"
        if not isinstance(m, dict) or set(m) != {"deadband", "bias_fwd", "bias_back"}:
            raise _calib_error(source, key, "an object with deadband, bias_fwd, bias_back", m)
        db = m["deadband"]
        if (isinstance(db, bool) or not isinstance(db, (int, float)) or not math.isfinite(db)
                or not 0 <= db <= 0.01):
            raise _calib_error(source, f"{key}.deadband", "a number in m (0..0.01)", db)
        for name in ("bias_fwd", "bias_back"):
            v = m[name]
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise _calib_error(source, f"{key}.{name}", "an integer PWM 0..255", v)
        out.append(MotorCalibration(float(db), int(m["bias_fwd"]), int(m["bias_back"])))
    return Calibration(board_id=bid, note=note, brake_at_setpoint=brake, motors=tuple(out))


def tiled_board_map(n_cols: int, n_rows: int, ids: list[int] | None = None, *,
                    serial: SerialSettings | None = None) -> BoardMap:
    """A board map for an ``n_cols`` x ``n_rows`` array tiled by 2 x 2 units (both even),
    units ordered row-major; motor m drives actuator m % 3 of slot m // 3, slots
    (col, row), (col+1, row), (col, row+1), (col+1, row+1). ``ids`` default: the
    emulator's board ids (``hardware.emulator.emulator_serial``). This is how
    ``assets/hardware/boards.toml`` was laid out for the paper's 8 x 8 array."""
    if n_cols % 2 or n_rows % 2 or n_cols < 2 or n_rows < 2:
        raise ValueError(f"2 x 2 units tile only even arrays, got {n_cols} x {n_rows}")
    n_boards = (n_cols // 2) * (n_rows // 2)
    if ids is None:
        from hardware.emulator import emulator_serial
        from hardware.protocol import board_id_from_serial

        ids = [board_id_from_serial(emulator_serial(i)) for i in range(n_boards)]
    if len(ids) != n_boards:
        raise ValueError(f"{n_cols} x {n_rows} needs {n_boards} board ids, got {len(ids)}")
    motors = tuple((m // 3, m % 3) for m in range(N_MOTORS))
    boards = []
    for u, board_id in enumerate(ids):
        c0, r0 = 2 * (u % (n_cols // 2)), 2 * (u // (n_cols // 2))
        tips = (r0 * n_cols + c0, r0 * n_cols + c0 + 1, (r0 + 1) * n_cols + c0,
                (r0 + 1) * n_cols + c0 + 1)
        boards.append(BoardSpec(int(board_id), tips, motors, None, None))
    return BoardMap(serial=serial or SerialSettings(), boards=tuple(boards),
                    n_tips=n_cols * n_rows, source=f"tiled {n_cols}x{n_rows}")
