"""The serial bridge protocol: encoding, CRC, and the streaming parser's recovery."""

from __future__ import annotations

import contextlib
import os
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import bridge
from shared.bridge import (
    BadCrcError,
    BadLengthError,
    BadSyncError,
    BadTextError,
    BridgeError,
    FrameParser,
    HeartbeatFrame,
    JoystickFrame,
    MotorDemandFrame,
    MotorStateFrame,
    TruncatedError,
    UnknownTypeError,
    crc16,
    decode_frame,
    decode_text,
    encode,
    encode_joystick,
    encode_text,
)

FUZZ = int(os.environ.get("FORCEFIELD_FUZZ_EXAMPLES", "300"))
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE the long way, one bit at a time (independent of binascii)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def raw_frame(ftype: int, payload: bytes, seq: int = 0, length: int | None = None) -> bytes:
    """A binary frame with a correct CRC, whatever its type and length field say."""
    n = len(payload) if length is None else length
    body = bytes([ftype, n]) + struct.pack("<H", seq) + payload
    return b"\xaa\x55" + body + crc16(body).to_bytes(2, "big")


# ---------------------------------------------------------------- strategies

seqs = st.integers(0, 0xFFFF)
axis = st.integers(-32767, 32767)
mm = st.integers(-32768, 32767)
u8 = st.integers(0, 0xFF)

frames = st.one_of(
    st.builds(
        lambda s, x, y, b: JoystickFrame(s, x / 32767, y / 32767, b),
        seqs,
        axis,
        axis,
        st.integers(0, 0xFFFF),
    ),
    st.builds(lambda s, a, b, f: MotorDemandFrame(s, a / 1000, b / 1000, f), seqs, mm, mm, u8),
    st.builds(lambda s, a, b, f: MotorStateFrame(s, a / 1000, b / 1000, f), seqs, mm, mm, u8),
    st.builds(HeartbeatFrame, seqs, st.integers(0, 0xFFFFFFFF)),
)
# garbage that cannot hold or complete a sync pair (no AA, no 55)
garbage = st.binary(max_size=60).map(lambda b: bytes(c for c in b if c not in (0xAA, 0x55)))


# ---------------------------------------------------------------- CRC and the worked example


