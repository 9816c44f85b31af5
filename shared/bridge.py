"""The serial protocol between this computer and the chair controller's bridge module.

The paper's rig is a DX2 joystick remote, a module on the controller's bus and a
USB-TTL serial link (sec. IV, Fig. 5). This module is the wire format on that link: a
framed binary form for production and a line-based text form for microcontroller
sketches, both accepted on the same stream. The byte tables, CRC parameters and a worked
example are in docs/serial-protocol.md.

Binary frame (multi-byte fields little-endian, the CRC big-endian)::

    AA 55 | type u8 | length u8 | seq u16 | payload (length bytes) | crc u16

crc = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) over
type..payload; sent high byte first, so the CRC over type..crc is 0.

Text line: ``<letter>,<seq>,<field>,...*<crc as 4 hex digits>\\n`` with the same CRC
over the ASCII before ``*`` and the same integer units as the binary payload.

No I/O here: `FrameParser` is fed bytes and returns frames.
"""

from __future__ import annotations

import binascii
import math
import re
import struct
from dataclasses import dataclass

SYNC = b"\xaa\x55"
HEADER_LEN = 6  # sync (2) + type + length + seq (2)
CRC_LEN = 2
MAX_PAYLOAD = 32
MAX_LINE = 64  # a text line longer than this (including '\n') is rejected

JOYSTICK = 0x01
MOTOR_DEMAND = 0x02
MOTOR_STATE = 0x03
HEARTBEAT = 0x04

# MOTOR_DEMAND flags
FLAG_STOP = 0x01  # stop now: the controller brakes regardless of the wheel demands
FLAG_WATCHDOG = 0x02  # the computer's watchdog is ramping the chair to a stop

# MOTOR_STATE status bits
STATUS_FAULT = 0x01  # the controller reports a drive fault
STATUS_INHIBIT = 0x02  # drive inhibited (charger, seat lift, user switched to another mode)

AXIS_SCALE = 32767  # joystick int16 value for full deflection (1.0)
INT16_MAX = 32767
INT16_MIN = -32768

_PAYLOAD = {
    JOYSTICK: struct.Struct("<hhH"),  # x, y, buttons
    MOTOR_DEMAND: struct.Struct("<hhB"),  # left, right (mm/s), flags
    MOTOR_STATE: struct.Struct("<hhB"),  # left, right (mm/s), status
    HEARTBEAT: struct.Struct("<I"),  # uptime (ms)
}
_HEADER = struct.Struct("<BBH")  # type, length, seq
_TEXT_LETTER = {JOYSTICK: "J", MOTOR_DEMAND: "M", MOTOR_STATE: "S", HEARTBEAT: "H"}
_LETTER_TYPE = {v: k for k, v in _TEXT_LETTER.items()}
_TEXT_FIELDS = {JOYSTICK: 3, MOTOR_DEMAND: 3, MOTOR_STATE: 3, HEARTBEAT: 1}
_START = re.compile(rb"\xaa\x55|[JMSH],")
_NOT_TEXT = re.compile(rb"[^\x20-\x7e\r]")
_TEXT_LINE = re.compile(r"([JMSH]),(\d{1,5})((?:,-?\d{1,10})*)\*([0-9A-Fa-f]{4})\r?")

COUNTER_NAMES = (
    "frames",
    "bad_crc",
    "resync_bytes",
    "truncated",
    "bad_length",
    "unknown_type",
    "bad_text",
)


class BridgeError(ValueError):
    """A frame or line that is not a valid bridge message; the message says why."""


class BadSyncError(BridgeError):
    """The bytes do not start with the sync pair AA 55."""


class TruncatedError(BridgeError):
    """Fewer bytes than the header's length field promises."""


class BadLengthError(BridgeError):
    """A length field, field count or value out of range for the frame type."""


class BadCrcError(BridgeError):
    """The CRC does not match the bytes it covers."""


class UnknownTypeError(BridgeError):
    """A well-formed frame of a type this version does not know."""


class BadTextError(BridgeError):
    """A text line that does not follow `<letter>,<seq>,...*<crc>`."""


@dataclass(frozen=True)
class JoystickFrame:
    """Bridge -> computer: the stick as the chair's joystick remote reads it.

    `x` is the turn axis, +1 = stick fully right; `y` the speed axis, +1 = fully
    forward. (So the body-frame turn of `shared.types.JoystickDemand` is -x.)
    """

    seq: int
    x: float
    y: float
    buttons: int = 0  # bit i = button i pressed


@dataclass(frozen=True)
class MotorDemandFrame:
    """Computer -> bridge: wheel demands in m/s (mm/s on the wire)."""

    seq: int
    left: float
    right: float
    flags: int = 0


