"""``waves hardware ...``: drive the real array (or 16 emulated boards) and track objects.

Commands::

    waves hardware discover              list the boards that answer (id, port)
    waves hardware status                measured tips and telemetry per board (mm)
    waves hardware neutral               move every tip to its neutral pose
    waves hardware wave [...]            closed-loop travelling wave at --rate Hz
    waves hardware calibrate             push every board's calibration JSON
    waves hardware stop                  StopCommand to every port (works from any state)
    waves hardware emulate --boards N    serve N emulated boards on pseudo-terminals
    waves hardware track --camera N | --images DIR   print tracked poses

``--emulate`` (before the command) runs any of them against emulated boards, one per
entry of the board map (16 for the paper's array). ``--ports`` gives explicit device
paths instead of USB VID:PID discovery (e.g. the paths ``emulate`` printed).
Lengths print in mm; options are SI (m, s, Hz) as their help says.
"""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["add_arguments", "run", "wave_displacement"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--emulate", action="store_true",
                        help="run the command against emulated boards (one per board-map entry)")
    parser.add_argument("--config", default=None,
                        help="board map TOML (path; default assets/hardware/boards.toml)")
    parser.add_argument("--array", default=None,
                        help="array geometry TOML (path; default assets/array.toml)")
    parser.add_argument("--ports", default=None, type=lambda v: [p for p in v.split(",") if p],
                        help="comma-separated serial device paths (paths) instead of "
                        "VID:PID discovery")
    parser.add_argument("--ack-timeout", type=float, default=None,
                        help="ACK and reply timeout (s; default from the board map, 6 s)")
    sub = parser.add_subparsers(dest="hw_command", metavar="CMD")
    sub.add_parser("discover", help="list the boards that answer a whoami (id, port)")
    sub.add_parser("status", help="print measured tips (mm) and telemetry per board")
    sub.add_parser("neutral", help="move every tip to its neutral pose and wait until done")
    wave = sub.add_parser("wave", help="run a travelling wave closed-loop at --rate Hz")
    wave.add_argument("--height", type=float, default=0.01,
                      help="stroke height, peak to peak (m)")
    wave.add_argument("--length", type=float, default=0.006,
                      help="stroke length along the heading, peak to peak (m)")
    wave.add_argument("--wavelength", type=float, default=0.15, help="wavelength (m)")
    wave.add_argument("--heading", type=float, default=0.0,
                      help="wave heading (degrees from the array x axis, as in waves field "
                           "and waves sim)")
    wave.add_argument("--frequency", type=float, default=0.5, help="stroke frequency (Hz)")
    wave.add_argument("--duration", type=float, default=4.0, help="run time (s)")
    wave.add_argument("--rate", type=float, default=5.0, help="control rate (Hz)")
    sub.add_parser("calibrate", help="push every board's calibration JSON (SetConfigCommand)")
    sub.add_parser("stop", help="send StopCommand on every port, whatever the state")
    emu = sub.add_parser("emulate", help="serve emulated boards on pseudo-terminals until "
                         "interrupted; prints '<board id> <device path>' per board, then READY")
    emu.add_argument("--boards", type=int, default=None,
                     help="number of boards (count; default: one per board-map entry)")
    emu.add_argument("--time-constant", type=float, default=None,
                     help="motor first-order time constant (s; default from array.toml)")
    emu.add_argument("--drop-rate", type=float, default=0.0,
                     help="fault: probability of dropping each frame (fraction)")
    emu.add_argument("--corrupt-rate", type=float, default=0.0,
                     help="fault: probability of a corrupted reply CRC (fraction)")
    emu.add_argument("--garbage-rate", type=float, default=0.0,
                     help="fault: probability of garbage bytes before a reply (fraction)")
    emu.add_argument("--ack-delay", type=float, default=0.0, help="fault: ACK delay (s)")
    emu.add_argument("--seed", type=int, default=0, help="fault random seed (integer)")
    track = sub.add_parser("track", help="print tracked object poses (mm, deg)")
    src = track.add_mutually_exclusive_group(required=True)
    src.add_argument("--camera", type=int, default=None, help="camera index (OpenCV device)")
    src.add_argument("--images", default=None, help="directory of recorded frames (path)")
    track.add_argument("--tracking", default=None,
                       help="tracking TOML (path; default assets/hardware/tracking.toml)")
    track.add_argument("--frames", type=int, default=0,
                       help="stop after this many frames (count; 0 = all / until interrupted)")


