"""Slamtec RPLIDAR A-series (A1, A2, A3) over its serial protocol, on pyserial.

The protocol (Slamtec, "RPLIDAR Interface Protocol and Application Notes", A1/A2):

- A request is 0xA5 and a command byte. A command with a payload has bit 7 set and
  adds a size byte, the payload and a checksum: the XOR of every byte before it.
- A response starts with a 7-byte descriptor: 0xA5 0x5A, a little-endian u32 holding
  the data length (low 30 bits) and the send mode (high 2 bits: 0 once, 1 repeated),
  then the data type. GET_INFO answers 20 bytes (model, firmware minor and major,
  hardware, 16-byte serial number); GET_HEALTH 3 bytes (status 0 good, 1 warning,
  2 error; u16 error code). SCAN answers a stream of 5-byte measurement nodes.
- A node: byte 0 = quality << 2 | !S << 1 | S (S = first node of a new revolution, the
  two low bits must be complements); byte 1 = (angle_q6 & 0x7F) << 1 | C (C, the check
  bit, is always 1); byte 2 = angle_q6 >> 7; bytes 3-4 = distance_q2, little-endian.
  Angle in degrees = angle_q6 / 64, clockwise from the sensor's front; distance in mm =
  distance_q2 / 4, 0 = no valid measurement.
- STOP and RESET have no response. After RESET the device reboots and prints a text
  banner. The motor: on the A1 the adapter's DTR line (pyserial `dtr=False` spins it);
  on the A2 and A3 also SET_MOTOR_PWM (0 stops it).

The standard SCAN carries no checksum, only the two check bits, so the parser also
checks that the angle is below 360 deg and advances plausibly from node to node; after
a failed node it drops one byte and searches for an offset where `LOCK_NODES` nodes in
a row pass, then locks there again. EXPRESS_SCAN is not used.

Pure parts (no I/O, no clock: time is an argument): `request`, `Descriptor`,
`DeviceInfo`, `DeviceHealth`, `encode_nodes`, `NodeParser`, `ScanAssembler`,
`ScanGrid`, `revolution_ranges`. `RplidarDriver` owns the port: handshake, scan,
stall recovery, unplug and replug.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import os
import select
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import serial
from pydantic import Field, model_validator

from shared.config import LidarProfile
from shared.schema import (
    Document,
    NonNegative,
    Positive,
    PositiveInt,
    Problem,
    Span,
    Strict,
    validate,
)
from shared.serial_link import DeviceGuard, device_identity, open_port

log = logging.getLogger("forcefield.rplidar")

# --- requests -----------------------------------------------------------------------
SYNC = 0xA5
CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_FORCE_SCAN = 0x21
CMD_EXPRESS_SCAN = 0x82  # listed for completeness; not used
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_GET_SAMPLERATE = 0x59
CMD_SET_MOTOR_PWM = 0xF0
CMDFLAG_HAS_PAYLOAD = 0x80

# --- responses ----------------------------------------------------------------------
RESP_SYNC = b"\xa5\x5a"
DESCRIPTOR_LEN = 7
SEND_SINGLE = 0
SEND_MULTIPLE = 1
ANS_DEVINFO = 0x04
ANS_DEVHEALTH = 0x06
ANS_MEASUREMENT = 0x81
INFO_LEN = 20
HEALTH_LEN = 3
HEALTH_GOOD, HEALTH_WARNING, HEALTH_ERROR = 0, 1, 2
HEALTH_NAMES = {HEALTH_GOOD: "good", HEALTH_WARNING: "warning", HEALTH_ERROR: "error"}

# --- measurement nodes --------------------------------------------------------------
NODE_LEN = 5
ANGLE_Q6_TURN = 360 * 64  # angle_q6 of a full turn; valid angles are below it
MAX_STEP_Q6 = 20 * 64  # largest forward step between consecutive nodes (a few nodes lost)
MAX_BACK_Q6 = 5 * 64  # largest backward jitter between consecutive nodes
LOCK_NODES = 4  # consecutive plausible nodes needed to lock on after lost sync
QUALITY_VALID = 47  # what the emulator reports for a return (the A1 reports ~15..47)

DEFAULT_PWM = 660  # Slamtec SDK default for the A2/A3
MAX_PWM = 1023


class ProtocolError(ValueError):
    """Bytes that are not what the RPLIDAR protocol says they must be."""


def request(cmd: int, payload: bytes = b"") -> bytes:
    """A request packet: 0xA5 cmd [size payload checksum]."""
    if not payload:
        return bytes((SYNC, cmd))
    if not cmd & CMDFLAG_HAS_PAYLOAD:
        raise ProtocolError(f"command 0x{cmd:02X} takes no payload")
    if len(payload) > 255:
        raise ProtocolError(f"payload of {len(payload)} bytes (at most 255)")
    body = bytes((SYNC, cmd, len(payload))) + payload
    check = 0
    for b in body:
        check ^= b
    return body + bytes((check,))


def motor_pwm_request(pwm: int) -> bytes:
    """SET_MOTOR_PWM (A2/A3): u16 little-endian duty 0..1023, 0 stops the motor."""
    if not 0 <= pwm <= MAX_PWM:
        raise ProtocolError(f"motor pwm {pwm} outside [0, {MAX_PWM}]")
    return request(CMD_SET_MOTOR_PWM, struct.pack("<H", pwm))


@dataclass(frozen=True)
class Descriptor:
    """The 7-byte header of every response."""

    length: int
    mode: int
    dtype: int

    def pack(self) -> bytes:
        word = (self.length & 0x3FFFFFFF) | (self.mode & 0x3) << 30
        return RESP_SYNC + struct.pack("<IB", word, self.dtype)

    @classmethod
    def parse(cls, data: bytes) -> Descriptor:
        if len(data) < DESCRIPTOR_LEN or data[:2] != RESP_SYNC:
            raise ProtocolError(f"not a response descriptor: {data[:DESCRIPTOR_LEN].hex()}")
        word, dtype = struct.unpack_from("<IB", data, 2)
        return cls(word & 0x3FFFFFFF, word >> 30, dtype)


SCAN_DESCRIPTOR = Descriptor(NODE_LEN, SEND_MULTIPLE, ANS_MEASUREMENT)


def find_descriptor(buf: bytes, dtype: int) -> int:
    """Offset of the first descriptor of `dtype` in `buf`, or -1."""
    start = 0
    while True:
        i = buf.find(RESP_SYNC, start)
        if i < 0 or i + DESCRIPTOR_LEN > len(buf):
            return -1
        if buf[i + 6] == dtype:
            return i
        start = i + 1


@dataclass(frozen=True)
class DeviceInfo:
    """GET_INFO: model (high nibble = series: 1 = A1, 2 = A2, 3 = A3), firmware, serial."""

    model: int
    firmware: tuple[int, int]  # (major, minor)
    hardware: int
    serial: bytes

    @property
    def series(self) -> int:
        return self.model >> 4

    @property
    def name(self) -> str:
        return f"A{self.series}M{self.model & 0xF}"

    def pack(self) -> bytes:
        major, minor = self.firmware
        return bytes((self.model, minor, major, self.hardware)) + self.serial.ljust(16, b"\0")[:16]

    @classmethod
    def parse(cls, data: bytes) -> DeviceInfo:
        if len(data) < INFO_LEN:
            raise ProtocolError(f"GET_INFO data is {len(data)} bytes, expected {INFO_LEN}")
        return cls(data[0], (data[2], data[1]), data[3], bytes(data[4:20]))

    def __str__(self) -> str:
        return (
            f"RPLIDAR {self.name} (model 0x{self.model:02X}), firmware"
            f" {self.firmware[0]}.{self.firmware[1]:02d}, hardware {self.hardware},"
            f" serial {self.serial.hex().upper()}"
        )


@dataclass(frozen=True)
class DeviceHealth:
    """GET_HEALTH: status 0 good, 1 warning, 2 error (protection stop), and its code."""

    status: int
    error_code: int = 0

    def pack(self) -> bytes:
        return struct.pack("<BH", self.status, self.error_code)

    @classmethod
    def parse(cls, data: bytes) -> DeviceHealth:
        if len(data) < HEALTH_LEN:
            raise ProtocolError(f"GET_HEALTH data is {len(data)} bytes, expected {HEALTH_LEN}")
        status, code = struct.unpack_from("<BH", data)
        return cls(status, code)

    def __str__(self) -> str:
        name = HEALTH_NAMES.get(self.status, f"status {self.status}")
        return name if self.status == HEALTH_GOOD else f"{name} (code 0x{self.error_code:04X})"


# --- nodes --------------------------------------------------------------------------


def encode_nodes(
    angle_deg: np.ndarray, dist_mm: np.ndarray, quality: np.ndarray, start: np.ndarray
) -> bytes:
    """Measurement nodes as the device sends them (the emulator's and the tests' side)."""
    a = np.round(np.asarray(angle_deg, dtype=np.float64) * 64.0).astype(np.int64) % ANGLE_Q6_TURN
    d = np.clip(np.round(np.asarray(dist_mm, dtype=np.float64) * 4.0), 0, 0xFFFF)
    d = d.astype(np.int64)
    q = np.clip(np.asarray(quality, dtype=np.int64), 0, 63)
    s = np.asarray(start, dtype=bool).astype(np.int64)
    out = np.empty((len(a), NODE_LEN), dtype=np.uint8)
    out[:, 0] = q << 2 | (1 - s) << 1 | s
    out[:, 1] = (a & 0x7F) << 1 | 1
    out[:, 2] = a >> 7
    out[:, 3] = d & 0xFF
    out[:, 4] = d >> 8
    return out.tobytes()


@dataclass(frozen=True)
class Nodes:
    """Decoded measurement nodes, raw units: angle_q6 (deg * 64), dist_q2 (mm * 4)."""

    start: np.ndarray  # bool
    quality: np.ndarray  # uint8, 0..63
    angle_q6: np.ndarray  # int32
    dist_q2: np.ndarray  # int32

    def __len__(self) -> int:
        return len(self.start)

    @property
    def angle_deg(self) -> np.ndarray:
        return self.angle_q6.astype(np.float32) / np.float32(64.0)

    @property
    def dist_mm(self) -> np.ndarray:
        return self.dist_q2.astype(np.float32) / np.float32(4.0)

    def take(self, sl: slice) -> Nodes:
        return Nodes(self.start[sl], self.quality[sl], self.angle_q6[sl], self.dist_q2[sl])

    @classmethod
    def decode(cls, raw: np.ndarray) -> Nodes:
        """From (n, 5) uint8 node bytes (already checked)."""
        r = raw.astype(np.int32)
        return cls(
            (r[:, 0] & 1).astype(bool),
            (r[:, 0] >> 2).astype(np.uint8),
            (r[:, 1] >> 1) | (r[:, 2] << 7),
            r[:, 3] | (r[:, 4] << 8),
        )

    @classmethod
    def concat(cls, parts: list[Nodes]) -> Nodes:
        if not parts:
            return EMPTY_NODES
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in _NODE_FIELDS))


_NODE_FIELDS = ("start", "quality", "angle_q6", "dist_q2")
EMPTY_NODES = Nodes(
    np.zeros(0, bool), np.zeros(0, np.uint8), np.zeros(0, np.int32), np.zeros(0, np.int32)
)


def _node_ok(b0: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(passes the check bits and the angle range, angle_q6) for node bytes 0-2."""
    angle = (b1.astype(np.int32) >> 1) | (b2.astype(np.int32) << 7)
    ok = ((b0 ^ (b0 >> 1)) & 1).astype(bool)  # S and !S are complements
    ok &= (b1 & 1).astype(bool)  # the check bit C is 1
    ok &= angle < ANGLE_Q6_TURN
    return ok, angle