@dataclass(frozen=True)
class MotorStateFrame:
    """Bridge -> computer: measured wheel speeds in m/s (mm/s on the wire)."""

    seq: int
    left: float
    right: float
    status: int = 0


@dataclass(frozen=True)
class HeartbeatFrame:
    """Either way: the sender is alive; uptime lets the peer notice a reboot."""

    seq: int
    uptime_ms: int = 0


Frame = JoystickFrame | MotorDemandFrame | MotorStateFrame | HeartbeatFrame


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0."""
    return binascii.crc_hqx(data, 0xFFFF)


# ---------------------------------------------------------------- quantisation


def _axis_raw(v: float, name: str) -> int:
    if not math.isfinite(v):
        raise BadLengthError(f"joystick {name}: expected a finite number, got {v!r}")
    return int(round(max(-1.0, min(1.0, v)) * AXIS_SCALE))


def _axis_value(raw: int) -> float:
    return max(-1.0, raw / AXIS_SCALE)  # -32768 reads as -1.0


def _speed_raw(v: float, name: str) -> int:
    if not math.isfinite(v):
        raise BadLengthError(f"{name}: expected a finite speed in m/s, got {v!r}")
    raw = int(round(v * 1000.0))
    if not INT16_MIN <= raw <= INT16_MAX:
        raise BadLengthError(f"{name}: {v} m/s does not fit int16 mm/s (|v| <= 32.767)")
    return raw


def _uint(v: int, bits: int, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < (1 << bits):
        raise BadLengthError(f"{name}: expected an integer in [0, {(1 << bits) - 1}], got {v!r}")
    return v


def _frame_type(frame: Frame) -> int:
    if isinstance(frame, JoystickFrame):
        return JOYSTICK
    if isinstance(frame, MotorDemandFrame):
        return MOTOR_DEMAND
    if isinstance(frame, MotorStateFrame):
        return MOTOR_STATE
    if isinstance(frame, HeartbeatFrame):
        return HEARTBEAT
    raise TypeError(f"not a bridge frame: {frame!r}")


def _fields(frame: Frame) -> tuple[int, ...]:
    """The frame's payload as the integers on the wire (without seq)."""
    if isinstance(frame, JoystickFrame):
        return (
            _axis_raw(frame.x, "x"),
            _axis_raw(frame.y, "y"),
            _uint(frame.buttons, 16, "buttons"),
        )
    if isinstance(frame, MotorDemandFrame):
        return (
            _speed_raw(frame.left, "motor demand left"),
            _speed_raw(frame.right, "motor demand right"),
            _uint(frame.flags, 8, "flags"),
        )
    if isinstance(frame, MotorStateFrame):
        return (
            _speed_raw(frame.left, "motor state left"),
            _speed_raw(frame.right, "motor state right"),
            _uint(frame.status, 8, "status"),
        )
    if isinstance(frame, HeartbeatFrame):
        return (_uint(frame.uptime_ms, 32, "uptime_ms"),)
    raise TypeError(f"not a bridge frame: {frame!r}")


def _from_fields(ftype: int, seq: int, f: tuple[int, ...]) -> Frame:
    if ftype == JOYSTICK:
        return JoystickFrame(seq, _axis_value(f[0]), _axis_value(f[1]), f[2])
    if ftype == MOTOR_DEMAND:
        return MotorDemandFrame(seq, f[0] / 1000.0, f[1] / 1000.0, f[2])
    if ftype == MOTOR_STATE:
        return MotorStateFrame(seq, f[0] / 1000.0, f[1] / 1000.0, f[2])
    return HeartbeatFrame(seq, f[0])


# ---------------------------------------------------------------- binary form


def encode(frame: Frame) -> bytes:
    """The binary frame for `frame` (values quantised to the wire units)."""
    ftype = _frame_type(frame)
    seq = _uint(frame.seq, 16, "seq")
    payload = _PAYLOAD[ftype].pack(*_fields(frame))
    body = _HEADER.pack(ftype, len(payload), seq) + payload
    return SYNC + body + crc16(body).to_bytes(2, "big")


def encode_joystick(seq: int, x: float, y: float, buttons: int = 0) -> bytes:
    return encode(JoystickFrame(seq, x, y, buttons))


def encode_motor_demand(seq: int, left: float, right: float, flags: int = 0) -> bytes:
    return encode(MotorDemandFrame(seq, left, right, flags))


def encode_motor_state(seq: int, left: float, right: float, status: int = 0) -> bytes:
    return encode(MotorStateFrame(seq, left, right, status))


def encode_heartbeat(seq: int, uptime_ms: int = 0) -> bytes:
    return encode(HeartbeatFrame(seq, uptime_ms))


