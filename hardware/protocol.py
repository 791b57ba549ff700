"""The unit controllers' serial protocol: framing, messages, safety and one board's link.

Wire format (``HARDWARE_PROTOCOL.md``; our own ``delta_array.proto`` compiled to
``delta_array_pb2``)::

    [0xA6][LEN_LO][LEN_HI][payload: LEN bytes][CRC_LO][CRC_HI][0xA7]

* ``LEN``: uint16 little-endian, payload length only; ``LEN = 0`` is invalid. We also
  refuse ``LEN > MAX_PAYLOAD`` (1024 bytes, above the largest legal message: a
  20-row trajectory is under 1000 bytes), so a false start byte in garbage cannot make
  the reader wait for tens of kilobytes.
* CRC: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) over
  the payload only, sent little-endian. ``crc16(b"123456789") == 0x29B1``.
* The payload (a protobuf ``DeltaMessage``) may contain 0xA6/0xA7: frames are read by
  length and validated by CRC; the trailing 0xA7 is only a sanity gate.

Three layers live here:

``crc16``, ``encode_frame``, ``FrameReader``
    Bytes <-> payloads. ``FrameReader`` is incremental, never raises on bad input and
    resynchronises after garbage: a candidate frame that fails (bad length, CRC or end
    byte) costs only its start byte, so a real frame that begins inside a false one is
    still found.
``encode_message`` and the ``*_message`` builders
    ``DeltaMessage`` -> frame bytes. This is the lowest layer every command passes
    through, and the safety gate: a joint value outside ``MIN_EXTENSION..MAX_EXTENSION``
    (0.005..0.0985 m) or non-finite, a wrong joint count, an out-of-range PWM or motor
    index raises ``UnsafeCommandError`` and nothing is written.
``BoardLink``
    One board on one serial port (anything with pyserial's ``read``/``write``/``timeout``):
    request/reply with timeouts, ACK checking and errors that name the board.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any
from collections.abc import Iterable, Sequence

import numpy as np

from hardware import delta_array_pb2 as pb

try:                                    # pyserial's POSIX backend raises termios.error too
    import termios as _termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, _termios.error)
except ImportError:  # pragma: no cover - Windows
    _PORT_ERRORS = (OSError,)

__all__ = [
    "START_BYTE", "END_BYTE", "MAX_PAYLOAD", "MAX_HUNT", "N_MOTORS", "MAX_TRAJECTORY_ROWS",
    "MIN_EXTENSION", "MAX_EXTENSION", "BROADCAST_ID", "DEFAULT_ACK_TIMEOUT",
    "pb", "crc16", "encode_frame", "decode_frame", "FrameReader", "FrameError",
    "UnsafeCommandError", "BoardError", "AckTimeoutError", "NackError", "CrcBurstError",
    "BoardSilentError", "fnv1a32", "board_id_from_serial", "check_joint_values",
    "encode_message", "decode_message", "move_message", "trajectory_message",
    "stop_message", "reset_message", "set_pwm_message", "set_config_message",
    "status_request", "message_kind", "BoardLink", "LinkStats",
]

START_BYTE = 0xA6
END_BYTE = 0xA7
MAX_PAYLOAD = 1024          # bytes; our bound on LEN (largest legal message is < 1000)
MAX_HUNT = 4096             # bytes discarded while hunting before a read gives up
N_MOTORS = 12               # actuators per board (2 x 2 deltas x 3)
MAX_TRAJECTORY_ROWS = 20    # rows of 12 in one TrajectoryCommand
MIN_EXTENSION = 0.005       # m, lowest joint value the host ever sends
MAX_EXTENSION = 0.0985      # m, highest joint value the host ever sends
BROADCAST_ID = 0            # every board accepts id 0; replies carry the real id
DEFAULT_ACK_TIMEOUT = 6.0   # s: the firmware's move timeout is 5 s and it serves no frame mid-move
_OVERHEAD = 6               # start + 2 length + 2 CRC + end

# --- CRC-16/CCITT-FALSE ---------------------------------------------------------------


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of ``data``: poly 0x1021, init 0xFFFF, MSB first, no final xor."""
    crc = 0xFFFF
    table = _CRC_TABLE
    for byte in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ byte) & 0xFF]
    return crc


