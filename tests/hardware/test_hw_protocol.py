"""Framing, CRC, known-answer frames, the safety gate and the frame reader under fuzzing."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware import protocol as P
from hardware.protocol import pb

# --- an independent bit-by-bit CRC-16/CCITT-FALSE (the module uses a table) ----------


def crc_bitwise(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def frame_by_hand(payload_hex: str) -> bytes:
    payload = bytes.fromhex(payload_hex)
    crc = crc_bitwise(payload)
    return (bytes([0xA6]) + struct.pack("<H", len(payload)) + payload
            + struct.pack("<H", crc) + bytes([0xA7]))


def test_crc_check_value():
    assert P.crc16(b"123456789") == 0x29B1
    assert P.crc16(b"") == 0xFFFF          # init, no final xor


@given(st.binary(max_size=300))
def test_crc_matches_bitwise_reference(data):
    assert P.crc16(data) == crc_bitwise(data)


def test_fnv1a_test_vectors_and_board_id():
    assert P.fnv1a32(b"") == 0x811C9DC5
    assert P.fnv1a32(b"a") == 0xE40C292C
    assert P.fnv1a32(b"foobar") == 0xBF9CF968
    serial = bytes(range(16))
    assert P.board_id_from_serial(serial) == P.fnv1a32(serial) & 0x7FFFFFFF
    assert 0 < P.board_id_from_serial(serial) <= 0x7FFFFFFF
    with pytest.raises(ValueError):
        P.board_id_from_serial(b"short")


@given(st.binary(min_size=1, max_size=P.MAX_PAYLOAD))
def test_frame_round_trip(payload):
    frame = P.encode_frame(payload)
    assert frame[0] == 0xA6 and frame[-1] == 0xA7
    assert struct.unpack("<H", frame[1:3])[0] == len(payload)
    assert struct.unpack("<H", frame[-3:-1])[0] == crc_bitwise(payload)
    assert P.decode_frame(frame) == payload
    assert P.FrameReader().feed(frame) == [payload]


def test_decode_frame_rejects_damage():
    frame = bytearray(P.encode_frame(b"\x08\x05"))
    for i, why in [(0, "start"), (-1, "end"), (-2, "CRC"), (3, "CRC")]:
        bad = bytearray(frame)
        bad[i] ^= 0xFF
        with pytest.raises(P.FrameError, match=why):
            P.decode_frame(bytes(bad))
    with pytest.raises(P.FrameError):
        P.decode_frame(bytes([0xA6, 0, 0, 0xFF, 0xFF, 0xA7]))   # LEN = 0 is invalid
    with pytest.raises(P.FrameError):
        P.encode_frame(b"")


# --- known-answer frames, written from the protobuf wire rules by hand ------------------

F005 = struct.pack("<f", 0.05).hex()     # cdcc4c3d


def _floats(values) -> str:
    return b"".join(struct.pack("<f", v) for v in values).hex()


KNOWN = [
    # (message, payload hex) — DeltaMessage{id=1 varint, status=2, joint=3, ack=4}
    (P.move_message(5, [0.05] * 12), "0805" "1a34" "0a32" "0a30" + F005 * 12),
    (P.trajectory_message(5, np.full((2, 12), 0.05)), "0805" "1a64" "1262" "0a60" + F005 * 24),
    (P.reset_message(5), "0805" "1a02" "1a00"),
    (P.stop_message(5), "0805" "1a02" "2200"),
    (P.stop_message(0), "1a02" "2200"),                    # id 0 is the proto3 default
    # SetPwm{motor 3, pwm -100 (sint32 zigzag 199 = c7 01), 250 ms}
    (P.set_pwm_message(7, 3, -100, 250), "0807" "1a0a" "2a08" "0803" "10c701" "18fa01"),
    # SetConfig{motor 2, deadband 0.0005 f32, bias_fwd 40 (zz 80), bias_back 35 (zz 70)}
    (P.set_config_message(7, motor_index=2, deadband=0.0005, bias_fwd=40, bias_back=35),
     "0807" "1a0d" "320b" "0802" "15" + _floats([0.0005]) + "1850" "2046"),
    (P.set_config_message(7), "0807" "1a02" "3200"),       # all absent: all motors, no change
    (P.status_request(9, "pose"), "0809" "1202" "0a00"),
    (P.status_request(9, "done"), "0809" "1202" "1200"),
    (P.status_request(0, "id"), "1202" "2a00"),
    (P.status_request(9, "telemetry"), "0809" "1202" "3a00"),
]


@pytest.mark.parametrize("msg,payload_hex", KNOWN, ids=[P.message_kind(m) + f"@{m.id}"
                                                        for m, _ in KNOWN])
def test_known_answer_frames(msg, payload_hex):
    expected = frame_by_hand(payload_hex)
    assert P.encode_message(msg) == expected
    back = P.decode_message(P.decode_frame(expected))
    assert back == msg


def _reply(build) -> pb.DeltaMessage:
    m = pb.DeltaMessage(id=9)
    build(m)
    return m


REPLIES = [
    (_reply(lambda m: m.status.pose_resp.joint_pos.extend([0.05] * 12)),
     "0809" "1234" "1a32" "0a30" + F005 * 12),
    (_reply(lambda m: setattr(m.status.done_resp, "done", True)), "0809" "1204" "2202" "0801"),
    (_reply(lambda m: setattr(m.status.id_resp, "id", 300)), "0809" "1205" "3203" "08ac02"),
    (_reply(lambda m: (m.status.telemetry_resp.position.extend([0.05] * 12),
                       m.status.telemetry_resp.error.extend([0.05] * 12),
                       m.status.telemetry_resp.pwm.extend([-1] * 12))),
     "0809" "1274" "4272" "0a30" + F005 * 12 + "1230" + F005 * 12 + "1a0c" + "01" * 12),
    (_reply(lambda m: setattr(m.ack, "status", pb.ACK_OK)), "0809" "2200"),
    (_reply(lambda m: setattr(m.ack, "status", pb.ACK_VALIDATION_FAIL)), "0809" "2202" "0801"),
    (_reply(lambda m: setattr(m.ack, "status", pb.ACK_UNKNOWN_COMMAND)), "0809" "2202" "0802"),
]


@pytest.mark.parametrize("msg,payload_hex", REPLIES, ids=[P.message_kind(m) + str(i)
                                                          for i, (m, _) in enumerate(REPLIES)])
def test_known_answer_replies(msg, payload_hex):
    """Board replies: what the firmware sends, parsed by our decoder."""
    frame = frame_by_hand(payload_hex)
    assert P.decode_message(P.FrameReader().feed(frame)[0]) == msg
    assert P.encode_frame(msg.SerializeToString()) == frame


# --- the safety gate ---------------------------------------------------------------------


def test_joint_limits_are_enforced_at_the_encoder():
    ok = np.full(12, 0.05)
    ok[0], ok[1] = P.MIN_EXTENSION, P.MAX_EXTENSION          # the limits themselves pass
    P.encode_message(P.move_message(1, ok))
    for bad_value in (0.0049, 0.0986, -1.0, 1.0, np.nan, np.inf, -np.inf):
        values = ok.copy()
        values[7] = bad_value
        with pytest.raises(P.UnsafeCommandError, match=r"joint_pos\[7\]"):
            P.move_message(1, values)
        # A message built by hand, bypassing the builders, is refused by the encoder.
        raw = pb.DeltaMessage(id=1)
        raw.joint.move.joint_pos.extend(values.tolist())
        with pytest.raises(P.UnsafeCommandError):
            P.encode_message(raw)
    for n in (0, 11, 13, 24):
        raw = pb.DeltaMessage(id=1)
        raw.joint.move.joint_pos.extend([0.05] * n)
        with pytest.raises(P.UnsafeCommandError, match="exactly 12"):
            P.encode_message(raw)
    for rows in (0, 21):
        raw = pb.DeltaMessage(id=1)
        raw.joint.traj.joint_pos.extend([0.05] * (12 * rows))
        with pytest.raises(P.UnsafeCommandError):
            P.encode_message(raw)
    raw = pb.DeltaMessage(id=1)
    raw.joint.traj.joint_pos.extend([0.05] * 13)
    with pytest.raises(P.UnsafeCommandError, match="multiple of 12"):
        P.encode_message(raw)
    for motor, pwm in ((12, 0), (0, 256), (0, -256)):
        raw = pb.DeltaMessage(id=1)
        raw.joint.set_pwm.motor_index = motor
        raw.joint.set_pwm.pwm = pwm
        with pytest.raises(P.UnsafeCommandError):
            P.encode_message(raw)
    with pytest.raises(P.UnsafeCommandError):
        P.set_config_message(1, bias_fwd=256)
    with pytest.raises(P.UnsafeCommandError):
        P.set_config_message(1, deadband=float("nan"))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=12,
                max_size=12))
def test_encoder_never_emits_an_out_of_range_joint(values):
    try:
        frame = P.encode_message(P.move_message(3, values))
    except P.UnsafeCommandError:
        return
    sent = np.array(P.decode_message(P.decode_frame(frame)).joint.move.joint_pos)
    assert np.all(np.isfinite(sent))
    assert np.all(sent >= np.float32(P.MIN_EXTENSION)) and np.all(sent <= np.float32(
        P.MAX_EXTENSION))


# --- the frame reader under fuzzing ------------------------------------------------------

FUZZ = {"hypothesis_streams": 0, "mutation_streams": 0, "bytes": 0, "frames_embedded": 0,
        "frames_recovered": 0, "mutated_anywhere": 0, "exceptions": 0}


def _sample_frames(rng: np.random.Generator, n: int) -> list[bytes]:
    out = []
    for _ in range(n):
        kind = rng.integers(4)
        board = int(rng.integers(0, 2**31))
        if kind == 0:
            m = P.move_message(board, rng.uniform(0.005, 0.0985, 12))
        elif kind == 1:
            m = P.trajectory_message(board, rng.uniform(0.005, 0.0985, (int(rng.integers(1, 21)),
                                                                        12)))
        elif kind == 2:
            m = P.status_request(board, ["pose", "done", "id", "telemetry"][rng.integers(4)])
        else:
            m = P.stop_message(board)
        out.append(P.encode_message(m))
    return out


def _feed_in_chunks(reader: P.FrameReader, data: bytes, cuts: list[int]) -> list[bytes]:
    got, last = [], 0
    for c in sorted(set(cuts)) + [len(data)]:
        got += reader.feed(data[last:c])
        last = c
    return got + reader.flush()


def _is_subsequence(needles: list[bytes], haystack: list[bytes]) -> bool:
    it = iter(haystack)
    return all(any(n == h for h in it) for n in needles)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage=st.lists(st.binary(max_size=200), min_size=1, max_size=6),
       payloads=st.lists(st.binary(min_size=1, max_size=120), min_size=0, max_size=5),
       cuts=st.lists(st.integers(0, 2000), max_size=10))
def test_reader_recovers_every_frame_in_garbage(garbage, payloads, cuts):
    """Garbage (with arbitrary 0xA6/0xA7 bytes) around valid frames: no exception, and
    every valid frame is recovered, in order, however the bytes are chunked."""
    frames = [P.encode_frame(p) for p in payloads]
    stream = b""
    for i, g in enumerate(garbage):
        stream += g
        if i < len(frames):
            stream += frames[i]
    for f in frames[len(garbage):]:
        stream += f
    got = _feed_in_chunks(P.FrameReader(), stream, cuts)
    assert _is_subsequence(payloads, got)
    FUZZ["hypothesis_streams"] += 1
    FUZZ["bytes"] += len(stream)
    FUZZ["frames_embedded"] += len(frames)
    FUZZ["frames_recovered"] += sum(1 for p in payloads if p in got)


def test_reader_seeded_mutation_loop(capsys):
    """A seeded loop: real protocol frames between mutated garbage (bit flips, inserted
    start/end bytes, fake length headers, truncated frames): every intact frame is
    recovered; then mutations anywhere, including inside frames: no exception, no hang,
    and whatever comes out is a CRC-valid payload."""
    rng = np.random.default_rng(20261213)
    n_streams = 8000
    start = time.perf_counter()
    for _ in range(n_streams):
        frames = _sample_frames(rng, int(rng.integers(1, 6)))
        pieces, intact = [], []
        for f in frames:
            junk = bytearray(rng.integers(0, 256, int(rng.integers(0, 80)), dtype=np.uint8))
            for _m in range(int(rng.integers(0, 4))):
                op = rng.integers(4)
                pos = int(rng.integers(0, len(junk) + 1))
                if op == 0:
                    junk[pos:pos] = bytes([0xA6])
                elif op == 1:      # a fake header promising a long payload
                    junk[pos:pos] = bytes([0xA6]) + struct.pack("<H", int(rng.integers(1, 1100)))
                elif op == 2:      # a truncated copy of a real frame
                    junk[pos:pos] = f[: int(rng.integers(1, len(f)))]
                else:
                    junk[pos:pos] = bytes([0xA7])
            pieces += [bytes(junk), f]
            intact.append(P.decode_frame(f))
        stream = b"".join(pieces)
        cuts = rng.integers(0, len(stream) + 1, int(rng.integers(0, 8))).tolist()
        got = _feed_in_chunks(P.FrameReader(), stream, cuts)
        assert _is_subsequence(intact, got)
        FUZZ["mutation_streams"] += 1
        FUZZ["bytes"] += len(stream)
        FUZZ["frames_embedded"] += len(intact)
        FUZZ["frames_recovered"] += sum(1 for p in intact if p in got)
        # Now damage anything, frames included.
        bad = bytearray(stream)
        for _m in range(int(rng.integers(1, 10))):
            pos = int(rng.integers(0, len(bad)))
            op = rng.integers(3)
            if op == 0:
                bad[pos] ^= 1 << int(rng.integers(8))
            elif op == 1:
                del bad[pos]
            else:
                bad[pos:pos] = rng.integers(0, 256, int(rng.integers(1, 20)), dtype=np.uint8
                                            ).tobytes()
        try:
            out = _feed_in_chunks(P.FrameReader(), bytes(bad), cuts)
        except Exception:  # pragma: no cover - the property under test
            FUZZ["exceptions"] += 1
            raise
        for p in out:
            assert P.decode_frame(P.encode_frame(p)) == p and 1 <= len(p) <= P.MAX_PAYLOAD
        FUZZ["mutated_anywhere"] += 1
    elapsed = time.perf_counter() - start
    assert elapsed < 60.0
    with capsys.disabled():
        print(f"\nFUZZ frame reader: hypothesis streams {FUZZ['hypothesis_streams']}, "
              f"seeded mutation streams {FUZZ['mutation_streams']} (+{FUZZ['mutated_anywhere']}"
              f" damaged anywhere), {FUZZ['bytes']} bytes, frames embedded "
              f"{FUZZ['frames_embedded']}, recovered {FUZZ['frames_recovered']}, "
              f"exceptions {FUZZ['exceptions']} ({elapsed:.1f} s)")
    assert FUZZ["frames_recovered"] == FUZZ["frames_embedded"]


# --- BoardLink never hangs -----------------------------------------------------------------


class FakePort:
    """A serial port double: ``script`` yields the bytes each read returns."""

    def __init__(self, source):
        self.source = source
        self.timeout = 0.02
        self.written = bytearray()
        self.in_waiting = 0

    def read(self, n):
        data = self.source(n)
        if not data:
            time.sleep(self.timeout)
        return data

    def write(self, data):
        self.written += data
        return len(data)


def test_link_gives_up_on_endless_garbage():
    rng = np.random.default_rng(1)
    port = FakePort(lambda n: bytes(rng.integers(0, 0xA6, 64, dtype=np.uint8)))  # no 0xA6
    link = P.BoardLink(port, name="fake", board_id=3, ack_timeout=5.0)
    t = time.perf_counter()
    with pytest.raises(P.BoardError, match="board 3 on fake: no valid frame in"):
        link.stop()
    assert time.perf_counter() - t < 2.0         # bounded hunt, well before the timeout


def test_link_times_out_on_a_silent_port():
    link = P.BoardLink(FakePort(lambda n: b""), name="fake", board_id=4, ack_timeout=0.2)
    t = time.perf_counter()
    with pytest.raises(P.AckTimeoutError, match="board 4 on fake: no ack to joint.stop"):
        link.stop()
    with pytest.raises(P.BoardSilentError, match="board 4 on fake"):
        link.pose()
    assert time.perf_counter() - t < 1.0


def test_link_raises_on_crc_burst():
    good = bytearray(P.encode_frame(pb.DeltaMessage(id=4, ack=pb.CommandAck()).SerializeToString()))
    good[-2] ^= 0xFF
    port = FakePort(lambda n: bytes(good))
    link = P.BoardLink(port, name="fake", board_id=4, ack_timeout=5.0, crc_burst=3)
    with pytest.raises(P.CrcBurstError, match="board 4 on fake: 3 consecutive frames failed"):
        link.stop()


def test_payload_with_start_and_end_bytes_is_read_by_length():
    """A payload that itself contains 0xA6/0xA7 and even a whole inner frame is one frame."""
    inner = P.encode_frame(b"\x01\x02")
    payload = b"\xa6\xa7" + inner + b"\xa7\xa6"
    frame = P.encode_frame(payload)
    assert P.FrameReader().feed(b"\xa7\xa6\x01" + frame) == [payload]
    # A real move whose float bytes contain 0xA6: value chosen so its float32 has one.
    value = struct.unpack("<f", bytes([0xA6, 0xA7, 0x4C, 0x3D]))[0]
    assert P.MIN_EXTENSION < value < P.MAX_EXTENSION
    msg = P.move_message(0xA6, [value] * 12)
    wire = P.encode_message(msg)
    assert wire[3:-3].count(0xA6) >= 12
    got = P.FrameReader().feed(wire)
    assert len(got) == 1 and P.decode_message(got[0]) == msg
