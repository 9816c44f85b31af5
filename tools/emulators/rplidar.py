"""An RPLIDAR A-series on a pty, for tests: answers requests and streams a sim scene.

`RplidarEmulator` owns the master side of `os.openpty()` and exposes the slave under a
stable symlink, as udev would (`/dev/forcefield-lidar`). It answers GET_INFO,
GET_HEALTH, SCAN / FORCE_SCAN, STOP, RESET and SET_MOTOR_PWM like the device, and while
scanning streams measurement nodes in real time (`rate_hz` revolutions per second),
starting part-way through a turn as the device does. The ranges come from a LaserScan
(`from_ranges`) or from `Raycaster.scan` of a scenario at a pose (`from_scenario`).

Fault knobs, each what happens to a real unit: `corrupt(n)` overwrites the next n bytes
of the stream (electrical noise), `inject(data)` / `drop(n)` add or lose bytes (lost
sync), `stall()` stops the motor (no nodes, health error: the protection stop),
`reboot()` restarts the firmware (banner, scan stopped), `unplug()` closes the pty and
removes the link, `replug()` opens a new pty under the same link. On a pty the DTR line
is not visible, so an A1 (model 0x18) spins whenever it is plugged; an A2/A3 (0x28,
0x31) spins only while its PWM is above 0.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import select
import struct
import threading
import time
import tty
from pathlib import Path
from typing import Any

import numpy as np

from services.sensors.rplidar import (
    ANS_DEVHEALTH,
    ANS_DEVINFO,
    CMD_FORCE_SCAN,
    CMD_GET_HEALTH,
    CMD_GET_INFO,
    CMD_RESET,
    CMD_SCAN,
    CMD_SET_MOTOR_PWM,
    CMD_STOP,
    CMDFLAG_HAS_PAYLOAD,
    HEALTH_ERROR,
    HEALTH_GOOD,
    HEALTH_LEN,
    INFO_LEN,
    NODE_LEN,
    QUALITY_VALID,
    SCAN_DESCRIPTOR,
    SEND_SINGLE,
    SYNC,
    Descriptor,
    DeviceHealth,
    DeviceInfo,
    encode_nodes,
)
from services.sim.raycast import Raycaster
from shared.config import ChairProfile
from shared.scenario import Scenario
from shared.types import Pose2D

TICK_S = 0.005
MAX_BURST_S = 0.05  # after a pause the stream resumes at the current time, no backlog
STALL_ERROR_CODE = 0x0001  # emulated; real codes are device-specific
BANNER = b"RP LIDAR System.\r\nFirmware Ver 1.29 - rtm, HW Ver 7\r\nModel: 18\r\n"


def device_order(
    ranges: np.ndarray, angle_min: float, angle_increment: float, angle_offset_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """LaserScan ranges (ccw, metres) to the device's nodes: (clockwise angle deg, mm).

    theta = offset - phi (the inverse of `revolution_ranges`); no return (inf, -inf,
    NaN) is distance 0, as the device reports it. Sorted by angle, as the turn sweeps.
    """
    r = np.asarray(ranges, dtype=np.float64)
    phi_deg = np.degrees(angle_min + np.arange(len(r)) * angle_increment)
    theta = np.mod(angle_offset_deg - phi_deg, 360.0)
    dist = np.where(np.isfinite(r) & (r > 0), r * 1000.0, 0.0)
    order = np.argsort(theta, kind="stable")
    return theta[order], dist[order]


class RplidarEmulator:
    """The device on a pty under `link`; a background thread serves it (see module doc)."""

    def __init__(
        self,
        link: Path,
        angle_deg: np.ndarray,
        dist_mm: np.ndarray,
        *,
        rate_hz: float = 10.0,
        model: int = 0x18,
        firmware: tuple[int, int] = (1, 29),
        hardware: int = 7,
        serial_number: bytes = bytes(range(16)),
        start_fraction: float = 0.37,
    ) -> None:
        self.link = Path(link)
        self.info = DeviceInfo(model, firmware, hardware, serial_number)
        self.rate_hz = rate_hz
        self.start_fraction = start_fraction
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._rx = b""
        self._out = b""  # responses waiting to be written, before any node
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rng = np.random.default_rng(1)
        self.set_scene(angle_deg, dist_mm)
        self._boot()
        self.stalled = False
        self._inject = b""
        self._corrupt = 0
        self._drop = 0
        self.requests: list[tuple[int, bytes]] = []
        self.counters = dict.fromkeys(
            ("nodes", "bytes", "revolutions", "overrun_bytes", "bad_requests", "plugs"), 0
        )

    # ------------------------------------------------------------------ building
    @classmethod
    def from_ranges(
        cls,
        link: Path,
        ranges: np.ndarray,
        angle_min: float,
        angle_increment: float,
        **kw: Any,
    ) -> RplidarEmulator:
        theta, dist = device_order(ranges, angle_min, angle_increment)
        return cls(link, theta, dist, **kw)

    @classmethod
    def from_scenario(
        cls,
        link: Path,
        scenario: Scenario,
        chair: ChairProfile,
        pose: Pose2D,
        step_deg: float = 1.0,
        **kw: Any,
    ) -> RplidarEmulator:
        """Ranges of `Raycaster.scan` over a full turn (no noise) at `pose`."""
        lidar = dataclasses.replace(
            chair.lidar, fov_deg=360.0 - step_deg, step_deg=step_deg, noise_sigma=0.0, dropout=0.0
        )
        ray = Raycaster(scenario, dataclasses.replace(chair, lidar=lidar), scale=0.05)
        a_min, a_inc, _ = ray.scan_angles()
        return cls.from_ranges(link, ray.scan(pose), a_min, a_inc, **kw)

    def set_scene(self, angle_deg: np.ndarray, dist_mm: np.ndarray) -> None:
        """The revolution to stream from now on (a chair that moved, a person walking by)."""
        n = len(angle_deg)
        if n < 8:
            raise ValueError(f"a revolution needs at least 8 nodes, got {n}")
        start = np.zeros(n, dtype=bool)
        start[0] = True
        quality = np.where(np.asarray(dist_mm) > 0, QUALITY_VALID, 0)
        rev = np.frombuffer(encode_nodes(angle_deg, dist_mm, quality, start), np.uint8)
        with self._lock:
            self._rev = rev.reshape(n, NODE_LEN)
            self.nodes_per_rev = n

    # ------------------------------------------------------------------ device state
    def _boot(self) -> None:
        self.scanning = False
        self.pwm = 0
        self._k = 0
        self._credit = 0.0
        self._t_prev = time.monotonic()

    @property
    def motor_on(self) -> bool:
        return not self.stalled and (self.info.series < 2 or self.pwm > 0)

    @property
    def health(self) -> DeviceHealth:
        if self.stalled:
            return DeviceHealth(HEALTH_ERROR, STALL_ERROR_CODE)
        return DeviceHealth(HEALTH_GOOD, 0)

    @property
    def plugged(self) -> bool:
        return self._master is not None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> RplidarEmulator:
        self.plug()
        self._thread = threading.Thread(target=self._run, name="rplidar-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.unplug()

    def __enter__(self) -> RplidarEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def plug(self) -> None:
        """A new pty under the link (atomically replaced, as udev renames a link)."""
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            tmp = self.link.with_name(self.link.name + ".new")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(os.ttyname(slave))
            os.replace(tmp, self.link)
            self._master, self._slave = master, slave
            self._rx = self._out = b""
            self._boot()
            self.counters["plugs"] += 1

    def unplug(self) -> None:
        """Close the pty (the reader sees an I/O error) and remove the link."""
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    os.close(fd)
            self._master = self._slave = None
            self.link.unlink(missing_ok=True)
            self._boot()

    replug = plug

    # ------------------------------------------------------------------ faults
    def corrupt(self, nbytes: int) -> None:
        """Overwrite the next `nbytes` streamed bytes with random ones (same length)."""
        with self._lock:
            self._corrupt += nbytes

    def inject(self, data: bytes) -> None:
        """Insert bytes into the stream: the nodes after them are misaligned."""
        with self._lock:
            self._inject += data

    def drop(self, nbytes: int) -> None:
        """Lose the next `nbytes` bytes: a node is cut short."""
        with self._lock:
            self._drop += nbytes

    def stall(self) -> None:
        """The motor stops: no nodes; GET_HEALTH reports an error until `unstall`."""
        with self._lock:
            self.stalled = True

    def unstall(self) -> None:
        with self._lock:
            self.stalled = False

    def reboot(self) -> None:
        """The firmware restarts by itself: banner, scan stopped, motor PWM 0."""
        with self._lock:
            self._boot()
            self._out += BANNER

    # ------------------------------------------------------------------ serving
    def _answer(self, cmd: int, payload: bytes) -> None:
        self.requests.append((cmd, payload))
        if cmd == CMD_GET_INFO:
            self._out += Descriptor(INFO_LEN, SEND_SINGLE, ANS_DEVINFO).pack() + self.info.pack()
        elif cmd == CMD_GET_HEALTH:
            self._out += Descriptor(HEALTH_LEN, SEND_SINGLE, ANS_DEVHEALTH).pack()
            self._out += self.health.pack()
        elif cmd in (CMD_SCAN, CMD_FORCE_SCAN):
            self._out += SCAN_DESCRIPTOR.pack()
            self.scanning = True
            self._k = int(self.start_fraction * self.nodes_per_rev)
            self._credit = 0.0
            self._t_prev = time.monotonic()
        elif cmd == CMD_STOP:
            self.scanning = False
        elif cmd == CMD_RESET:
            self._boot()
            self._out += BANNER
        elif cmd == CMD_SET_MOTOR_PWM and len(payload) == 2:
            self.pwm = struct.unpack("<H", payload)[0]

    def _parse_requests(self) -> None:
        buf = self._rx
        while True:
            i = buf.find(bytes((SYNC,)))
            if i < 0:
                buf = b""
                break
            buf = buf[i:]
            if len(buf) < 2:
                break
            cmd = buf[1]
            if not cmd & CMDFLAG_HAS_PAYLOAD:
                self._answer(cmd, b"")
                buf = buf[2:]
                continue
            if len(buf) < 3 or len(buf) < 4 + buf[2]:
                break
            size = buf[2]
            body, check = buf[: 3 + size], buf[3 + size]
            x = 0
            for b in body:
                x ^= b
            if x == check:
                self._answer(cmd, bytes(body[3:]))
            else:
                self.counters["bad_requests"] += 1
            buf = buf[4 + size :]
        self._rx = buf

    def _stream(self, now: float) -> bytes:
        """The nodes due since the last tick, with the pending faults applied."""
        self._credit = min(
            self._credit + (now - self._t_prev) * self.rate_hz * self.nodes_per_rev,
            MAX_BURST_S * self.rate_hz * self.nodes_per_rev,
        )
        self._t_prev = now
        if not (self.scanning and self.motor_on):
            self._credit = 0.0
            return b""
        n = int(self._credit)
        self._credit -= n
        if n == 0:
            return b""
        k = np.arange(self._k, self._k + n)
        self.counters["revolutions"] += int(np.count_nonzero(k % self.nodes_per_rev == 0))
        self._k += n
        self.counters["nodes"] += n
        data = self._rev[k % self.nodes_per_rev].tobytes()
        if self._drop:
            cut = min(self._drop, len(data))
            data, self._drop = data[cut:], self._drop - cut
        if self._corrupt:
            m = min(self._corrupt, len(data))
            data = self._rng.integers(0, 256, m, dtype=np.uint8).tobytes() + data[m:]
            self._corrupt -= m
        if self._inject:
            data, self._inject = self._inject + data, b""
        return data

    def _write(self, data: bytes) -> None:
        assert self._master is not None
        try:
            sent = os.write(self._master, data)
        except BlockingIOError:
            sent = 0
        except OSError:
            return
        self.counters["bytes"] += sent
        self.counters["overrun_bytes"] += len(data) - sent  # a UART would drop them too

    def _run(self) -> None:
        while not self._stop.is_set():
            master = self._master
            if master is None:
                time.sleep(TICK_S)
                continue
            try:
                ready, _, _ = select.select([master], [], [], TICK_S)
            except (OSError, ValueError):  # closed under us by unplug()
                continue
            with self._lock:
                if self._master != master:
                    continue
                if ready:
                    with contextlib.suppress(OSError):  # BlockingIOError included
                        self._rx += os.read(master, 4096)
                    self._parse_requests()
                out, self._out = self._out, b""
                out += self._stream(time.monotonic())
                if out:
                    self._write(out)


__all__ = ["BANNER", "RplidarEmulator", "device_order"]
