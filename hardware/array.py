"""The real array: tip targets -> span projection -> IK -> 16 boards, safely.

``HardwareArray`` implements ``control.array.Array`` over the unit controllers::

    tip targets (1, n_tips, 3) m, array frame
      -> control.projection.SpanProjection (workspace clamp + span scaling by rho)
      -> safety gate: every tip in its delta's workspace, every span <= eta * s_max
      -> ArrayGeometry.inverse -> extensions (n_tips, 3) m
      -> BoardMap.to_boards -> (n_boards, 12) joints
      -> MoveCommand / TrajectoryCommand to every board at once (one thread per port)

and back: PoseRequest on every board -> ``BoardMap.from_boards`` ->
``ArrayGeometry.forward`` -> measured tips.

Safety. Nothing outside 0.005..0.0985 m ever leaves ``hardware.protocol.encode_message``
(the lowest layer); no pose outside the connected workspace leaves ``command`` (this
layer refuses it with ``UnsafeCommandError`` even if the projection let it through).
Any board fault (missing or non-OK ACK, CRC burst, silent board) raises ``HardwareFault``
naming the board; before it is raised every board is sent StopCommand and the array
holds: further commands are refused until ``clear_fault()``.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any
from collections.abc import Callable, Sequence

import numpy as np

from control.array import Array, ObjectStates
from control.kinematics import ArrayGeometry
from control.projection import ProjectionResult, SpanProjection
from hardware.config import BoardMap, load_board_map, load_calibration
from hardware.discovery import discover
from hardware.protocol import (
    BROADCAST_ID, MAX_EXTENSION, MAX_TRAJECTORY_ROWS, MIN_EXTENSION, BoardError, BoardLink,
    UnsafeCommandError, stop_message,
)

__all__ = ["HardwareArray", "HardwareFault", "UnsafeCommandError", "stop_all_ports"]

_EDGE_TOL = 1e-7      # m: IK round-off tolerated at the stroke limits (then clipped)


class HardwareFault(RuntimeError):
    """A board failed; every board was sent StopCommand and the array is holding.

    ``board_id``/``port``: the failing board; ``stop_failures``: id -> error for boards
    that did not acknowledge the stop."""

    def __init__(self, message: str, *, board_id: int | None, port: str | None,
                 stop_failures: dict[int, str]):
        self.board_id = board_id
        self.port = port
        self.stop_failures = stop_failures
        super().__init__(message)


class HardwareArray(Array):
    """The real array (``n_envs == 1``) over one ``BoardLink`` per board.

    links: board id -> link, one per ``board_map`` entry (``connect`` builds them).
    geometry: the array (default ``ArrayGeometry.default()``). projection: callable
    ``tips -> ProjectionResult`` (default ``SpanProjection(geometry)``). tracker: an
    object with ``read_objects() -> ObjectStates`` (e.g. ``hardware.tracking``), or None.
    done_timeout s, poll_interval s: done polling (default from the board map).
    """

    def __init__(self, links: dict[int, BoardLink], board_map: BoardMap,
                 geometry: ArrayGeometry | None = None, *,
                 projection: Callable[[np.ndarray], ProjectionResult] | None = None,
                 tracker: Any = None, done_timeout: float | None = None,
                 poll_interval: float | None = None):
        self.geometry = geometry or ArrayGeometry.default()
        if board_map.n_tips != self.geometry.n_tips:
            raise ValueError(f"board map is for {board_map.n_tips} tips, the array has "
                             f"{self.geometry.n_tips}")
        missing = [b for b in board_map.ids if b not in links]
        if missing:
            raise ValueError(f"no link for board(s) {missing} of {board_map.source}")
        self.board_map = board_map
        self.ids = list(board_map.ids)
        self.links = {b: links[b] for b in self.ids}
        for b, link in self.links.items():
            link.board_id = b
        self.projection = projection or SpanProjection(self.geometry)
        self.tracker = tracker
        self.done_timeout = board_map.serial.done_timeout if done_timeout is None else float(
            done_timeout)
        self.poll_interval = board_map.serial.poll_interval if poll_interval is None else float(
            poll_interval)
        self._pool = ThreadPoolExecutor(max_workers=len(self.ids), thread_name_prefix="board")
        self.fault: HardwareFault | None = None
        self.last_targets: np.ndarray | None = None
        self.last_extensions: np.ndarray | None = None

    # --- construction ---------------------------------------------------------------
    @classmethod
    def connect(cls, geometry: ArrayGeometry | None = None, board_map: BoardMap | None = None,
                *, paths: Sequence[str] | None = None, push_calibration: bool = True,
                **kw) -> "HardwareArray":
        """Discover the boards (VID:PID, or the explicit device ``paths``), check that
        every board of the map answered, push calibrations, return the array."""
        geometry = geometry or ArrayGeometry.default()
        board_map = board_map or load_board_map(n_tips=geometry.n_tips)
        if paths is None:
            pinned = [b.port for b in board_map.boards if b.port]
            paths = pinned if len(pinned) == len(board_map.boards) else None
        found = discover(paths, board_map.serial)
        missing = [b for b in board_map.ids if b not in found.links]
        if missing:
            found.close()
            detail = "; ".join(f"{p}: {e}" for p, e in found.errors.items())
            raise RuntimeError(
                f"board(s) {missing} of {board_map.source} did not answer"
                + (f" ({detail})" if detail else "")
                + f"; found {sorted(found.links)}")
        for extra in set(found.links) - set(board_map.ids):
            found.links.pop(extra).close()
        array = cls(found.links, board_map, geometry, **kw)
        if push_calibration:
            array.push_calibration()
        return array

    # --- concurrency and faults -----------------------------------------------------
    def _all(self, fn: Callable[[int, BoardLink], Any], *, ids: Sequence[int] | None = None
             ) -> dict[int, Any]:
        """Run ``fn(id, link)`` on every board concurrently; on any ``BoardError`` stop
        everything and raise ``HardwareFault``."""
        ids = self.ids if ids is None else list(ids)
        futures = {b: self._pool.submit(fn, b, self.links[b]) for b in ids}
        results, errors = {}, []
        for b, fut in futures.items():
            try:
                results[b] = fut.result()
            except BoardError as exc:
                errors.append(exc)
            except UnsafeCommandError:
                raise                      # nothing was sent: a host-side refusal
            except Exception as exc:       # anything else on a board thread is a fault too
                errors.append(BoardError(f"{type(exc).__name__}: {exc}", board_id=b,
                                         port=self.links[b].name))
        if errors:
            self._fail(errors)
        return results

    def _fail(self, errors: list[BoardError]) -> None:
        first = errors[0]
        failures = self.stop()
        names = ", ".join(f"board {e.board_id}" for e in errors)
        message = (f"{first}; all boards sent StopCommand and holding"
                   + (f" (failed: {names})" if len(errors) > 1 else "")
                   + (f"; stop not acknowledged by {sorted(failures)}" if failures else ""))
        self.fault = HardwareFault(message, board_id=first.board_id, port=first.port,
                                   stop_failures=failures)
        raise self.fault from first

    def _check_ready(self) -> None:
        if self.fault is not None:
            raise HardwareFault(f"array is holding after a fault ({self.fault}); call "
                                f"clear_fault() once it is fixed", board_id=self.fault.board_id,
                                port=self.fault.port, stop_failures=self.fault.stop_failures)

    def clear_fault(self) -> None:
        """Accept commands again after a fault (stale input on every link is dropped)."""
        for link in self.links.values():
            link.discard_input()
        self.fault = None

    # --- Array interface ------------------------------------------------------------
    @property
    def n_envs(self) -> int:
        return 1

    def _as_batch(self, tip_targets: np.ndarray) -> np.ndarray:
        tips = np.asarray(tip_targets, dtype=float)
        n = self.geometry.n_tips
        if tips.shape == (n, 3):
            tips = tips[None]
        if tips.shape != (1, n, 3):
            raise ValueError(f"tip_targets must be (1, {n}, 3) m, got {tips.shape}")
        return tips

    def safe_extensions(self, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project ``tips (..., n_tips, 3)`` m and turn them into extensions
        ``(..., n_tips, 3)`` m; returns (extensions, rho ``(...,)``).

        Refuses (``UnsafeCommandError``) any pose that is, after projection, outside a
        delta's workspace or the connected workspace (a span > eta * s_max)."""
        result = self.projection(tips)
        safe = np.asarray(result.tips, dtype=float)
        geo = self.geometry
        if not np.all(np.isfinite(safe)):
            raise UnsafeCommandError("projected pose is not finite; refusing to send")
        inside = geo.kinematics.in_workspace(geo.to_delta_frame(safe), tol=-_EDGE_TOL)
        if not np.all(inside):
            k = int(np.flatnonzero(~inside.reshape(-1))[0]) % geo.n_tips
            raise UnsafeCommandError(f"tip {k} is outside its delta's workspace; refusing")
        spans = geo.spans(safe)
        limit = geo.config.span_limit * (1 + 1e-9) + 1e-9
        if np.any(spans > limit):
            e = int(np.flatnonzero((spans > limit).reshape(-1))[0]) % len(geo.edges)
            worst = float(spans.max())
            raise UnsafeCommandError(
                f"span {geo.edges[e].tolist()} (worst {worst * 1e3:.2f} mm)"
                f" exceeds the connected-workspace limit {geo.config.span_limit * 1e3:.2f} mm")
        ext = geo.inverse(safe)
        near = (ext >= MIN_EXTENSION - _EDGE_TOL) & (ext <= MAX_EXTENSION + _EDGE_TOL)
        ext = np.where(near, np.clip(ext, MIN_EXTENSION, MAX_EXTENSION), ext)
        return ext, np.asarray(result.rho, dtype=float)

    def command(self, tip_targets: np.ndarray) -> np.ndarray:
        """Send ``(1, n_tips, 3)`` m tip targets as one MoveCommand per board, all boards
        at once; every ACK is checked. Returns rho ``(1,)``. Does not wait for the move
        (see ``wait_done``)."""
        self._check_ready()
        tips = self._as_batch(tip_targets)
        ext, rho = self.safe_extensions(tips)
        joints = self.board_map.to_boards(ext[0])        # (n_boards, 12)
        index = {b: i for i, b in enumerate(self.ids)}
        self._all(lambda b, link: link.move(joints[index[b]]))
        self.last_targets, self.last_extensions = tips, ext
        return rho.reshape(1)

    def command_trajectory(self, tip_path: np.ndarray) -> np.ndarray:
        """Send a path ``(n_steps, n_tips, 3)`` m (1..20 steps) as one TrajectoryCommand
        per board; the boards run through the steps in order. Returns rho ``(n_steps,)``."""
        self._check_ready()
        path = np.asarray(tip_path, dtype=float)
        n = self.geometry.n_tips
        if path.ndim != 3 or path.shape[1:] != (n, 3) or not (
                1 <= path.shape[0] <= MAX_TRAJECTORY_ROWS):
            raise ValueError(f"tip_path must be (1..{MAX_TRAJECTORY_ROWS}, {n}, 3) m, "
                             f"got {path.shape}")
        ext, rho = self.safe_extensions(path)
        joints = self.board_map.to_boards(ext)            # (n_steps, n_boards, 12)
        index = {b: i for i, b in enumerate(self.ids)}
        self._all(lambda b, link: link.trajectory(joints[:, index[b]]))
        self.last_targets, self.last_extensions = path[-1:], ext[-1:]
        return rho

    def wait(self, duration: float) -> None:
        """Hold the current targets for ``duration`` s of wall-clock time."""
        if duration > 0:
            time.sleep(duration)

    def wait_done(self, timeout: float | None = None) -> float:
        """Poll every board's done flag until all are done; returns the time taken (s).
        A board still moving after ``timeout`` s (default ``done_timeout``) is a fault."""
        self._check_ready()
        timeout = self.done_timeout if timeout is None else float(timeout)
        start = time.monotonic()
        pending = list(self.ids)
        while pending:
            # A board answers only once its move is over: allow the whole done timeout.
            left = max(timeout - (time.monotonic() - start), 0.0)
            done = self._all(
                lambda b, link, left=left: link.done(timeout=max(left, link.reply_timeout)),
                ids=pending)
            pending = [b for b in pending if not done[b]]
            if not pending:
                break
            if time.monotonic() - start > timeout:
                err = BoardError(f"move not done after {timeout:g} s",
                                 board_id=pending[0], port=self.links[pending[0]].name)
                self._fail([err])
            time.sleep(self.poll_interval)
        return time.monotonic() - start

    def read_extensions(self) -> np.ndarray:
        """Measured extensions ``(n_tips, 3)`` m (PoseRequest to every board)."""
        self._check_ready()
        poses = self._all(lambda b, link: link.pose())
        return self.board_map.from_boards(np.stack([poses[b] for b in self.ids]))

    def read_tips(self) -> np.ndarray:
        """Measured tips ``(1, n_tips, 3)`` m, array frame (forward kinematics)."""
        return self.geometry.forward(self.read_extensions())[None]

    def read_telemetry(self) -> dict[str, np.ndarray]:
        """``position``/``error`` ``(n_tips, 3)`` m and ``pwm`` ``(n_tips, 3)`` per actuator."""
        self._check_ready()
        tel = self._all(lambda b, link: link.telemetry())
        out = {}
        for key in ("position", "error", "pwm"):
            out[key] = self.board_map.from_boards(np.stack([tel[b][key] for b in self.ids]))
        out["pwm"] = out["pwm"].astype(int)
        return out

    def read_objects(self) -> ObjectStates:
        if self.tracker is not None:
            return self.tracker.read_objects()
        return ObjectStates(position=np.zeros((1, 0, 3)), yaw=np.zeros((1, 0)),
                            lost=np.zeros((1, 0), dtype=bool))

    def stop(self) -> dict[int, str]:
        """StopCommand to every board at once (works in any state, also after a fault).
        Returns id -> error for boards that did not acknowledge (empty: all stopped)."""

        def one(b: int, link: BoardLink):
            try:
                link.discard_input()
                link.stop()
                return None
            except BoardError as exc:
                return str(exc)
            except Exception as exc:      # stop must reach every other board regardless
                return f"board {b} on {link.name}: {type(exc).__name__}: {exc}"

        futures = {b: self._pool.submit(one, b, self.links[b]) for b in self.ids}
        return {b: err for b, f in futures.items() if (err := f.result()) is not None}

    def push_calibration(self) -> list[int]:
        """Load and push each board's calibration file (SetConfigCommand per motor);
        returns the ids that had one."""
        specs = {b.board_id: b for b in self.board_map.boards if b.calibration is not None}
        calibrations = {b: load_calibration(s.calibration, board_id=b) for b, s in specs.items()}

        def push(b: int, link: BoardLink):
            for msg in calibrations[b].messages():
                link.command(msg)

        self._all(push, ids=list(calibrations))
        return sorted(calibrations)

    def close(self) -> None:
        self._pool.shutdown(wait=True)
        for link in self.links.values():
            link.close()

    def __enter__(self) -> "HardwareArray":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stop_all_ports(paths: Sequence[str] | None = None, settings=None, *,
                   timeout: float = 1.0) -> dict[str, str]:
    """Send StopCommand (to the broadcast id 0) on every port, without any configuration
    or discovery state: ``waves hardware stop`` from any state. Returns path -> result
    ('stopped (board N)' or the error)."""
    from concurrent.futures import ThreadPoolExecutor as Pool

    from hardware.config import SerialSettings
    from hardware.discovery import list_board_ports, open_link

    settings = settings or SerialSettings()
    if paths is None:
        paths = list_board_ports(settings.vid, settings.pid)

    def one(path: str) -> tuple[str, str]:
        try:
            link = open_link(path, settings)
        except Exception as exc:
            return path, f"cannot open: {exc}"
        link.ack_timeout = timeout
        try:
            link.discard_input()
            ack = link.command(stop_message(BROADCAST_ID))
            return path, f"stopped (board {ack.id})"
        except BoardError as exc:
            return path, f"FAILED: {exc}"
        finally:
            link.close()

    if not paths:
        return {}
    with Pool(max_workers=min(len(paths), 32)) as pool:
        return dict(pool.map(one, paths))