# --- framing ----------------------------------------------------------------------------


class FrameError(ValueError):
    """A byte string is not one valid frame (``decode_frame``) or a read found none."""


def encode_frame(payload: bytes) -> bytes:
    """Wrap ``payload`` (1..MAX_PAYLOAD bytes) in a frame:
    start, LEN (LE), payload, CRC (LE), end."""
    payload = bytes(payload)
    if not 1 <= len(payload) <= MAX_PAYLOAD:
        raise FrameError(f"payload length must be 1..{MAX_PAYLOAD} bytes, got {len(payload)}")
    crc = crc16(payload)
    return (bytes([START_BYTE, len(payload) & 0xFF, len(payload) >> 8]) + payload
            + bytes([crc & 0xFF, crc >> 8, END_BYTE]))


def decode_frame(frame: bytes) -> bytes:
    """The payload of exactly one whole frame; ``FrameError`` saying what is wrong otherwise."""
    frame = bytes(frame)
    if len(frame) < _OVERHEAD + 1:
        raise FrameError(f"frame too short ({len(frame)} bytes)")
    if frame[0] != START_BYTE:
        raise FrameError(f"bad start byte 0x{frame[0]:02X}")
    length = frame[1] | (frame[2] << 8)
    if length == 0 or length > MAX_PAYLOAD or len(frame) != length + _OVERHEAD:
        raise FrameError(f"length field {length} does not match a {len(frame)}-byte frame")
    payload = frame[3:3 + length]
    got = frame[3 + length] | (frame[4 + length] << 8)
    if got != crc16(payload):
        raise FrameError(f"CRC mismatch: frame says 0x{got:04X}, payload gives "
                         f"0x{crc16(payload):04X}")
    if frame[-1] != END_BYTE:
        raise FrameError(f"bad end byte 0x{frame[-1]:02X}")
    return payload


