"""A unit-controller emulator on a pseudo-terminal, so everything runs without hardware.

``BoardEmulator`` behaves like the firmware described in ``HARDWARE_PROTOCOL.md``:

* parses frames (same framing and CRC as the host, ``hardware.protocol``), answers
  frames addressed to its id or to the broadcast id 0, ignores the rest;
* answers every JointFrame at once with a CommandAck: ``ACK_VALIDATION_FAIL`` for a
  wrong joint count, a value outside 0.005..0.0985 m or non-finite, a trajectory
  outside 1..20 rows, a PWM or motor index out of range; ``ACK_UNKNOWN_COMMAND`` for
  an empty JointFrame;
* moves its 12 motors toward the set-points with a first-order response (time constant
  ``time_constant`` s); a move ends when every motor is within its deadband (or after
  the firmware's 5 s move timeout). Like the firmware it serves no frame mid-move:
  frames that arrive meanwhile wait in the line and are answered when the move ends;
* answers pose, done, id and telemetry requests.

The host opens it exactly like a board: ``serial.Serial(emulator.device)`` where
``device`` is the slave side of an ``os.openpty`` pair (``/dev/pts/N``).

Fault injection (``Faults``; change them at any time, also mid-run): dropped frames,
corrupted CRC on replies, ACK delayed past the host's timeout, NACKs, going silent after
a number of frames, and garbage bytes on the line. Every joint value the emulator ever
received is checked against the limits and counted in ``stats.out_of_range`` (tests
assert it stays zero: nothing unsafe ever reached a board).
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from hardware.protocol import (
    BROADCAST_ID, MAX_EXTENSION, MAX_TRAJECTORY_ROWS, MIN_EXTENSION, N_MOTORS, FrameReader,
    board_id_from_serial, decode_message, encode_frame, message_kind, pb,
)

__all__ = ["Faults", "EmulatorStats", "BoardEmulator", "EmulatorBank", "emulator_serial"]

MOVE_TIMEOUT = 5.0           # s, the firmware's move timeout
ACTUATOR_SPEED = 0.023       # m/s at |pwm| = 255 (open-loop SetPwm; L12-100 50:1, no load)
DEFAULT_PWM_MS = 500         # ms: auto-release of a SetPwm with duration 0


@dataclass
class Faults:
    """Faults to inject; all off by default. Probabilities are per frame (seeded ``seed``).

    drop_rate: incoming frames silently dropped (no reply).
    corrupt_rate: replies sent with a corrupted CRC.
    ack_delay: s added before every CommandAck (past the host's ACK timeout = missing ACK).
    nack: if not None, every JointFrame is answered with this AckStatus (e.g. 1).
    silent_after: go silent (read and answer nothing) after this many handled frames.
    garbage_rate: probability of sending 1..garbage_max random bytes before a reply.
    """

    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    ack_delay: float = 0.0
    nack: int | None = None
    silent_after: int | None = None
    garbage_rate: float = 0.0
    garbage_max: int = 64
    seed: int = 0


@dataclass
class EmulatorStats:
    """What the emulator saw (cumulative)."""

    frames: int = 0                       # valid frames addressed to this board
    kinds: dict[str, int] = field(default_factory=dict)
    acks: dict[str, int] = field(default_factory=dict)
    joint_values: int = 0                 # joint values received in move/traj
    out_of_range: int = 0                 # of those, outside the limits or non-finite
    dropped: int = 0
    corrupted: int = 0
    garbage_bytes: int = 0


def emulator_serial(index: int) -> bytes:
    """A deterministic 16-byte 'factory serial' for emulated board ``index``."""
    return f"MW-EMU-{index:04d}".encode().ljust(16, b"\0")


class BoardEmulator:
    """One emulated board on a pseudo-terminal.

    board_id: its id (default: FNV-1a of ``emulator_serial(index)``); time_constant s;
    initial extension m for every motor; deadband m (done tolerance, per motor,
    changeable by SetConfigCommand). ``start()`` opens the pty and serves in a thread;
    ``device`` is the path to open with pyserial; ``close()`` stops it.
    """

    def __init__(self, board_id: int | None = None, *, index: int = 0,
                 time_constant: float = 0.05, initial: float = 0.05175,
                 deadband: float = 0.0003, faults: Faults | None = None):
        if time_constant <= 0:
            raise ValueError(f"time_constant must be > 0 s, got {time_constant}")
        self.serial = emulator_serial(index)
        self.board_id = int(board_id) if board_id is not None else board_id_from_serial(
            self.serial)
        self.time_constant = float(time_constant)
        self.faults = faults or Faults()
        self.stats = EmulatorStats()
        self.deadband = np.full(N_MOTORS, float(deadband))
        self.bias_fwd = np.zeros(N_MOTORS, dtype=int)
        self.bias_back = np.zeros(N_MOTORS, dtype=int)
        self.home = float(initial)
        self._pos = np.full(N_MOTORS, float(initial))
        self._target = self._pos.copy()
        self._t = time.monotonic()
        self._queue: list[np.ndarray] = []       # remaining trajectory rows
        self._pwm = np.zeros(N_MOTORS, dtype=int)
        self._pwm_until = np.zeros(N_MOTORS)
        self._rng = np.random.default_rng(self.faults.seed)
        self._reader = FrameReader()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self.device: str | None = None

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> "BoardEmulator":
        master, slave = os.openpty()
        tty.setraw(slave)       # no echo, no line discipline: a clean byte pipe
        self._master, self._slave = master, slave
        self.device = os.ttyname(slave)
        self._thread = threading.Thread(target=self._serve, name=f"emu-{self.board_id}",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def __enter__(self) -> "BoardEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- motor model ----------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Integrate the motors from self._t to ``now`` (first-order toward target)."""
        dt = now - self._t
        if dt <= 0:
            return
        self._t = now
        open_loop = self._pwm != 0
        if np.any(open_loop):
            driven = np.clip(self._pwm_until - (now - dt), 0.0, dt)   # s under PWM
            self._pos = np.where(open_loop, np.clip(
                self._pos + ACTUATOR_SPEED * self._pwm / 255.0 * driven, 0.0, 0.1), self._pos)
            released = open_loop & (now >= self._pwm_until)
            self._target = np.where(open_loop, self._pos, self._target)
            self._pwm = np.where(released, 0, self._pwm)
        closed = self._pwm == 0
        # Piecewise: a trajectory row becomes the target once the previous one settled.
        while True:
            step = dt
            if self._queue:
                step = min(dt, self._time_to_settle())
            decay = math.exp(-step / self.time_constant)
            self._pos = np.where(closed, self._target + (self._pos - self._target) * decay,
                                 self._pos)
            dt -= step
            if self._queue and self._settled():
                self._target = self._queue.pop(0)
                continue
            if dt <= 1e-12 or not self._queue:
                break

    def _time_to_settle(self) -> float:
        """Time (s) until every motor is within its deadband of the current target."""
        ratio = float(np.max(np.abs(self._pos - self._target) / self.deadband))
        return self.time_constant * math.log(ratio) * (1 + 1e-9) + 1e-9 if ratio > 1 else 0.0

    def _settled(self) -> bool:
        return bool(np.all(np.abs(self._pos - self._target) <= self.deadband))

    def _move_duration(self) -> float:
        """Time (s) the current move (and queued trajectory rows) takes to settle."""
        total, pos = 0.0, self._pos.copy()
        for target in [self._target] + self._queue:
            err = np.abs(pos - target)
            ratio = np.max(err / self.deadband)
            if ratio > 1.0:
                total += self.time_constant * math.log(ratio) + 1e-3
            pos = target + np.sign(pos - target) * np.minimum(err, self.deadband)
        return min(total, MOVE_TIMEOUT)

    @property
    def positions(self) -> np.ndarray:
        """Current extensions ``(12,)`` m."""
        with self._lock:
            self._advance(time.monotonic())
            return self._pos.copy()

    @property
    def targets(self) -> np.ndarray:
        with self._lock:
            return self._target.copy()

    # --- serving ----------------------------------------------------------------------
    def _serve(self) -> None:
        handled = 0
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            silent_after = self.faults.silent_after
            if silent_after is not None and handled >= silent_after:
                continue            # silent: read and discard everything
            for payload in self._reader.feed(data):
                msg = decode_message(payload)
                if msg is None:
                    continue
                if msg.id not in (BROADCAST_ID, self.board_id):
                    continue
                handled += 1
                if silent_after is not None and handled > silent_after:
                    break
                if self.faults.drop_rate and self._rng.random() < self.faults.drop_rate:
                    self.stats.dropped += 1
                    continue
                busy = self._handle(msg)
                if busy > 0:
                    # The firmware serves no frame mid-move.
                    self._stop.wait(busy)

    def _reply(self, msg: pb.DeltaMessage) -> None:
        frame = bytearray(encode_frame(msg.SerializeToString()))
        f = self.faults
        if f.corrupt_rate and self._rng.random() < f.corrupt_rate:
            frame[-3] ^= 0x5A
            self.stats.corrupted += 1
        if f.garbage_rate and self._rng.random() < f.garbage_rate:
            junk = self._rng.integers(0, 256, size=int(self._rng.integers(1, f.garbage_max + 1)),
                                      dtype=np.uint8).tobytes()
            frame = bytearray(junk) + frame
            self.stats.garbage_bytes += len(junk)
        try:
            os.write(self._master, bytes(frame))
        except OSError:
            pass

    def _ack(self, status: int, kind: str) -> None:
        if self.faults.ack_delay > 0:
            if self._stop.wait(self.faults.ack_delay):
                return
        if self.faults.nack is not None:
            status = int(self.faults.nack)
        name = pb.AckStatus.Name(status)
        self.stats.acks[name] = self.stats.acks.get(name, 0) + 1
        reply = pb.DeltaMessage(id=self.board_id)
        reply.ack.status = status
        self._reply(reply)

    def _check_joints(self, values: list[float]) -> bool:
        arr = np.asarray(values, dtype=np.float32)
        bad = ~np.isfinite(arr) | (arr < np.float32(MIN_EXTENSION)) | (
            arr > np.float32(MAX_EXTENSION))
        self.stats.joint_values += int(arr.size)
        self.stats.out_of_range += int(bad.sum())
        return not bool(bad.any())

    def _handle(self, msg: pb.DeltaMessage) -> float:
        """Handle one frame; return how long (s) the board is busy afterwards."""
        kind = message_kind(msg)
        self.stats.frames += 1
        self.stats.kinds[kind] = self.stats.kinds.get(kind, 0) + 1
        top = msg.WhichOneof("payload")
        with self._lock:
            self._advance(time.monotonic())
        if top == "joint":
            return self._handle_joint(msg.joint, kind)
        if top == "status":
            self._handle_status(msg.status)
        return 0.0

    def _handle_joint(self, joint, kind: str) -> float:
        inner = joint.WhichOneof("kind")
        ok, fail = pb.ACK_OK, pb.ACK_VALIDATION_FAIL
        if inner == "move":
            values = list(joint.move.joint_pos)
            if len(values) != N_MOTORS or not self._check_joints(values):
                self._ack(fail, kind)
                return 0.0
            with self._lock:
                self._queue = []
                self._pwm[:] = 0
                self._target = np.asarray(values, dtype=float)
                busy = self._move_duration()
            self._ack(ok, kind)
            return busy
        if inner == "traj":
            values = list(joint.traj.joint_pos)
            rows = len(values) // N_MOTORS
            if (len(values) % N_MOTORS or not 1 <= rows <= MAX_TRAJECTORY_ROWS
                    or not self._check_joints(values)):
                self._ack(fail, kind)
                return 0.0
            table = np.asarray(values, dtype=float).reshape(rows, N_MOTORS)
            with self._lock:
                self._pwm[:] = 0
                self._target = table[0]
                self._queue = list(table[1:])
                busy = self._move_duration()
            self._ack(ok, kind)
            return busy
        if inner == "stop":
            with self._lock:           # hold where we are
                self._queue = []
                self._pwm[:] = 0
                self._target = self._pos.copy()
            self._ack(ok, kind)
            return 0.0
        if inner == "reset":
            with self._lock:
                self._queue = []
                self._pwm[:] = 0
                self._target = np.full(N_MOTORS, self.home)
                busy = self._move_duration()
            self._ack(ok, kind)
            return busy
        if inner == "set_pwm":
            c = joint.set_pwm
            if c.motor_index >= N_MOTORS or abs(c.pwm) > 255:
                self._ack(fail, kind)
                return 0.0
            with self._lock:
                self._queue = []
                self._pwm[c.motor_index] = c.pwm
                ms = c.duration_ms or DEFAULT_PWM_MS
                self._pwm_until[c.motor_index] = time.monotonic() + ms / 1000.0
            self._ack(ok, kind)
            return 0.0
        if inner == "set_config":
            c = joint.set_config
            index = slice(None)
            if c.HasField("motor_index"):
                if c.motor_index >= N_MOTORS:
                    self._ack(fail, kind)
                    return 0.0
                index = c.motor_index
            if (c.HasField("deadband") and not (math.isfinite(c.deadband) and c.deadband >= 0)
                    or c.HasField("bias_fwd") and not 0 <= c.bias_fwd <= 255
                    or c.HasField("bias_back") and not 0 <= c.bias_back <= 255):
                self._ack(fail, kind)
                return 0.0
            with self._lock:
                if c.HasField("deadband"):
                    self.deadband[index] = max(c.deadband, 1e-6)
                if c.HasField("bias_fwd"):
                    self.bias_fwd[index] = c.bias_fwd
                if c.HasField("bias_back"):
                    self.bias_back[index] = c.bias_back
            self._ack(ok, kind)
            return 0.0
        self._ack(pb.ACK_UNKNOWN_COMMAND, kind)
        return 0.0

    def _handle_status(self, status) -> None:
        inner = status.WhichOneof("kind")
        reply = pb.DeltaMessage(id=self.board_id)
        with self._lock:
            pos, target = self._pos.copy(), self._target.copy()
            settled = self._settled() and not self._queue and not np.any(self._pwm)
        if inner == "pose_req":
            reply.status.pose_resp.joint_pos.extend(pos.tolist())
        elif inner == "done_req":
            reply.status.done_resp.done = settled
        elif inner == "id_req":
            reply.status.id_resp.id = self.board_id
        elif inner == "telemetry_req":
            err = pos - target
            gain = 255.0 / 0.005            # full PWM at 5 mm error (P controller model)
            bias = np.where(err < 0, self.bias_fwd, -self.bias_back)
            pwm = np.clip(np.round(-gain * err) + bias, -255, 255).astype(int)
            pwm = np.where(np.abs(err) <= self.deadband, 0, pwm)
            pwm = np.where(self._pwm != 0, self._pwm, pwm)
            t = reply.status.telemetry_resp
            t.position.extend(pos.tolist())
            t.error.extend(err.tolist())
            t.pwm.extend(pwm.tolist())
        else:
            return                       # a response sent to a board: nothing to answer
        self._reply(reply)


class EmulatorBank:
    """Several emulated boards (context manager). ``ids``: their board ids (default: the
    ids of ``emulator_serial(0..n_boards-1)``); extra keyword arguments go to every
    ``BoardEmulator``. ``devices`` maps id -> pty path."""

    def __init__(self, n_boards: int | None = None, *, ids: list[int] | None = None, **kw):
        if ids is None:
            if n_boards is None or n_boards < 1:
                raise ValueError("give n_boards >= 1 or a list of ids")
            ids = [board_id_from_serial(emulator_serial(i)) for i in range(n_boards)]
        self.boards = [BoardEmulator(board_id=b, index=i, **kw) for i, b in enumerate(ids)]

    def start(self) -> "EmulatorBank":
        for b in self.boards:
            b.start()
        return self

    def close(self) -> None:
        for b in self.boards:
            b.close()

    def __enter__(self) -> "EmulatorBank":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def devices(self) -> dict[int, str]:
        return {b.board_id: b.device for b in self.boards}

    def by_id(self, board_id: int) -> BoardEmulator:
        for b in self.boards:
            if b.board_id == board_id:
                return b
        raise KeyError(f"no emulated board with id {board_id}")