def decode_frame(data: bytes | bytearray | memoryview) -> Frame:
    """Decode exactly one binary frame; raise a `BridgeError` subclass saying what is wrong."""
    data = bytes(data)
    if data[:2] != SYNC:
        raise BadSyncError(
            f"bridge frame: expected sync AA 55, got {data[:2].hex(' ') or 'nothing'}"
        )
    if len(data) < HEADER_LEN:
        raise TruncatedError(f"bridge frame: {len(data)} bytes, a header needs {HEADER_LEN}")
    ftype, length, seq = _HEADER.unpack_from(data, 2)
    if length > MAX_PAYLOAD:
        raise BadLengthError(
            f"bridge frame type 0x{ftype:02x} seq {seq}: length {length} > {MAX_PAYLOAD}"
        )
    total = HEADER_LEN + length + CRC_LEN
    if len(data) < total:
        raise TruncatedError(
            f"bridge frame type 0x{ftype:02x} seq {seq}: {len(data)} of {total} bytes"
        )
    if len(data) > total:
        raise BadLengthError(
            f"bridge frame type 0x{ftype:02x} seq {seq}: {len(data) - total} bytes after the CRC"
        )
    return _decode_checked(data, 0, ftype, length, seq)


def _decode_checked(buf: bytes | bytearray, j: int, ftype: int, length: int, seq: int) -> Frame:
    end = j + HEADER_LEN + length
    want = int.from_bytes(buf[end : end + CRC_LEN], "big")
    got = crc16(buf[j + 2 : end])
    if got != want:
        raise BadCrcError(
            f"bridge frame type 0x{ftype:02x} seq {seq}: CRC 0x{want:04x} on the wire,"
            f" 0x{got:04x} computed"
        )
    st = _PAYLOAD.get(ftype)
    if st is None:
        raise UnknownTypeError(f"bridge frame seq {seq}: unknown type 0x{ftype:02x}")
    if length != st.size:
        raise BadLengthError(
            f"bridge frame type 0x{ftype:02x} seq {seq}: length {length}, expected {st.size}"
        )
    return _from_fields(ftype, seq, st.unpack_from(buf, j + HEADER_LEN))


# ---------------------------------------------------------------- text form


def encode_text(frame: Frame) -> bytes:
    """The text line for `frame`, e.g. b'J,7,0,16384,1*69C3\\n'."""
    ftype = _frame_type(frame)
    seq = _uint(frame.seq, 16, "seq")
    body = ",".join([_TEXT_LETTER[ftype], str(seq), *map(str, _fields(frame))]).encode("ascii")
    return body + b"*" + f"{crc16(body):04X}".encode("ascii") + b"\n"


def decode_text(line: bytes | bytearray | str) -> Frame:
    """Decode one text line (with or without its '\\n'); raise a `BridgeError` subclass."""
    if isinstance(line, bytes | bytearray):
        if _NOT_TEXT.search(line.rstrip(b"\n")):
            raise BadTextError(
                f"bridge text line: non-printable bytes in {bytes(line)[:MAX_LINE]!r}"
            )
        text = line.decode("ascii")
    else:
        text = line
    text = text.rstrip("\n")
    if len(text) + 1 > MAX_LINE:
        raise BadLengthError(f"bridge text line: {len(text) + 1} characters > {MAX_LINE}")
    m = _TEXT_LINE.fullmatch(text)
    if m is None:
        raise BadTextError(
            f"bridge text line: expected <J|M|S|H>,<seq>,...*<crc hex>, got {text!r}"
        )
    letter, seq_s, rest, crc_s = m.groups()
    body = text[: text.index("*")].encode("ascii")
    got = crc16(body)
    if got != int(crc_s, 16):
        raise BadCrcError(f"bridge text line {text!r}: CRC {crc_s} on the line, {got:04X} computed")
    ftype = _LETTER_TYPE[letter]
    fields = tuple(int(v) for v in rest.split(",")[1:])
    if len(fields) != _TEXT_FIELDS[ftype]:
        raise BadLengthError(
            f"bridge text line {text!r}: {len(fields)} fields after seq,"
            f" {letter} takes {_TEXT_FIELDS[ftype]}"
        )
    seq = int(seq_s)
    try:
        _uint(seq, 16, "seq")
        _PAYLOAD[ftype].pack(*fields)  # range check, same as the binary form
    except (BridgeError, struct.error) as exc:
        raise BadLengthError(f"bridge text line {text!r}: value out of range ({exc})") from None
    return _from_fields(ftype, seq, fields)


# ---------------------------------------------------------------- stream parser