class FrameReader:
    """Incremental frame parser: feed it bytes as they arrive, get whole payloads back.

    Never raises on any input. Counters (cumulative): ``frames`` good frames,
    ``crc_errors`` candidates with a good length and a bad CRC or end byte,
    ``length_errors`` candidates with LEN 0 or > MAX_PAYLOAD, ``discarded`` bytes
    dropped while hunting. ``hunted`` counts bytes discarded since the last good frame;
    ``BoardLink`` gives up a read when it exceeds ``MAX_HUNT``.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.length_errors = 0
        self.discarded = 0
        self.hunted = 0

    @property
    def pending(self) -> int:
        """Bytes held back (a partial frame or unparsed tail)."""
        return len(self._buf)

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.discarded += n
        self.hunted += n

    def feed(self, data: bytes | bytearray = b"") -> list[bytes]:
        """Append ``data``; return every payload completed by it, in order."""
        self._buf.extend(data)
        return self._parse(final=False)

    def flush(self) -> list[bytes]:
        """Give up on a partial candidate frame (end of stream or read timeout): drop its
        start byte and rescan, returning any whole frame found inside it."""
        return self._parse(final=True)

    def _parse(self, final: bool) -> list[bytes]:
        out: list[bytes] = []
        buf = self._buf
        while buf:
            start = buf.find(START_BYTE)
            if start < 0:
                self._drop(len(buf))
                break
            if start:
                self._drop(start)
            if len(buf) < 3:
                if final:
                    self._drop(1)
                    continue
                break
            length = buf[1] | (buf[2] << 8)
            if length == 0 or length > MAX_PAYLOAD:
                self.length_errors += 1
                self._drop(1)
                continue
            total = length + _OVERHEAD
            if len(buf) < total:
                if final:
                    self._drop(1)
                    continue
                break
            payload = bytes(buf[3:3 + length])
            crc = buf[3 + length] | (buf[4 + length] << 8)
            if crc != crc16(payload) or buf[total - 1] != END_BYTE:
                self.crc_errors += 1
                self._drop(1)
                continue
            del buf[:total]
            self.frames += 1
            self.hunted = 0
            out.append(payload)
        return out


# --- board ids --------------------------------------------------------------------------


def fnv1a32(data: bytes) -> int:
    """32-bit FNV-1a hash (offset basis 0x811C9DC5, prime 0x01000193)."""
    h = 0x811C9DC5
    for byte in bytes(data):
        h ^= byte
        h = (h * 0x01000193) & 0xFFFFFFFF
    return h


def board_id_from_serial(serial: bytes) -> int:
    """Board id from the chip's 16-byte factory serial: 32-bit FNV-1a, masked to 31 bits,
    forced non-zero (a zero hash becomes 1)."""
    serial = bytes(serial)
    if len(serial) != 16:
        raise ValueError(f"a board serial number is 16 bytes, got {len(serial)}")
    return (fnv1a32(serial) & 0x7FFFFFFF) or 1


# --- messages and the safety gate -------------------------------------------------------


class UnsafeCommandError(ValueError):
    """A command would send a value the hardware must never receive; nothing was sent."""


def check_joint_values(values: Any, *, rows: int | None = None, what: str = "joint_pos"
                       ) -> np.ndarray:
    """Validate joint values (m) for a Move (``rows=None``: exactly 12) or a Trajectory
    (``rows`` x 12, 1..20 rows). Returns them as float32 ``(12,)`` / ``(rows*12,)``.

    The check runs on the float32 values that go on the wire, so rounding cannot push a
    value past a limit. Raises ``UnsafeCommandError`` naming the first bad entry.
    """
    arr = np.asarray(values, dtype=float).reshape(-1)
    if rows is None:
        if arr.size != N_MOTORS:
            raise UnsafeCommandError(f"{what}: a move has exactly {N_MOTORS} values, "
                                     f"got {arr.size}")
    else:
        if not 1 <= rows <= MAX_TRAJECTORY_ROWS or arr.size != rows * N_MOTORS:
            raise UnsafeCommandError(
                f"{what}: a trajectory has 1..{MAX_TRAJECTORY_ROWS} rows of {N_MOTORS}, "
                f"got {arr.size} values for {rows} rows")
    with np.errstate(over="ignore", invalid="ignore"):   # huge values become inf: refused
        wire = arr.astype(np.float32)
    bad = ~np.isfinite(wire) | (wire < np.float32(MIN_EXTENSION)) | (
        wire > np.float32(MAX_EXTENSION))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise UnsafeCommandError(
            f"{what}[{k}] = {arr[k]!r} m is outside {MIN_EXTENSION}..{MAX_EXTENSION} m "
            f"(or not finite); refusing to send")
    return wire


def message_kind(msg: pb.DeltaMessage) -> str:
    """'joint.move', 'status.pose_resp', 'ack', ... ('' for an empty message)."""
    top = msg.WhichOneof("payload")
    if top is None:
        return ""
    if top == "ack":
        return "ack"
    inner = getattr(msg, top).WhichOneof("kind")
    return f"{top}.{inner}" if inner else top


def _check_safe(msg: pb.DeltaMessage) -> None:
    kind = message_kind(msg)
    if kind == "joint.move":
        check_joint_values(list(msg.joint.move.joint_pos), what="MoveCommand.joint_pos")
    elif kind == "joint.traj":
        n = len(msg.joint.traj.joint_pos)
        if n % N_MOTORS:
            raise UnsafeCommandError(f"TrajectoryCommand.joint_pos: {n} values is not a "
                                     f"multiple of {N_MOTORS}")
        check_joint_values(list(msg.joint.traj.joint_pos), rows=n // N_MOTORS,
                           what="TrajectoryCommand.joint_pos")
    elif kind == "joint.set_pwm":
        c = msg.joint.set_pwm
        if c.motor_index >= N_MOTORS:
            raise UnsafeCommandError(f"SetPwmCommand.motor_index {c.motor_index} not in 0..11")
        if abs(c.pwm) > 255:
            raise UnsafeCommandError(f"SetPwmCommand.pwm {c.pwm} outside -255..255")
    elif kind == "joint.set_config":
        c = msg.joint.set_config
        if c.HasField("motor_index") and c.motor_index >= N_MOTORS:
            raise UnsafeCommandError(f"SetConfigCommand.motor_index {c.motor_index} not in 0..11")
        if c.HasField("deadband") and not (math.isfinite(c.deadband) and 0 <= c.deadband <= 0.01):
            raise UnsafeCommandError(f"SetConfigCommand.deadband {c.deadband} m outside 0..0.01 m")
        for name in ("bias_fwd", "bias_back"):
            if c.HasField(name) and not 0 <= getattr(c, name) <= 255:
                raise UnsafeCommandError(f"SetConfigCommand.{name} {getattr(c, name)} "
                                         f"outside 0..255 (PWM)")


def encode_message(msg: pb.DeltaMessage) -> bytes:
    """Serialize and frame one ``DeltaMessage``. The single exit to the wire for the host:
    unsafe joint, PWM or config values raise ``UnsafeCommandError`` here."""
    if not 0 <= msg.id <= 0x7FFFFFFF:
        raise UnsafeCommandError(f"board id {msg.id} is not a 31-bit id")
    _check_safe(msg)
    return encode_frame(msg.SerializeToString())


def decode_message(payload: bytes) -> pb.DeltaMessage | None:
    """Parse a payload; ``None`` when it is not a ``DeltaMessage``."""
    msg = pb.DeltaMessage()
    try:
        msg.ParseFromString(bytes(payload))
    except Exception:  # protobuf raises DecodeError (and, rarely, others) on junk
        return None
    return msg


def move_message(board_id: int, joint_pos: Sequence[float]) -> pb.DeltaMessage:
    """MoveCommand to ``board_id``: 12 extensions (m), validated."""
    msg = pb.DeltaMessage(id=int(board_id))
    msg.joint.move.joint_pos.extend(check_joint_values(joint_pos).tolist())
    return msg


def trajectory_message(board_id: int, rows: np.ndarray) -> pb.DeltaMessage:
    """TrajectoryCommand: ``rows (n_rows, 12)`` m, 1..20 rows, executed in order."""
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != N_MOTORS:
        raise UnsafeCommandError(f"trajectory rows must be (n_rows, {N_MOTORS}), got {rows.shape}")
    msg = pb.DeltaMessage(id=int(board_id))
    msg.joint.traj.joint_pos.extend(
        check_joint_values(rows, rows=rows.shape[0], what="TrajectoryCommand").tolist())
    return msg


def stop_message(board_id: int = BROADCAST_ID) -> pb.DeltaMessage:
    msg = pb.DeltaMessage(id=int(board_id))
    msg.joint.stop.SetInParent()
    return msg


def reset_message(board_id: int = BROADCAST_ID) -> pb.DeltaMessage:
    msg = pb.DeltaMessage(id=int(board_id))
    msg.joint.reset.SetInParent()
    return msg


def set_pwm_message(board_id: int, motor_index: int, pwm: int, duration_ms: int = 0
                    ) -> pb.DeltaMessage:
    """Open-loop PWM (-255..255) on one motor for ``duration_ms`` ms (0 = firmware default)."""
    msg = pb.DeltaMessage(id=int(board_id))
    if not 0 <= int(motor_index) < N_MOTORS or abs(int(pwm)) > 255 or int(duration_ms) < 0:
        raise UnsafeCommandError(f"set_pwm: motor {motor_index} pwm {pwm} duration "
                                 f"{duration_ms} ms out of range")
    msg.joint.set_pwm.motor_index = int(motor_index)
    msg.joint.set_pwm.pwm = int(pwm)
    msg.joint.set_pwm.duration_ms = int(duration_ms)
    return msg


def set_config_message(board_id: int, *, motor_index: int | None = None,
                       deadband: float | None = None, bias_fwd: int | None = None,
                       bias_back: int | None = None) -> pb.DeltaMessage:
    """SetConfigCommand; absent fields are left unchanged on the board (``motor_index``
    None = all motors). ``deadband`` m; biases are static feed-forward PWM 0..255."""
    msg = pb.DeltaMessage(id=int(board_id))
    c = msg.joint.set_config
    c.SetInParent()
    if motor_index is not None:
        c.motor_index = int(motor_index)
    if deadband is not None:
        c.deadband = float(deadband)
    if bias_fwd is not None:
        c.bias_fwd = int(bias_fwd)
    if bias_back is not None:
        c.bias_back = int(bias_back)
    _check_safe(msg)
    return msg


_REQUESTS = {"pose": "pose_req", "done": "done_req", "id": "id_req",
             "telemetry": "telemetry_req"}
_RESPONSES = {"pose_req": "status.pose_resp", "done_req": "status.done_resp",
              "id_req": "status.id_resp", "telemetry_req": "status.telemetry_resp"}


def status_request(board_id: int, what: str) -> pb.DeltaMessage:
    """A status request: ``what`` in 'pose', 'done', 'id', 'telemetry'."""
    if what not in _REQUESTS:
        raise ValueError(f"unknown status request {what!r}; expected one of {sorted(_REQUESTS)}")
    msg = pb.DeltaMessage(id=int(board_id))
    getattr(msg.status, _REQUESTS[what]).SetInParent()
    return msg


# --- errors naming the board ------------------------------------------------------------


class BoardError(RuntimeError):
    """A board misbehaved. ``board_id`` (None before whoami) and ``port`` say which."""

    def __init__(self, message: str, *, board_id: int | None, port: str):
        self.board_id = board_id
        self.port = port
        name = f"board {board_id}" if board_id is not None else "board (id unknown)"
        super().__init__(f"{name} on {port}: {message}")


class AckTimeoutError(BoardError):
    """No valid CommandAck within the ACK timeout."""


class NackError(BoardError):
    """The board answered a command with a non-OK CommandAck."""

    def __init__(self, message: str, *, board_id: int | None, port: str, status: int):
        self.status = status
        super().__init__(message, board_id=board_id, port=port)


class CrcBurstError(BoardError):
    """Too many consecutive frames failed their CRC: the line is garbled."""


class BoardSilentError(BoardError):
    """The board did not answer a status request in time."""


# --- one board on one port --------------------------------------------------------------


@dataclass
class LinkStats:
    """Counters of one link (cumulative)."""

    sent: int = 0
    received: int = 0
    crc_errors: int = 0
    ignored: int = 0          # valid frames that were not the awaited reply
    sent_kinds: dict[str, int] = field(default_factory=dict)


class BoardLink:
    """The host side of one board's serial port.

    ``port``: an open pyserial ``Serial`` (or anything with ``read(n)``, ``write(b)``,
    ``timeout`` and ``in_waiting``); ``name``: its path, for messages. ``board_id``:
    the id this board answers to (None until ``whoami``). ``ack_timeout`` s (default 6 s,
    the protocol's); ``reply_timeout`` s for status replies (default: ``ack_timeout``);
    ``crc_burst``: this many consecutive CRC failures raise ``CrcBurstError`` at once.

    Every method is thread-safe (one lock per link); the array drives 16 links from 16
    threads.
    """

    def __init__(self, port: Any, *, name: str | None = None, board_id: int | None = None,
                 ack_timeout: float = DEFAULT_ACK_TIMEOUT, reply_timeout: float | None = None,
                 crc_burst: int = 3):
        if ack_timeout <= 0 or (reply_timeout is not None and reply_timeout <= 0):
            raise ValueError("timeouts must be positive (s)")
        self.port = port
        self.name = name or str(getattr(port, "port", port))
        self.board_id = board_id
        self.ack_timeout = float(ack_timeout)
        self.reply_timeout = float(ack_timeout if reply_timeout is None else reply_timeout)
        self.crc_burst = int(crc_burst)
        self.reader = FrameReader()
        self.stats = LinkStats()
        self._lock = threading.RLock()
        self._inbox: list[pb.DeltaMessage] = []
        self._crc_run = 0
        # Reads block at most one poll interval, so timeouts are honoured to ~20 ms.
        if getattr(port, "timeout", 0.02) != 0.02:
            port.timeout = 0.02

    # --- raw I/O ------------------------------------------------------------------
    def send(self, msg: pb.DeltaMessage) -> None:
        """Frame and write one message (safety-checked by ``encode_message``)."""
        data = encode_message(msg)
        with self._lock:
            try:
                self.port.write(data)
                flush = getattr(self.port, "flush", None)
                if flush is not None:
                    flush()
            except _PORT_ERRORS as exc:     # pyserial's SerialException is an OSError
                raise self._error(BoardSilentError, f"port error while writing: {exc}") from exc
            self.stats.sent += 1
            kind = message_kind(msg)
            self.stats.sent_kinds[kind] = self.stats.sent_kinds.get(kind, 0) + 1

    def _error(self, cls, message: str, **kw):
        return cls(message, board_id=self.board_id, port=self.name, **kw)

    def receive(self, timeout: float) -> pb.DeltaMessage | None:
        """The next valid message within ``timeout`` s, or None. Raises ``CrcBurstError``
        after ``crc_burst`` consecutive CRC failures and ``FrameError`` (as a
        ``BoardSilentError``) after ``MAX_HUNT`` bytes without a frame."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                if self._inbox:
                    return self._inbox.pop(0)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._take(self.reader.flush())
                    if self._inbox:
                        continue
                    return None
                try:
                    waiting = getattr(self.port, "in_waiting", 0) or 0
                    chunk = self.port.read(max(1, min(int(waiting), 4096)))
                except _PORT_ERRORS as exc:
                    raise self._error(BoardSilentError,
                                      f"port error while reading: {exc}") from exc
                if chunk:
                    self._take(self.reader.feed(chunk))
                if self.reader.hunted > MAX_HUNT:
                    hunted = self.reader.hunted
                    self.reader.hunted = 0
                    raise self._error(CrcBurstError, f"no valid frame in {hunted} bytes "
                                      f"(gave up after {MAX_HUNT})")

    def _take(self, payloads: Iterable[bytes]) -> None:
        crc_total = self.reader.crc_errors
        new_crc = crc_total - self.stats.crc_errors
        self.stats.crc_errors = crc_total
        if new_crc:
            self._crc_run += new_crc
        for p in payloads:
            msg = decode_message(p)
            if msg is None:
                self._crc_run += 1
                continue
            self._crc_run = 0
            self.stats.received += 1
            self._inbox.append(msg)
        if self._crc_run >= self.crc_burst:
            run = self._crc_run
            self._crc_run = 0
            raise self._error(CrcBurstError, f"{run} consecutive frames failed their CRC")

    def _await(self, expect: str, timeout: float, what: str) -> pb.DeltaMessage:
        deadline = time.monotonic() + timeout
        crc_before = self.reader.crc_errors + self.reader.length_errors
        while True:
            remaining = deadline - time.monotonic()
            msg = self.receive(max(remaining, 0.0)) if remaining > 0 else None
            if msg is None:
                cls = AckTimeoutError if expect == "ack" else BoardSilentError
                bad = self.reader.crc_errors + self.reader.length_errors - crc_before
                note = f" ({bad} frame(s) failed their CRC or length check)" if bad else ""
                raise self._error(cls, f"no {expect} to {what} within {timeout:g} s{note}")
            if message_kind(msg) == expect and (
                    self.board_id is None or msg.id == self.board_id):
                return msg
            self.stats.ignored += 1

    def discard_input(self) -> None:
        """Drop anything buffered (stale replies) before a new exchange."""
        with self._lock:
            reset = getattr(self.port, "reset_input_buffer", None)
            if reset is not None:
                try:
                    reset()
                except _PORT_ERRORS as exc:
                    raise self._error(BoardSilentError, f"port error: {exc}") from exc
            self._inbox.clear()
            self.reader.flush()

    # --- exchanges ----------------------------------------------------------------
    def command(self, msg: pb.DeltaMessage) -> pb.DeltaMessage:
        """Send a JointFrame and require ACK_OK within ``ack_timeout``; return the ACK."""
        what = message_kind(msg)
        with self._lock:
            self.send(msg)
            ack = self._await("ack", self.ack_timeout, what)
        if ack.ack.status != pb.ACK_OK:
            name = pb.AckStatus.Name(ack.ack.status)
            raise self._error(NackError, f"{what} answered {name}", status=ack.ack.status)
        return ack

    def query(self, what: str, *, timeout: float | None = None) -> pb.DeltaMessage:
        """Send a status request ('pose', 'done', 'id', 'telemetry'); return the reply
        (within ``timeout`` s, default ``reply_timeout``)."""
        target = BROADCAST_ID if self.board_id is None else self.board_id
        msg = status_request(target, what)
        timeout = self.reply_timeout if timeout is None else float(timeout)
        with self._lock:
            self.send(msg)
            return self._await(_RESPONSES[_REQUESTS[what]], timeout, f"{what} request")

    def whoami(self) -> int:
        """Ask id 0 who is there; remember and return the board's id."""
        with self._lock:
            saved, self.board_id = self.board_id, None
            try:
                reply = self.query("id")
            finally:
                self.board_id = saved
            board_id = int(reply.status.id_resp.id)
            if board_id == 0 or board_id > 0x7FFFFFFF:
                raise self._error(BoardError, f"whoami returned invalid id {board_id}")
            self.board_id = board_id
            return board_id

    def _target(self) -> int:
        return BROADCAST_ID if self.board_id is None else self.board_id

    def move(self, joint_pos: Sequence[float]) -> None:
        """MoveCommand: 12 extensions (m)."""
        self.command(move_message(self._target(), joint_pos))

    def trajectory(self, rows: np.ndarray) -> None:
        """TrajectoryCommand: ``(n_rows, 12)`` extensions (m), 1..20 rows."""
        self.command(trajectory_message(self._target(), rows))

    def stop(self) -> None:
        self.command(stop_message(self._target()))

    def reset(self) -> None:
        self.command(reset_message(self._target()))

    def set_pwm(self, motor_index: int, pwm: int, duration_ms: int = 0) -> None:
        self.command(set_pwm_message(self._target(), motor_index, pwm, duration_ms))

    def set_config(self, **kw) -> None:
        self.command(set_config_message(self._target(), **kw))

    def pose(self) -> np.ndarray:
        """Measured extensions ``(12,)`` m."""
        reply = self.query("pose")
        values = np.asarray(reply.status.pose_resp.joint_pos, dtype=float)
        if values.size != N_MOTORS:
            raise self._error(BoardError, f"pose reply has {values.size} values, "
                              f"expected {N_MOTORS}")
        return values

    def done(self, *, timeout: float | None = None) -> bool:
        """Has the last move finished? A board serves no frame mid-move, so the reply
        may take as long as the move (give ``timeout`` s >= the move time)."""
        return bool(self.query("done", timeout=timeout).status.done_resp.done)

    def telemetry(self) -> dict[str, np.ndarray]:
        """``position`` (12,) m, ``error`` (12,) m (position - target), ``pwm`` (12,) int."""
        t = self.query("telemetry").status.telemetry_resp
        out = {"position": np.asarray(t.position, dtype=float),
               "error": np.asarray(t.error, dtype=float),
               "pwm": np.asarray(t.pwm, dtype=int)}
        for key, value in out.items():
            if value.size != N_MOTORS:
                raise self._error(BoardError, f"telemetry {key} has {value.size} values, "
                                  f"expected {N_MOTORS}")
        return out

    def close(self) -> None:
        close = getattr(self.port, "close", None)
        if close is not None:
            try:
                close()
            except _PORT_ERRORS:
                pass                       # already gone (unplugged)