def wave_displacement(geometry, *, height: float, length: float, wavelength: float,
                      heading: float, frequency: float):
    """A travelling wave ``t (s) -> (n_tips, 3)`` m displacement.

    Uses ``control.fields`` (CyclicField with an elliptical stroke along the heading and
    a travelling-wave phase field, paper 'Cyclic fields') when that module is present;
    otherwise the same wave written out: delta i follows an ellipse of
    ``length`` x ``height`` along d_hat with phase ``k . p_i``.
    """
    import numpy as np

    try:
        from control import fields
    except ImportError:
        fields = None
    if fields is not None:
        field = fields.CyclicField(
            stroke=fields.EllipticalStroke(per_cycle_displacement=length, height=height),
            directions=fields.DirectionField(direction=(np.cos(heading), np.sin(heading))),
            phase=fields.PhaseField.travelling_wave(geometry, heading=heading,
                                                    wavelength=wavelength),
            frequency=frequency)
        return lambda t: field.displacement(geometry, t), "control.fields.CyclicField"
    d = np.array([np.cos(heading), np.sin(heading)])
    phase = (2 * np.pi / wavelength) * (geometry.lattice_xy @ d)

    def disp(t: float):
        psi = 2 * np.pi * frequency * t + phase
        a = -0.5 * length * np.cos(psi)
        z = 0.5 * height * np.sin(psi)
        return np.concatenate([a[:, None] * d, z[:, None]], axis=-1)

    return disp, "built-in travelling wave"


def _load(args):
    from control.kinematics import ArrayGeometry
    from hardware.config import load_board_map

    geometry = ArrayGeometry.default() if args.array is None else ArrayGeometry.from_file(
        args.array)
    board_map = load_board_map(args.config, n_tips=geometry.n_tips)
    if args.ack_timeout is not None:
        board_map = board_map.with_timeouts(args.ack_timeout)
    return geometry, board_map


def _emulators(geometry, board_map, n_boards=None, **kw):
    from hardware.emulator import EmulatorBank

    cfg = geometry.config
    kw.setdefault("time_constant", cfg.servo_time_constant)
    kw.setdefault("initial", cfg.neutral_extension)
    if n_boards is None:
        return EmulatorBank(ids=board_map.ids, **kw)
    ids = board_map.ids[:n_boards] if n_boards <= len(board_map.ids) else None
    return EmulatorBank(n_boards, ids=ids, **kw)


def run(args: argparse.Namespace) -> int:
    cmd = args.hw_command
    if cmd is None:
        print("waves hardware: give a command (discover, status, neutral, wave, calibrate, "
              "stop, emulate, track); see --help", file=sys.stderr)
        return 2
    if cmd == "track":
        return _track(args)
    geometry, board_map = _load(args)
    if cmd == "emulate":
        return _serve(args, geometry, board_map)
    bank = None
    paths = args.ports
    if args.emulate:
        bank = _emulators(geometry, board_map).start()
        paths = list(bank.devices.values())
    try:
        return _COMMANDS[cmd](args, geometry, board_map, paths)
    finally:
        if bank is not None:
            bank.close()