def test_crc_is_ccitt_false_check_value() -> None:
    # The catalogue check value of CRC-16/CCITT-FALSE for ASCII "123456789" is 0x29B1.
    assert crc16(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


def test_worked_example_frame() -> None:
    # JOYSTICK, seq 7, x = 0 (centre), y = 0.5 (half forward), button 0 pressed.
    # y: round(0.5 * 32767) = round(16383.5) = 16384 = 0x4000 -> bytes 00 40 (little-endian)
    # header: AA 55 | type 01 | length 06 | seq 07 00
    # payload: x 00 00 | y 00 40 | buttons 01 00
    # CRC over 01 06 07 00 00 00 00 40 01 00 (bit by bit below) = 0x3D70, sent 3D 70.
    frame = encode_joystick(7, 0.0, 0.5, 1)
    assert frame.hex(" ") == "aa 55 01 06 07 00 00 00 00 40 01 00 3d 70"
    assert crc_bitwise(bytes.fromhex("01 06 07 00 00 00 00 40 01 00")) == 0x3D70
    # CRC sent high byte first: the CRC over type..crc is zero (the residue).
    assert crc_bitwise(frame[2:]) == 0
    assert decode_frame(frame) == JoystickFrame(7, 0.0, 16384 / 32767, 1)


def test_worked_example_text_line() -> None:
    line = encode_text(JoystickFrame(7, 0.0, 0.5, 1))
    assert line == b"J,7,0,16384,1*69C3\n"
    assert crc_bitwise(b"J,7,0,16384,1") == 0x69C3
    assert decode_text(line) == decode_frame(encode_joystick(7, 0.0, 0.5, 1))


# ---------------------------------------------------------------- round trips


@SETTINGS
@given(frames)
def test_round_trip_every_frame_type_binary_and_text(frame: bridge.Frame) -> None:
    data = encode(frame)
    assert decode_frame(data) == frame
    assert encode(decode_frame(data)) == data
    assert decode_text(encode_text(frame)) == frame
    assert FrameParser().feed(data + encode_text(frame)) == [frame, frame]


def test_quantisation_and_limits() -> None:
    # joystick axes clamp to [-1, 1]; -32768 on the wire reads as -1.0
    assert decode_frame(encode_joystick(0, 1.5, -2.0)) == JoystickFrame(0, 1.0, -1.0, 0)
    assert decode_frame(raw_frame(1, struct.pack("<hhH", -32768, 0, 0))).x == -1.0
    # speeds go as int16 mm/s: 0.1234 m/s -> 123 mm/s
    assert decode_frame(bridge.encode_motor_demand(1, 0.1234, -0.5)).left == 0.123
    with pytest.raises(BadLengthError, match="int16"):
        bridge.encode_motor_demand(1, 40.0, 0.0)
    with pytest.raises(BadLengthError, match="finite"):
        bridge.encode_joystick(1, float("nan"), 0.0)
    with pytest.raises(BadLengthError, match="seq"):
        encode(HeartbeatFrame(70000))


# ---------------------------------------------------------------- single-frame errors


def test_decode_frame_errors_are_typed_and_say_what() -> None:
    good = encode_joystick(3, 0.1, 0.2)
    assert issubclass(BridgeError, ValueError)
    with pytest.raises(BadSyncError, match="sync"):
        decode_frame(b"\x00" + good[1:])
    with pytest.raises(TruncatedError, match="13 of 14"):
        decode_frame(good[:-1])
    with pytest.raises(BadLengthError, match="after the CRC"):
        decode_frame(good + b"\x00")
    bad = bytearray(good)
    bad[8] ^= 0x01
    with pytest.raises(BadCrcError, match="seq 3"):
        decode_frame(bytes(bad))
    with pytest.raises(UnknownTypeError, match="0x7f"):
        decode_frame(raw_frame(0x7F, b"\x01\x02"))
    with pytest.raises(BadLengthError, match="expected 6"):
        decode_frame(raw_frame(bridge.JOYSTICK, b"\x00" * 4))
    with pytest.raises(BadLengthError, match="> 32"):
        decode_frame(raw_frame(0x10, b"\x00" * 40))


def test_decode_text_errors() -> None:
    with pytest.raises(BadCrcError):
        decode_text(b"J,7,0,16384,1*69C4\n")
    with pytest.raises(BadTextError):
        decode_text(b"J,7,0,16384,1\n")  # no CRC
    with pytest.raises(BadTextError):
        decode_text(b"J,7,0,1\xff,1*69C3\n")
    body = b"J,7,0,16384"  # one field short
    with pytest.raises(BadLengthError, match="J takes 3"):
        decode_text(body + b"*" + f"{crc16(body):04X}".encode() + b"\n")
    body = b"J,7,0,40000,0"  # y beyond int16
    with pytest.raises(BadLengthError, match="out of range"):
        decode_text(body + b"*" + f"{crc16(body):04X}".encode())
    # CR LF endings and lower-case hex are accepted
    assert decode_text(b"J,7,0,16384,1*69c3\r\n") == decode_text(b"J,7,0,16384,1*69C3")


# ---------------------------------------------------------------- the stream parser


@SETTINGS
@given(garbage, st.lists(st.tuples(frames, st.booleans(), garbage), max_size=6), st.data())
def test_parser_resynchronises_after_garbage(
    lead: bytes, items: list[tuple[bridge.Frame, bool, bytes]], data: st.DataObject
) -> None:
    stream = bytearray(lead)
    want = []
    for frame, as_text, junk in items:
        stream += encode_text(frame) if as_text else encode(frame)
        stream += junk
        want.append(frame)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=5)))
    parser = FrameParser()
    got = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        got += parser.feed(bytes(stream[a:b]))
    assert got == want
    c = parser.counters
    assert c["frames"] == len(want)
    assert c["resync_bytes"] + parser.pending + sum(
        len(encode_text(f) if t else encode(f)) for f, t, _ in items
    ) == len(stream)


