"""Find the boards: list USB serial ports by VID:PID, open each, ask who is there.

Boards are addressed by id, never by port name: ``discover`` opens each candidate port
(pyserial ``serial.Serial(path)``), sends a whoami (``id_req`` to the broadcast id 0)
and keys the links by the id each board answers. Real boards are found by USB
VID:PID (``list_board_ports``, which opens nothing); emulated boards (pseudo-terminals
have no VID:PID) are found the same way from explicit device paths.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from collections.abc import Sequence

from hardware.config import SerialSettings
from hardware.protocol import BoardError, BoardLink

__all__ = ["list_board_ports", "open_link", "discover", "Discovery"]


def list_board_ports(vid: int = 0x239A, pid: int = 0x800B) -> list[str]:
    """Device paths of the USB serial ports whose VID:PID match (sorted; none opened)."""
    from serial.tools import list_ports

    return sorted(p.device for p in list_ports.comports() if p.vid == vid and p.pid == pid)


def open_link(path: str, settings: SerialSettings | None = None, *,
              board_id: int | None = None) -> BoardLink:
    """Open one port (pyserial) at the configured baud rate and wrap it in a ``BoardLink``."""
    import serial

    settings = settings or SerialSettings()
    port = serial.Serial(path, baudrate=settings.baud, timeout=0.02, write_timeout=2.0)
    return BoardLink(port, name=path, board_id=board_id, ack_timeout=settings.ack_timeout,
                     reply_timeout=settings.reply_timeout, crc_burst=settings.crc_burst)


@dataclass
class Discovery:
    """``links``: id -> open link; ``errors``: path -> why that port gave no board."""

    links: dict[int, BoardLink] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)

    def close(self) -> None:
        for link in self.links.values():
            link.close()


def discover(paths: Sequence[str] | None = None, settings: SerialSettings | None = None, *,
             whoami_timeout: float | None = None) -> Discovery:
    """Open every port in ``paths`` (default: ``list_board_ports`` by the configured
    VID:PID) concurrently, whoami each, and key the answering boards by id.

    ``whoami_timeout`` s (default: the reply timeout). Ports that fail to open or do not
    answer are reported in ``errors``; two ports answering the same id is an error for
    the second one.
    """
    settings = settings or SerialSettings()
    if paths is None:
        paths = list_board_ports(settings.vid, settings.pid)
    paths = list(paths)
    result = Discovery()

    def probe(path: str):
        try:
            link = open_link(path, settings)
        except Exception as exc:  # serial.SerialException, OSError
            return path, None, f"cannot open: {exc}"
        if whoami_timeout is not None:
            saved = link.reply_timeout
            link.reply_timeout = whoami_timeout
        try:
            link.discard_input()
            link.whoami()
        except BoardError as exc:
            link.close()
            return path, None, str(exc)
        if whoami_timeout is not None:
            link.reply_timeout = saved
        return path, link, None

    if not paths:
        return result
    with ThreadPoolExecutor(max_workers=min(len(paths), 32)) as pool:
        for path, link, error in pool.map(probe, paths):
            if link is None:
                result.errors[path] = error
            elif link.board_id in result.links:
                result.errors[path] = (f"board {link.board_id} already answered on "
                                       f"{result.links[link.board_id].name}")
                link.close()
            else:
                result.links[link.board_id] = link
    return result