def _serve(args, geometry, board_map) -> int:
    from hardware.emulator import Faults

    faults = Faults(drop_rate=args.drop_rate, corrupt_rate=args.corrupt_rate,
                    garbage_rate=args.garbage_rate, ack_delay=args.ack_delay, seed=args.seed)
    kw = {"faults": faults}
    if args.time_constant is not None:
        kw["time_constant"] = args.time_constant
    bank = _emulators(geometry, board_map, args.boards, **kw).start()
    try:
        for board_id, path in bank.devices.items():
            print(f"{board_id} {path}")
        print("READY", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        bank.close()
    return 0


def _discover(args, geometry, board_map, paths) -> int:
    from hardware.discovery import discover

    found = discover(paths, board_map.serial)
    try:
        print(f"{'board id':>12}  port")
        for board_id, link in sorted(found.links.items()):
            known = "" if board_id in board_map.ids else "  (not in the board map)"
            print(f"{board_id:>12}  {link.name}{known}")
        for path, error in found.errors.items():
            print(f"{'-':>12}  {path}: {error}")
        missing = [b for b in board_map.ids if b not in found.links]
        if missing:
            print(f"missing from {board_map.source}: {missing}")
        return 0 if not missing else 1
    finally:
        found.close()


def _connect(geometry, board_map, paths, **kw):
    from hardware.array import HardwareArray

    return HardwareArray.connect(geometry, board_map, paths=paths, **kw)


def _status(args, geometry, board_map, paths) -> int:
    import numpy as np

    with _connect(geometry, board_map, paths, push_calibration=False) as array:
        tips = array.read_tips()[0]
        tel = array.read_telemetry()
        dz = (tips[:, 2] - geometry.neutral_tips[:, 2]) * 1e3
        print(f"{len(array.ids)} boards; tip height above neutral (mm): min {dz.min():.2f} "
              f"max {dz.max():.2f}")
        print(f"{'board id':>12}  {'tips':<16} {'max |err| mm':>12} {'max |pwm|':>9}")
        for spec in board_map.boards:
            t = list(spec.tips)
            err = np.nanmax(np.abs(tel["error"][t])) * 1e3
            pwm = int(np.nanmax(np.abs(tel["pwm"][t])))
            print(f"{spec.board_id:>12}  {str(t):<16} {err:12.3f} {pwm:9d}")
    return 0


def _neutral(args, geometry, board_map, paths) -> int:
    import numpy as np

    with _connect(geometry, board_map, paths) as array:
        array.command(array.neutral_targets())
        took = array.wait_done()
        err = np.abs(array.read_tips() - array.neutral_targets()).max() * 1e3
        print(f"neutral: done in {took:.2f} s, max tip error {err:.3f} mm")
    return 0


def _wave(args, geometry, board_map, paths) -> int:
    import numpy as np

    if args.rate <= 0 or args.duration <= 0:
        print("--rate (Hz) and --duration (s) must be > 0", file=sys.stderr)
        return 2
    disp, source = wave_displacement(geometry, height=args.height, length=args.length,
                                     wavelength=args.wavelength,
                                     heading=float(np.radians(args.heading)),
                                     frequency=args.frequency)
    period = 1.0 / args.rate
    with _connect(geometry, board_map, paths) as array:
        neutral = array.neutral_targets()
        steps = int(round(args.duration * args.rate))
        start = time.monotonic()
        errs, rhos = [], []
        try:
            for i in range(steps):
                t = i * period
                target = neutral + disp(t)[None]
                rhos.append(float(array.command(target)[0]))
                measured = array.read_tips()
                errs.append(float(np.abs(measured - target).max()))
                sleep = start + (i + 1) * period - time.monotonic()
                if sleep > 0:
                    array.wait(sleep)
        except KeyboardInterrupt:
            failures = array.stop()
            print("interrupted: StopCommand sent to every board"
                  + (f" (not acknowledged by {sorted(failures)})" if failures else ""))
            return 130
        elapsed = time.monotonic() - start
        array.command(neutral)
        array.wait_done()
    print(f"wave ({source}): {steps} steps in {elapsed:.2f} s = {steps / elapsed:.2f} Hz "
          f"(target {args.rate:g} Hz); min rho {min(rhos):.3f}; max tip lag "
          f"{max(errs) * 1e3:.2f} mm")
    return 0


def _calibrate(args, geometry, board_map, paths) -> int:
    with _connect(geometry, board_map, paths, push_calibration=False) as array:
        pushed = array.push_calibration()
    print(f"calibration pushed to {len(pushed)} board(s): {pushed}")
    return 0


def _stop(args, geometry, board_map, paths) -> int:
    from hardware.array import stop_all_ports

    results = stop_all_ports(paths, board_map.serial,
                             timeout=min(board_map.serial.ack_timeout, 2.0))
    if not results:
        print("no board ports found (check USB, or give --ports)")
        return 1
    for path, result in results.items():
        print(f"{path}: {result}")
    return 0 if all(not r.startswith(("FAILED", "cannot")) for r in results.values()) else 1


def _track(args) -> int:
    from hardware.tracking import iter_frames, load_tracking_config, make_tracker

    cfg = load_tracking_config(args.tracking)
    tracker = make_tracker(cfg)
    print(f"{'frame':>6} {'object':<10} {'x mm':>8} {'y mm':>8} {'z mm':>8} {'yaw deg':>8}  "
          f"state")
    n = 0
    try:
        for frames in iter_frames(camera=args.camera, images=args.images,
                                  n_cameras=len(cfg.cameras)):
            poses = tracker.update(frames)
            for name, pose in poses.items():
                if pose.lost:
                    print(f"{n:6d} {name:<10} {'-':>8} {'-':>8} {'-':>8} {'-':>8}  lost")
                else:
                    x, y, z = pose.position * 1e3
                    print(f"{n:6d} {name:<10} {x:8.1f} {y:8.1f} {z:8.1f} "
                          f"{pose.yaw * 57.29577951308232:8.1f}  {pose.source}")
            n += 1
            if args.frames and n >= args.frames:
                break
    except KeyboardInterrupt:
        pass
    return 0


_COMMANDS = {"discover": _discover, "status": _status, "neutral": _neutral, "wave": _wave,
             "calibrate": _calibrate, "stop": _stop}
