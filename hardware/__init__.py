"""Drive the real membrane-coupled delta array and track objects with cameras.

Modules (paper section 3, Materials and Methods; wire format in HARDWARE_PROTOCOL.md):

``protocol``   framing (CRC-16/CCITT-FALSE), the protobuf messages (``delta_array.proto``
               compiled to ``delta_array_pb2``; ``regen_proto.sh`` regenerates it), the
               safety gate on every joint value, and ``BoardLink`` (one board, one port).
``config``     ``assets/hardware/boards.toml`` (board map, serial settings) and the
               per-board calibration JSON files.
``discovery``  find boards by USB VID:PID (or explicit device paths) and whoami.
``array``      ``HardwareArray``: the ``control.array.Array`` over 16 boards.
``emulator``   a firmware-like board on a pseudo-terminal, with fault injection.
``tracking``   AprilTag 36h11 + image-moments tracking, array frame from static tags,
               multi-camera triangulation; ``render`` makes synthetic test images.
``cli``        ``waves hardware ...``.

Importing ``hardware`` is light; OpenCV and pyserial load where they are used.
"""