def _step_ok(prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Consecutive angles advance by at most MAX_STEP_Q6 (or jitter back by MAX_BACK_Q6)."""
    d = np.mod(nxt - prev, ANGLE_Q6_TURN)
    return (d <= MAX_STEP_Q6) | (d >= ANGLE_Q6_TURN - MAX_BACK_Q6)


class NodeParser:
    """Bytes of a SCAN stream to checked nodes, resynchronising after corruption.

    Locked: nodes are taken 5 bytes at a time while they pass the checks; the first one
    that fails costs one byte, and the parser searches: the first offset where
    LOCK_NODES nodes in a row pass (and advance plausibly) is where it locks again.
    Everything per node is vectorised; Python only loops once per sync event.
    """

    def __init__(self) -> None:
        self._buf = b""
        self._locked = True
        self._last_angle: int | None = None
        self.counters = dict.fromkeys(("bytes", "nodes", "dropped_bytes", "resyncs"), 0)

    @property
    def locked(self) -> bool:
        return self._locked

    def reset(self) -> None:
        """A new SCAN response: aligned on its first node, no previous angle."""
        self._buf = b""
        self._locked = True
        self._last_angle = None

    def feed(self, data: bytes) -> Nodes:
        self.counters["bytes"] += len(data)
        buf = self._buf + data
        pos = 0
        out: list[np.ndarray] = []
        while True:
            if self._locked:
                n = (len(buf) - pos) // NODE_LEN
                if n == 0:
                    break
                raw = np.frombuffer(buf, np.uint8, n * NODE_LEN, pos).reshape(n, NODE_LEN)
                ok, angle = _node_ok(raw[:, 0], raw[:, 1], raw[:, 2])
                if self._last_angle is not None:
                    prev = np.concatenate(([self._last_angle], angle[:-1]))
                    ok &= _step_ok(prev, angle)
                else:
                    ok[1:] &= _step_ok(angle[:-1], angle[1:])
                bad = np.flatnonzero(~ok)
                k = int(bad[0]) if bad.size else n
                if k:
                    out.append(raw[:k])
                    self._last_angle = int(angle[k - 1])
                pos += k * NODE_LEN
                if k == n:
                    break
                self._locked = False  # lost sync: drop one byte and search
                self.counters["resyncs"] += 1
                self.counters["dropped_bytes"] += 1
                pos += 1
            else:
                m = len(buf) - pos
                need = LOCK_NODES * NODE_LEN
                if m < need:
                    break
                arr = np.frombuffer(buf, np.uint8, m, pos)
                ok, angle = _node_ok(arr[: m - 4], arr[1 : m - 3], arr[2 : m - 2])
                c = m - need + 1  # candidate offsets with LOCK_NODES whole nodes after them
                chain = ok[:c].copy()
                for j in range(1, LOCK_NODES):
                    lo = j * NODE_LEN
                    chain &= ok[lo : lo + c]
                    chain &= _step_ok(angle[lo - NODE_LEN : lo - NODE_LEN + c], angle[lo : lo + c])
                hit = np.flatnonzero(chain)
                skip = int(hit[0]) if hit.size else c
                self.counters["dropped_bytes"] += skip
                pos += skip
                if not hit.size:
                    break
                self._locked = True
                self._last_angle = None
        self._buf = buf[pos:]
        if not out:
            return EMPTY_NODES
        nodes = Nodes.decode(np.concatenate(out) if len(out) > 1 else out[0])
        self.counters["nodes"] += len(nodes)
        return nodes


@dataclass(frozen=True)
class Revolution:
    """The nodes of one 360 deg turn, from one start node to the next."""

    nodes: Nodes
    start_ns: int  # when its first node was read
    end_ns: int  # when the next revolution's first node was read

    @property
    def angle_deg(self) -> np.ndarray:
        return self.nodes.angle_deg

    @property
    def dist_mm(self) -> np.ndarray:
        return self.nodes.dist_mm

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def coverage(angle_q6: np.ndarray, sectors: int = 72) -> float:
    """Fraction of the `sectors` equal sectors of a turn holding at least one node."""
    if not len(angle_q6):
        return 0.0
    idx = (angle_q6.astype(np.int64) * sectors) // ANGLE_Q6_TURN
    return float(np.count_nonzero(np.bincount(idx, minlength=sectors))) / sectors


class ScanAssembler:
    """Checked nodes to whole revolutions, split at the start flags (S).

    A revolution counts when it began at a start node and its nodes cover at least
    `min_coverage` of the turn (in 5 deg sectors): the turn in progress when a scan
    starts or sync is regained, and one split by a corrupted start flag, are dropped.
    """

    def __init__(self, min_coverage: float = 0.8, max_nodes: int = 20000) -> None:
        if not 0.0 < min_coverage <= 1.0:
            raise ValueError(f"min_coverage must be in (0, 1], got {min_coverage}")
        self.min_coverage = min_coverage
        self.max_nodes = max_nodes
        self.counters = dict.fromkeys(("revolutions", "partial"), 0)
        self.reset()

    def reset(self) -> None:
        self._parts: list[Nodes] = []
        self._count = 0
        self._started = False
        self._start_ns = 0

    def _append(self, nodes: Nodes) -> None:
        if self._started and len(nodes):
            self._parts.append(nodes)
            self._count += len(nodes)
            if self._count > self.max_nodes:  # no start flag for far too long
                self.counters["partial"] += 1
                self.reset()

    def feed(self, nodes: Nodes, t_ns: int) -> list[Revolution]:
        out = []
        prev = 0
        for s in np.flatnonzero(nodes.start).tolist():
            self._append(nodes.take(slice(prev, s)))
            if self._started:
                rev = Nodes.concat(self._parts)
                if coverage(rev.angle_q6) >= self.min_coverage:
                    out.append(Revolution(rev, self._start_ns, t_ns))
                    self.counters["revolutions"] += 1
                else:
                    self.counters["partial"] += 1
            self._parts, self._count = [], 0
            self._started, self._start_ns = True, t_ns
            prev = s
        self._append(nodes.take(slice(prev, None)))
        return out


# --- revolutions to LaserScan ranges -------------------------------------------------


@dataclass(frozen=True)
class ScanGrid:
    """The published beams: LaserScan angles, counter-clockwise from the laser's +x."""

    angle_min: float
    angle_increment: float
    beams: int

    @property
    def full_turn(self) -> bool:
        return abs(self.beams * self.angle_increment - 2.0 * math.pi) < 1e-6

    @classmethod
    def from_fov(cls, fov_deg: float, step_deg: float) -> ScanGrid:
        """fov 360: `360/step` beams from -pi; else the sim's grid, -fov/2 .. +fov/2."""
        if not (0.0 < step_deg <= 10.0 and 0.0 < fov_deg <= 360.0):
            raise ValueError(f"scan grid: fov {fov_deg} deg, step {step_deg} deg")
        if fov_deg >= 360.0 - 1e-9:
            beams = int(round(360.0 / step_deg))
            return cls(-math.pi, 2.0 * math.pi / beams, beams)
        return cls(
            math.radians(-fov_deg / 2.0),
            math.radians(step_deg),
            int(round(fov_deg / step_deg)) + 1,
        )

    @classmethod
    def from_profile(cls, lidar: LidarProfile) -> ScanGrid:
        """The chair profile's grid, the same as the sim's (`Raycaster.scan_angles`)."""
        return cls.from_fov(lidar.fov_deg, lidar.step_deg)


def revolution_ranges(
    rev: Revolution | Nodes,
    grid: ScanGrid,
    range_min: float,
    range_max: float,
    angle_offset_deg: float = 0.0,
    min_quality: int = 0,
) -> np.ndarray:
    """float32 ranges (grid.beams,) of one revolution, in metres.

    The device's angle is clockwise from its front; a LaserScan's is counter-clockwise:
    phi = offset - theta, with `angle_offset_deg` where the device's 0 deg points (ccw
    from the laser frame's +x). Per beam the nearest return counts; a beam whose nodes
    only had no return (distance 0, beyond range_max or quality below `min_quality`) is
    +inf; one whose only returns were nearer than range_min is -inf (REP 117); a beam no
    node fell on is NaN (not observed).
    """
    nodes = rev.nodes if isinstance(rev, Revolution) else rev
    theta = nodes.angle_q6.astype(np.float64) * (math.pi / (180.0 * 64.0))
    phi = math.radians(angle_offset_deg) - theta
    inc = grid.angle_increment
    rel = np.mod(phi - grid.angle_min + inc / 2.0, 2.0 * math.pi)
    idx = np.floor(rel / inc).astype(np.int64)
    if grid.full_turn:
        idx %= grid.beams
    inside = idx < grid.beams
    d = nodes.dist_q2.astype(np.float32) / np.float32(4000.0)
    ret = (nodes.dist_q2 > 0) & (nodes.quality >= min_quality) & (d <= range_max)
    close = ret & (d < range_min)
    hit = ret & ~close & inside
    best = np.full(grid.beams, np.inf, dtype=np.float32)
    np.minimum.at(best, idx[hit], d[hit])
    seen = np.zeros(grid.beams, dtype=bool)
    seen[idx[inside]] = True
    too_close = np.zeros(grid.beams, dtype=bool)
    too_close[idx[close & inside]] = True
    out = np.full(grid.beams, np.nan, dtype=np.float32)
    out[seen] = np.inf
    out[too_close] = -np.inf
    found = np.isfinite(best)
    out[found] = best[found]
    return out


# --- the device -----------------------------------------------------------------------

MOTOR_MODES = ("auto", "dtr", "pwm", "none")


@dataclass(frozen=True)
class LidarDevice:
    """The `lidar:` entry of a devices profile (deploy/devices/chair.yaml)."""

    port: str
    baud: int = 115200
    motor: str = "auto"  # auto: DTR always, PWM too on an A2/A3; dtr; pwm; none
    pwm: int = DEFAULT_PWM
    angle_offset_deg: float = 0.0
    fov_deg: float | None = None  # published grid; None = the chair profile's
    step_deg: float | None = None
    range: tuple[float, float] | None = None  # published range_min/max; None = profile's
    min_coverage: float = 0.8
    reopen_interval: float = 0.2
    reopen_max: float = 2.0
    request_timeout: float = 0.5
    reset_settle: float = 0.5
    force_scan: bool = False
    frame_id: str = "laser"

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], source: str = "lidar") -> LidarDevice:
        return cls.from_doc(Document(d, source))

    @classmethod
    def from_doc(cls, doc: Document, at: Sequence[str | int] = ()) -> LidarDevice:
        """The entry at `at` in a devices profile, checked against LidarSpec."""
        spec = validate(LidarSpec, doc, at)
        kw = spec.model_dump(exclude={"driver"}, exclude_none=True)
        kw["motor"] = "none" if spec.motor is False else spec.motor
        if spec.fov_deg is not None or spec.step_deg is not None:
            try:
                ScanGrid.from_fov(spec.fov_deg or 360.0, spec.step_deg or 1.0)
            except ValueError as exc:
                raise doc.error(tuple(at), str(exc)) from None
        return cls(**kw)

    def grid(self, profile: LidarProfile) -> ScanGrid:
        return ScanGrid.from_fov(self.fov_deg or profile.fov_deg, self.step_deg or profile.step_deg)

    def ranges(self, profile: LidarProfile) -> tuple[float, float]:
        return self.range or (profile.range_min, profile.range_max)


