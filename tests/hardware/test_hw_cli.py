"""`waves hardware ...` against emulated boards, and the `emulate` server as a process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import serial

from control.cli import main as waves
from hardware import protocol as P


@pytest.mark.parametrize("cmd,expect", [
    (["discover"], "board id"),
    (["status"], "16 boards"),
    (["neutral"], "neutral: done"),
    (["calibrate"], "calibration pushed to 1 board(s)"),
    (["stop"], "stopped (board"),
    (["wave", "--duration", "1.0", "--rate", "5"], "steps in"),
])
def test_every_command_runs_against_16_emulated_boards(cmd, expect, capsys):
    assert waves(["hardware", "--emulate", *cmd]) == 0
    out = capsys.readouterr().out
    assert expect in out
    if cmd == ["discover"]:
        assert len([ln for ln in out.splitlines() if "/dev/" in ln]) == 16
    if cmd == ["stop"]:
        assert out.count("stopped (board") == 16
    if cmd[0] == "wave":
        rate = float(out.split(" Hz")[0].split("= ")[-1])
        assert rate > 4.5


def test_hardware_import_is_light():
    code = ("import sys, control.cli as c; c.build_parser(only='hardware'); "
            "print(any(m in sys.modules for m in ('cv2', 'torch', 'warp', 'serial')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_emulate_serves_boards_to_another_program():
    proc = subprocess.Popen([sys.executable, "-m", "control.cli", "hardware", "emulate",
                             "--boards", "3"], stdout=subprocess.PIPE, text=True)
    try:
        lines = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline().strip()
            if not line:
                continue
            if line == "READY":
                break
            lines.append(line)
        assert len(lines) == 3
        for line in lines:
            board_id, path = line.split()
            port = serial.Serial(path, 57600, timeout=0.02)    # opened like a real board
            link = P.BoardLink(port, name=path, ack_timeout=2.0)
            assert link.whoami() == int(board_id)
            link.move([0.04] * 12)
            assert link.done(timeout=2.0)
            link.close()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)


def test_wave_heading_is_in_degrees_like_the_other_clis(monkeypatch, capsys):
    """`waves hardware wave --heading 90` runs the wave along +y (pi/2 rad), as
    `waves field --heading 90` does."""
    import numpy as np

    from hardware import cli as hw_cli

    seen = {}
    real = hw_cli.wave_displacement

    def spy(geometry, **kw):
        seen.update(kw)
        return real(geometry, **kw)

    monkeypatch.setattr(hw_cli, "wave_displacement", spy)
    assert waves(["hardware", "--emulate", "wave", "--heading", "90", "--duration", "0.4",
                  "--rate", "5"]) == 0
    assert seen["heading"] == pytest.approx(np.pi / 2)