def test_bad_crc_rejected_and_counted() -> None:
    a, b, c = (encode_joystick(i, 0.1 * i, -0.1 * i) for i in (1, 2, 3))
    bad = bytearray(b)
    bad[9] ^= 0x10  # flip one payload bit of the middle frame
    parser = FrameParser()
    assert parser.feed(a + bytes(bad) + c) == [decode_frame(a), decode_frame(c)]
    assert parser.counters["bad_crc"] == 1
    assert parser.counters["frames"] == 2
    assert parser.counters["resync_bytes"] == len(bad)
    # the text form too
    assert parser.feed(b"J,9,0,16384,1*69C3\n") == []
    assert parser.counters["bad_crc"] == 2


@SETTINGS
@given(frames, frames, st.data())
def test_any_single_byte_corruption_is_rejected(
    frame: bridge.Frame, after: bridge.Frame, data: st.DataObject
) -> None:
    raw = bytearray(encode(frame))
    pos = data.draw(st.integers(2, len(raw) - 1))
    raw[pos] ^= data.draw(st.integers(1, 255))
    parser = FrameParser()
    # the corrupted frame never decodes (CRC-16 catches every error burst up to 16 bits)
    assert parser.feed(bytes(raw) + encode(after)) == [after]
    c = parser.counters
    assert c["bad_crc"] + c["bad_length"] + c["truncated"] + c["unknown_type"] >= 1


def test_truncated_frames() -> None:
    a = encode_joystick(1, 0.3, 0.4, 2)
    b = bridge.encode_motor_state(2, 0.5, 0.6)
    for k in range(1, len(a)):
        parser = FrameParser()
        assert parser.feed(a[:k] + b) == [decode_frame(b)], k
        if k >= 4:  # header (with length) complete: cut short by the next frame
            assert parser.counters["truncated"] == 1, k
    # text: a line cut short by the next line
    parser = FrameParser()
    line = encode_text(JoystickFrame(5, 0.0, 0.5))
    assert parser.feed(line[:9] + line) == [decode_text(line)]
    assert parser.counters["truncated"] == 1
    # a partial frame when the stream stops (reset on reconnect) counts too
    parser = FrameParser()
    assert parser.feed(a[:8]) == []
    assert parser.pending == 8
    parser.reset()
    assert parser.counters["truncated"] == 1 and parser.pending == 0


def test_unknown_type_and_bad_length_skipped() -> None:
    good = encode_joystick(4, 0.0, 0.0)
    parser = FrameParser()
    stream = raw_frame(0x42, b"\x01\x02\x03") + good
    stream += raw_frame(bridge.MOTOR_DEMAND, b"\x00" * 6) + good  # wrong length for the type
    stream += b"\xaa\x55\x10\xff" + good  # oversized length
    assert parser.feed(stream) == [decode_frame(good)] * 3
    assert parser.counters["unknown_type"] == 1
    assert parser.counters["bad_length"] == 2


def test_frames_split_at_every_byte_boundary() -> None:
    stream = (
        encode_joystick(1, -0.5, 0.25, 3)
        + b"\x00\x13noise"
        + encode_text(MotorDemandFrame(2, 0.4, -0.4, bridge.FLAG_STOP))
        + bridge.encode_heartbeat(3, 123456)
        + encode_text(HeartbeatFrame(4, 99))
    )
    want = FrameParser().feed(stream)
    assert len(want) == 4
    for i in range(len(stream) + 1):
        parser = FrameParser()
        assert parser.feed(stream[:i]) + parser.feed(stream[i:]) == want, i
    parser = FrameParser()
    assert [f for b in stream for f in parser.feed(bytes([b]))] == want


@settings(max_examples=FUZZ, deadline=None)
@given(st.lists(st.binary(max_size=80), max_size=8))
def test_fuzz_random_bytes_never_raise(chunks: list[bytes]) -> None:
    parser = FrameParser()
    for chunk in chunks:
        for frame in parser.feed(chunk):
            assert isinstance(
                frame, JoystickFrame | MotorDemandFrame | MotorStateFrame | HeartbeatFrame
            )
        assert parser.pending <= max(bridge.MAX_LINE, 6 + bridge.MAX_PAYLOAD + 2)
    assert all(v >= 0 for v in parser.counters.values())


@settings(max_examples=FUZZ, deadline=None)
@given(st.binary(max_size=80))
def test_fuzz_decoders_raise_only_bridge_errors(data: bytes) -> None:
    for decode in (decode_frame, decode_text):
        with contextlib.suppress(BridgeError):
            decode(data)