class LidarSpec(Strict):
    """The `lidar:` entry of a devices profile, as people write it."""

    driver: Literal["rplidar"] = Field("rplidar", description="the LIDAR's protocol")
    port: str = Field(min_length=1, description="a device path, e.g. /dev/forcefield-lidar")
    baud: PositiveInt = Field(115200, description="A1, A2M8: 115200; A2M12, A3: 256000")
    motor: Literal["auto", "dtr", "pwm", "none", False] = Field(
        "auto", description="how the motor is started: DTR, SET_MOTOR_PWM (A2/A3), both, none"
    )
    pwm: int = Field(DEFAULT_PWM, ge=0, le=MAX_PWM, description="A2/A3 motor duty, 0..1023")
    angle_offset_deg: float = Field(
        0.0, description="where the device's 0 deg points, ccw from the laser frame's +x"
    )
    fov_deg: Positive | None = Field(None, description="published field of view (default: chair's)")
    step_deg: Positive | None = Field(None, description="published beam step (default: chair's)")
    range: Span | None = Field(None, description="published [min, max] m (default: chair's)")
    min_coverage: float = Field(0.8, gt=0, le=1, description="share of a turn that makes a scan")
    reopen_interval: Positive = Field(0.2, description="s before the first reopen")
    reopen_max: Positive = Field(2.0, description="s, the longest wait between reopens")
    request_timeout: Positive = Field(0.5, description="s for the device to answer")
    reset_settle: NonNegative = Field(0.5, description="s after a reset")
    force_scan: bool = Field(False, description="FORCE_SCAN instead of SCAN")
    frame_id: str = "laser"

    @model_validator(mode="after")
    def _range(self) -> LidarSpec:
        if self.range is not None and not 0 <= self.range[0] < self.range[1]:
            raise Problem(("range",), f"expected 0 <= min < max metres, got {list(self.range)}")
        return self