class FrameParser:
    """Streaming decoder for a serial byte stream carrying binary frames and text lines.

    feed(bytes) returns every complete valid message, in order. After garbage or a bad
    message it resynchronises on the next sync pair or text line start. Counters:
    frames (accepted), bad_crc, truncated (a frame whose CRC failed and which holds the
    start of another message: it was cut short), bad_length, unknown_type (CRC good,
    type unknown: skipped whole), bad_text, resync_bytes (every byte discarded that was
    not part of an accepted or unknown-type frame).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a message."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget pending bytes (e.g. after a reconnect); a partial frame counts as truncated."""
        if self._buf:  # it only ever holds the start of a message
            self.counters["truncated"] += 1
            self.counters["resync_bytes"] += len(self._buf)
            self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        buf = self._buf
        buf += data
        out: list[Frame] = []
        c = self.counters
        i = 0
        n = len(buf)
        while i < n:
            m = _START.search(buf, i)
            if m is None:
                # keep a last byte that may begin a sync pair or a text line
                keep = 1 if buf[n - 1] in b"\xaaJMSH" else 0
                c["resync_bytes"] += n - keep - i
                i = n - keep
                break
            j = m.start()
            c["resync_bytes"] += j - i
            i = j
            binary = buf[j] == 0xAA
            step = self._binary(buf, j, n, out) if binary else self._text(buf, j, n, out)
            if step == 0:
                break  # wait for more bytes
            i = j + step
        del buf[:i]
        return out

    def _binary(self, buf: bytearray, j: int, n: int, out: list[Frame]) -> int:
        """Bytes consumed at j (0 = need more); one byte on a rejected frame."""
        c = self.counters
        if n - j < HEADER_LEN:
            return 0
        ftype, length, seq = _HEADER.unpack_from(buf, j + 2)
        st = _PAYLOAD.get(ftype)
        if length > MAX_PAYLOAD or (st is not None and length != st.size):
            c["bad_length"] += 1
            c["resync_bytes"] += 1
            return 1
        total = HEADER_LEN + length + CRC_LEN
        if n - j < total:
            return 0
        try:
            out.append(_decode_checked(buf, j, ftype, length, seq))
        except BadCrcError:
            cut = _START.search(buf, j + 2, min(n, j + total + 1)) is not None
            c["truncated" if cut else "bad_crc"] += 1
            c["resync_bytes"] += 1
            return 1
        except UnknownTypeError:
            c["unknown_type"] += 1
            return total
        c["frames"] += 1
        return total

    def _text(self, buf: bytearray, j: int, n: int, out: list[Frame]) -> int:
        c = self.counters
        end = min(n, j + MAX_LINE)
        nl = buf.find(b"\n", j, end)
        bad = _NOT_TEXT.search(buf, j, nl if nl >= 0 else end)
        if bad is not None:
            # a binary byte inside: garbage that happened to look like a line start
            c["resync_bytes"] += 1
            return 1
        if nl < 0:
            if end - j < MAX_LINE:
                return 0
            c["bad_length"] += 1
            c["resync_bytes"] += 1
            return 1
        try:
            out.append(decode_text(bytes(buf[j:nl])))
        except BridgeError as exc:
            if _START.search(buf, j + 1, nl) is not None:
                c["truncated"] += 1
            elif isinstance(exc, BadCrcError):
                c["bad_crc"] += 1
            elif isinstance(exc, BadLengthError):
                c["bad_length"] += 1
            else:
                c["bad_text"] += 1
            c["resync_bytes"] += 1
            return 1
        c["frames"] += 1
        return nl + 1 - j


def buttons_tuple(mask: int, count: int = 16) -> tuple[int, ...]:
    """A button bitmask as per-button states (sensor_msgs/Joy style): bit i -> item i."""
    return tuple((mask >> i) & 1 for i in range(count))


__all__ = [
    "AXIS_SCALE",
    "COUNTER_NAMES",
    "FLAG_STOP",
    "FLAG_WATCHDOG",
    "HEARTBEAT",
    "JOYSTICK",
    "MAX_LINE",
    "MAX_PAYLOAD",
    "MOTOR_DEMAND",
    "MOTOR_STATE",
    "STATUS_FAULT",
    "STATUS_INHIBIT",
    "SYNC",
    "BadCrcError",
    "BadLengthError",
    "BadSyncError",
    "BadTextError",
    "BridgeError",
    "Frame",
    "FrameParser",
    "HeartbeatFrame",
    "JoystickFrame",
    "MotorDemandFrame",
    "MotorStateFrame",
    "TruncatedError",
    "UnknownTypeError",
    "buttons_tuple",
    "crc16",
    "decode_frame",
    "decode_text",
    "encode",
    "encode_heartbeat",
    "encode_joystick",
    "encode_motor_demand",
    "encode_motor_state",
    "encode_text",
]