@dataclass
class _Timer:
    """Exponential back-off between attempts: base, 2 base, ... up to `cap`."""

    base: float
    cap: float
    delay: float = 0.0
    next_at: float = 0.0

    def fail(self, now: float) -> float:
        self.delay = self.base if self.delay == 0.0 else min(self.cap, self.delay * 2.0)
        self.next_at = now + self.delay
        return self.delay

    def ok(self) -> None:
        self.delay = 0.0
        self.next_at = 0.0


class _Lost(Exception):
    """The port failed (unplugged, I/O error): close it and reopen later."""


@dataclass
class _Status:
    state: str = "disconnected"  # disconnected, scanning, stalled
    since: float = 0.0
    detail: str = ""
    info: DeviceInfo | None = None
    health: DeviceHealth | None = None
    counters: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(
            (
                "opens",
                "open_failures",
                "disconnects",
                "handshake_failures",
                "stalls",
                "restarts",
                "resets",
                "health_errors",
                "motor_ctl_unsupported",
            ),
            0,
        )
    )


class RplidarDriver:
    """One RPLIDAR on a serial port: `poll(timeout)` returns the revolutions completed.

    Connecting: open (exclusive), STOP, flush, GET_INFO, GET_HEALTH (error: RESET and ask
    again), motor on, SCAN, wait for its descriptor. Scanning: bytes -> `NodeParser` ->
    `ScanAssembler`. No whole revolution for `stall_timeout` s (a stalled motor, a device
    that rebooted or stopped answering, sync never regained) is a stall: STOP, GET_HEALTH,
    RESET when it reports an error or on every second try, motor on, SCAN again, once per
    `stall_timeout`. An I/O error, or the port path vanishing or naming another device,
    closes the port; it is reopened with back-off from `reopen_interval` to `reopen_max`.
    Logs once per outage and once on recovery. Not thread-safe: one thread polls.
    """

    def __init__(
        self,
        dev: LidarDevice,
        *,
        stall_timeout: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        wall_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.dev = dev
        self.name = f"rplidar:{dev.port}"
        self.stall_timeout = stall_timeout
        self._clock = clock
        self._wall_ns = wall_ns
        self._ser: serial.Serial | None = None
        self._ident: tuple[int, int, int] | None = None
        self.guard = DeviceGuard(dev.port)
        self._reopen = _Timer(dev.reopen_interval, dev.reopen_max)
        self._next_check = 0.0
        self._last_rev = 0.0
        self._next_restart = 0.0
        self._stall_tries = 0
        self._outage_logged = False
        self.parser = NodeParser()
        self.assembler = ScanAssembler(dev.min_coverage)
        self.status = _Status()

    # ----------------------------------------------------------------- public side
    @property
    def connected(self) -> bool:
        return self._ser is not None

    @property
    def state(self) -> str:
        return self.status.state

    @property
    def counters(self) -> dict[str, int]:
        return {**self.status.counters, **self.parser.counters, **self.assembler.counters}

    def snapshot(self) -> dict[str, Any]:
        """State, device, health and counters, for the service's stats."""
        s = self.status
        return {
            "state": s.state,
            "detail": s.detail,
            "device": str(s.info) if s.info else "",
            "health": str(s.health) if s.health else "",
            "counters": self.counters,
        }

    def poll(self, timeout: float) -> list[Revolution]:
        """Wait up to `timeout` s for data; return the whole revolutions it completed."""
        deadline = self._clock() + max(0.0, timeout)
        while True:
            now = self._clock()
            if self._ser is None and not self._connect(now):
                wait = min(deadline, self._reopen.next_at) - now
                if now >= deadline:
                    return []
                time.sleep(max(0.001, wait))
                continue
            try:
                revs = self._read(max(0.0, deadline - self._clock()))
                if revs:
                    self._on_revolutions()
                    return revs
                now = self._clock()
                self._check_path(now)
                self._check_stall(now)
            except _Lost as exc:
                self._disconnect(str(exc))
                continue
            if self._clock() >= deadline:
                return []

    def close(self) -> None:
        """Stop scanning and the motor, close the port."""
        ser, self._ser = self._ser, None
        if ser is None:
            return
        with contextlib.suppress(OSError, serial.SerialException):
            ser.write(request(CMD_STOP))
            if self._uses_pwm():
                ser.write(motor_pwm_request(0))
            ser.flush()
        if self.dev.motor in ("auto", "dtr"):
            with contextlib.suppress(OSError, serial.SerialException):
                ser.dtr = True  # the A1's adapter: DTR high stops the motor
        with contextlib.suppress(OSError, serial.SerialException):
            ser.close()
        self._set_state("disconnected", "closed")

    # ---------------------------------------------------------------- connection
    def _set_state(self, state: str, detail: str = "") -> None:
        if state != self.status.state:
            self.status.since = self._clock()
        self.status.state = state
        self.status.detail = detail

    def _connect(self, now: float) -> bool:
        if now < self._reopen.next_at:
            return False
        try:  # a path reused by another device is never opened nor written to
            ser = open_port(self.guard, self.dev.baud, timeout=0, write_timeout=0.1)
            self._ident = device_identity(os.fstat(ser.fileno()))
        except (OSError, serial.SerialException, ValueError) as exc:
            self.status.counters["open_failures"] += 1
            delay = self._reopen.fail(now)
            self._set_state("disconnected", f"cannot open: {exc}")
            self._log_outage(f"cannot open ({exc}); retrying in {delay:.1f} s")
            return False
        self._ser = ser
        self.status.counters["opens"] += 1
        try:
            self._handshake()
        except (_Lost, ProtocolError) as exc:
            self.status.counters["handshake_failures"] += 1
            self._disconnect(f"handshake failed: {exc}")
            return False
        self._reopen.ok()
        self._next_check = self._clock() + 0.5
        if self._outage_logged:
            log.warning(
                "%s: connected again: %s, %s", self.name, self.status.info, self.status.health
            )
        else:
            log.info("%s: %s, health %s", self.name, self.status.info, self.status.health)
        self._outage_logged = False
        return True

    def _disconnect(self, reason: str) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()
            self.status.counters["disconnects"] += 1
        self.parser.reset()
        self.assembler.reset()
        delay = self._reopen.fail(self._clock())
        self._set_state("disconnected", reason)
        self._log_outage(f"lost ({reason}); reopening in {delay:.1f} s")

    def _log_outage(self, msg: str) -> None:
        if not self._outage_logged:
            log.warning("%s: %s", self.name, msg)
            self._outage_logged = True

    def _check_path(self, now: float) -> None:
        """A port whose path vanished or now names another device was unplugged."""
        if now < self._next_check:
            return
        self._next_check = now + 0.5
        try:
            ident = device_identity(os.stat(self.dev.port))
        except OSError:
            raise _Lost("port vanished") from None
        if ident != self._ident:
            raise _Lost("port now names another device")

    # -------------------------------------------------------------------- I/O
    def _write(self, data: bytes) -> None:
        assert self._ser is not None
        try:
            self._ser.write(data)
        except (OSError, serial.SerialException) as exc:
            raise _Lost(f"write failed: {exc}") from None

    def _recv(self, timeout: float) -> bytes:
        """Bytes available within `timeout` s (maybe b'')."""
        ser = self._ser
        assert ser is not None
        try:
            ready, _, _ = select.select([ser.fileno()], [], [], max(0.0, timeout))
            return ser.read(max(ser.in_waiting, 1)) if ready else b""
        except (OSError, serial.SerialException, TypeError, ValueError) as exc:
            raise _Lost(str(exc) or type(exc).__name__) from None

    def _drain(self, settle: float) -> None:
        """Read and discard for `settle` s (leftover nodes, a reset banner)."""
        end = self._clock() + settle
        while self._clock() < end:
            self._recv(end - self._clock())
        assert self._ser is not None
        with contextlib.suppress(OSError, serial.SerialException):
            self._ser.reset_input_buffer()

    def _response(self, dtype: int, length: int | None, timeout: float) -> tuple[Descriptor, bytes]:
        """Wait for a descriptor of `dtype` and (for a single response) its data."""
        buf = b""
        end = self._clock() + timeout
        while True:
            i = find_descriptor(buf, dtype)
            if i >= 0:
                desc = Descriptor.parse(buf[i : i + DESCRIPTOR_LEN])
                want = desc.length if length is None else length
                data = buf[i + DESCRIPTOR_LEN :]
                if desc.mode == SEND_MULTIPLE or len(data) >= want:
                    return desc, data
            left = end - self._clock()
            if left <= 0:
                raise ProtocolError(f"no response of type 0x{dtype:02X} within {timeout:.2f} s")
            buf += self._recv(min(left, 0.05))

    def _ask(self, cmd: int, dtype: int, length: int) -> bytes:
        self._write(request(cmd))
        desc, data = self._response(dtype, length, self.dev.request_timeout)
        if desc.length < length:
            raise ProtocolError(f"response 0x{dtype:02X} is {desc.length} bytes, expected {length}")
        return data[:length]

    def _uses_pwm(self) -> bool:
        if self.dev.motor == "pwm":
            return True
        info = self.status.info
        return self.dev.motor == "auto" and info is not None and info.series >= 2

    def _motor(self, on: bool) -> None:
        assert self._ser is not None
        if self.dev.motor in ("auto", "dtr"):
            try:
                self._ser.dtr = not on  # DTR low (dtr=False) spins the A1's motor
            except OSError as exc:
                if exc.errno not in (errno.ENOTTY, errno.EINVAL):
                    raise _Lost(f"setting DTR: {exc}") from None
                self.status.counters["motor_ctl_unsupported"] += 1  # e.g. a pty
        if self._uses_pwm():
            self._write(motor_pwm_request(self.dev.pwm if on else 0))

    def _health(self) -> DeviceHealth:
        h = DeviceHealth.parse(self._ask(CMD_GET_HEALTH, ANS_DEVHEALTH, HEALTH_LEN))
        self.status.health = h
        if h.status == HEALTH_ERROR:
            self.status.counters["health_errors"] += 1
        return h

    def _reset(self) -> None:
        self.status.counters["resets"] += 1
        self._write(request(CMD_RESET))
        self._drain(self.dev.reset_settle)

    def _handshake(self) -> None:
        self._write(request(CMD_STOP))
        self._drain(0.02)
        self.status.info = DeviceInfo.parse(self._ask(CMD_GET_INFO, ANS_DEVINFO, INFO_LEN))
        if self._health().status == HEALTH_ERROR:
            log.warning("%s: health %s; resetting", self.name, self.status.health)
            self._reset()
            if self._health().status == HEALTH_ERROR:
                raise ProtocolError(f"health {self.status.health} after a reset")
        self._start_scan()
        self._set_state("scanning")
        self._stall_tries = 0

    def _start_scan(self) -> None:
        self._motor(True)
        self._write(request(CMD_FORCE_SCAN if self.dev.force_scan else CMD_SCAN))
        desc, rest = self._response(ANS_MEASUREMENT, None, self.dev.request_timeout)
        if desc != SCAN_DESCRIPTOR:
            raise ProtocolError(f"unexpected scan descriptor {desc}")
        self.parser.reset()
        self.assembler.reset()
        now = self._clock()
        self._last_rev = now
        self._next_restart = now + self.stall_timeout
        if rest:
            self._feed(rest)

    def _feed(self, data: bytes) -> list[Revolution]:
        nodes = self.parser.feed(data)
        if not len(nodes):
            return []
        return self.assembler.feed(nodes, self._wall_ns())

    def _read(self, timeout: float) -> list[Revolution]:
        data = self._recv(min(timeout, 0.05))
        return self._feed(data) if data else []

    def _on_revolutions(self) -> None:
        now = self._clock()
        self._last_rev = now
        self._next_restart = now + self.stall_timeout
        if self.status.state == "stalled":
            log.warning("%s: scanning again after %d restart(s)", self.name, self._stall_tries)
            self._outage_logged = False
        self._stall_tries = 0
        self._set_state("scanning")

    def _check_stall(self, now: float) -> None:
        """No revolution for stall_timeout: restart the scan (and reset every other try)."""
        if now < self._next_restart:
            return
        reason = f"no revolution for {now - self._last_rev:.1f} s"
        if self.status.state != "stalled":
            self.status.counters["stalls"] += 1
            self._log_outage(f"{reason} (motor stalled or sync lost); restarting the scan")
        self._set_state("stalled", reason)
        self._stall_tries += 1
        self.status.counters["restarts"] += 1
        try:
            self._write(request(CMD_STOP))
            self._drain(0.02)
            health = self._health()
            if health.status == HEALTH_ERROR or self._stall_tries % 2 == 0:
                self._reset()
            self._start_scan()
        except ProtocolError as exc:
            reason += f"; restart failed: {exc}"
        self._set_state("stalled", reason)
        self._next_restart = self._clock() + self.stall_timeout


__all__ = [
    "ANS_DEVHEALTH",
    "ANS_DEVINFO",
    "ANS_MEASUREMENT",
    "CMD_FORCE_SCAN",
    "CMD_GET_HEALTH",
    "CMD_GET_INFO",
    "CMD_RESET",
    "CMD_SCAN",
    "CMD_SET_MOTOR_PWM",
    "CMD_STOP",
    "Descriptor",
    "DeviceHealth",
    "DeviceInfo",
    "LidarDevice",
    "NodeParser",
    "Nodes",
    "ProtocolError",
    "Revolution",
    "RplidarDriver",
    "ScanAssembler",
    "ScanGrid",
    "coverage",
    "encode_nodes",
    "find_descriptor",
    "motor_pwm_request",
    "request",
    "revolution_ranges",
]
