"""The serial link to the chair controller's bridge module (docs/serial-protocol.md).

Common to the joystick gateway (JOYSTICK frames in), the motor driver (MOTOR_DEMAND and
HEARTBEAT frames out) and the single-port bridge, which owns the module's one port.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import serial

from shared.bridge import Frame, FrameParser, HeartbeatFrame, MotorDemandFrame, encode

log = logging.getLogger("forcefield.serial")

REOPEN_INTERVAL_S = 0.2


class DeviceBusy(Exception):
    """Another process holds the device (an exclusive lock): refuse to run beside it."""


@dataclass(frozen=True)
class DeviceIdentity:
    """What a device path names, to tell on a reopen whether it is still the same device.

    `node` and `born_ns` are the device node's (a pty number or a /dev/ttyUSB0 reused by
    another device is a node made anew: another ctime); `hardware` the USB adapter's
    vendor, product, serial number and interface, which a replug of the same adapter keeps;
    `link` the path's own inode and ctime when it is a symlink (a stable name that its
    keeper, udev or `forcefield bridge`, re-made for a new device).
    """

    path: str
    node: tuple[int, int, int]
    born_ns: int
    hardware: tuple[str, ...] | None = None
    link: tuple[int, int] | None = None

    def describe(self) -> str:
        if self.hardware:
            return "USB " + ":".join(p for p in self.hardware[:3] if p)
        return f"device {os.major(self.node[2])}:{os.minor(self.node[2])}"


def _usb_identity(rdev: int) -> tuple[str, ...] | None:
    """Vendor, product, serial and interface of the USB device behind a char device."""
    try:
        d = Path(f"/sys/dev/char/{os.major(rdev)}:{os.minor(rdev)}").resolve(strict=True)
    except OSError:
        return None
    iface = ""
    for p in (d, *d.parents):
        if not iface and (p / "bInterfaceNumber").is_file():
            iface = (p / "bInterfaceNumber").read_text().strip()
        if (p / "idVendor").is_file():

            def attr(name: str, p: Path = p) -> str:
                with contextlib.suppress(OSError):
                    return (p / name).read_text().strip()
                return ""

            return (attr("idVendor"), attr("idProduct"), attr("serial"), iface)
    return None


def identify(path: str) -> DeviceIdentity:
    """The identity of what `path` names now (OSError when it names nothing)."""
    st = os.stat(path)
    lst = os.lstat(path)
    link = (lst.st_ino, lst.st_ctime_ns) if os.path.islink(path) else None
    return DeviceIdentity(
        path, device_identity(st), st.st_ctime_ns, _usb_identity(st.st_rdev), link
    )


def same_device(old: DeviceIdentity, new: DeviceIdentity) -> bool:
    """May a driver that had `old` open write to `new`? A USB adapter must be the same
    adapter; a device without one the same node, unless its stable name was re-made."""
    if old.hardware or new.hardware:
        return old.hardware == new.hardware
    if old.node == new.node and old.born_ns == new.born_ns:
        return True
    return new.link is not None and new.link != old.link


class DeviceGuard:
    """One driver's memory of its device: on every reopen, the path must still name it.

    `check()` before opening (None, or why not to open: the path now names another
    device, say a terminal given the same /dev/pts number); `opened(fd)` after, which
    also catches a path swapped between the check and the open.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self.known: DeviceIdentity | None = None
        self._pending: DeviceIdentity | None = None
        self.refused = 0

    def check(self) -> str | None:
        new = identify(self.path)
        if self.known is not None and not same_device(self.known, new):
            self.refused += 1
            return (
                f"{self.path} now names another device ({new.describe()}, born"
                f" {time.strftime('%H:%M:%S', time.localtime(new.born_ns / 1e9))}; was"
                f" {self.known.describe()}): not opening it"
            )
        self._pending = new
        return None

    def opened(self, fd: int) -> str | None:
        pending, self._pending = self._pending, None
        if pending is None or device_identity(os.fstat(fd)) != pending.node:
            self.refused += 1
            return f"{self.path} changed while it was being opened: not using it"
        self.known = pending
        return None


def lock_device(fd: int, path: str) -> None:
    """An exclusive lock on an open device (as pyserial's exclusive=True takes): a second
    owner on this host gets `DeviceBusy` instead of sharing the device."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise DeviceBusy(f"{path} is held by another process; refusing to share it") from None
        raise


class WrongDevice(OSError):
    """The path now names another device than the one the driver had: not opened."""


def open_port(guard: DeviceGuard, baud: int, **kwargs: object) -> serial.Serial:
    """Open `guard.path` (exclusively locked) only if it still names the guard's device.

    Raises `WrongDevice` (nothing opened, nothing written), `DeviceBusy` (another process
    holds it) or the open's own error (OSError, SerialException: absent, no permission).
    """
    refused = guard.check()
    if refused is not None:
        raise WrongDevice(refused)
    try:
        ser = serial.Serial(guard.path, baud, exclusive=True, **kwargs)
    except serial.SerialException as exc:
        if getattr(exc, "errno", None) in (errno.EWOULDBLOCK, errno.EAGAIN) or (
            "exclusively lock" in str(exc)
        ):
            raise DeviceBusy(
                f"{guard.path} is held by another process; refusing to share it"
            ) from None
        raise
    refused = guard.opened(ser.fileno())
    if refused is not None:
        with contextlib.suppress(OSError, serial.SerialException):
            ser.close()
        raise WrongDevice(refused)
    return ser


class SerialBridge:
    """The serial link to the chair controller's bridge module, reconnecting on unplug.

    Reads frames with `FrameParser`; writes MOTOR_DEMAND and HEARTBEAT frames. An unplug
    shows as a read error, a SerialException, or the port path vanishing or pointing to
    another device; then the port is closed and reopened every `reopen_interval` s.
    """

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        reopen_interval: float = REOPEN_INTERVAL_S,
        write_timeout: float = 0.02,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
    ) -> None:
        self.log = logger or log
        self.port = port
        self.baud = baud
        self.name = f"serial:{port}"
        self.reopen_interval = reopen_interval
        self.write_timeout = write_timeout
        self.parser = FrameParser()
        self._clock = clock
        self._ser: serial.Serial | None = None
        self._ident: tuple[int, int, int] | None = None
        self.guard = DeviceGuard(port)
        self.detail = "not opened yet"  # why it is not connected, for the stats and status
        self._next_open = 0.0
        self._next_check = 0.0
        self._outage_logged = False
        self._tx_seq = 0
        self._link = dict.fromkeys(
            ("opens", "open_failures", "disconnects", "write_errors", "bytes_in", "sent"), 0
        )
        self._refused_logged = False
        self._try_open()

    @property
    def connected(self) -> bool:
        return self._ser is not None

    def fileno(self) -> int | None:
        """The open port's descriptor, for a caller's select (None while disconnected)."""
        return self._ser.fileno() if self._ser is not None else None

    @property
    def counters(self) -> dict[str, int]:
        """Link counters (opens, disconnects, ...) and the parser's error counters."""
        return {**self._link, "wrong_device": self.guard.refused, **self.parser.counters}

    def device(self) -> dict[str, object]:
        """The device's state for the service's stats: path, connected, why not."""
        return {"path": self.port, "connected": self.connected, "detail": self.detail}

    def _try_open(self) -> None:
        now = self._clock()
        if now < self._next_open:
            return
        try:
            ser = open_port(self.guard, self.baud, timeout=0, write_timeout=self.write_timeout)
            self._ident = device_identity(os.fstat(ser.fileno()))
        except WrongDevice as exc:
            self._link["open_failures"] += 1
            self._next_open = now + self.reopen_interval
            self.detail = str(exc)
            if not self._refused_logged:
                self.log.warning("%s: %s; waiting for the device", self.name, exc)
                self._refused_logged = True
            return
        except (OSError, serial.SerialException, ValueError) as exc:
            self._link["open_failures"] += 1
            self._next_open = now + self.reopen_interval
            self.detail = f"cannot open: {exc}"
            if not self._outage_logged:
                self.log.warning(
                    "%s: cannot open (%s); retrying every %.1f s",
                    self.name,
                    exc,
                    self.reopen_interval,
                )
                self._outage_logged = True
            return
        self._ser = ser
        self.detail = ""
        self._refused_logged = False
        self._link["opens"] += 1
        self._next_check = now + 0.5
        if self._outage_logged:
            self.log.warning("%s: reconnected", self.name)
        self._outage_logged = False
        self._on_connect()

    def _on_connect(self) -> None:
        """Hook for subclasses: a new connection starts a new sequence."""

    def _disconnect(self, reason: str) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()
        self.parser.reset()
        self._link["disconnects"] += 1
        self._next_open = self._clock() + self.reopen_interval
        self.detail = f"lost: {reason}"
        if not self._outage_logged:
            self.log.warning(
                "%s: lost (%s); reopening every %.1f s", self.name, reason, self.reopen_interval
            )
            self._outage_logged = True

    def _check_path(self) -> None:
        """Notice a port that vanished or now names another device (a replugged adapter)."""
        if self._ser is None or self._clock() < self._next_check:
            return
        self._next_check = self._clock() + 0.5
        try:
            ident = device_identity(os.stat(self.port))
        except OSError:
            self._disconnect("port vanished")
            return
        if ident != self._ident:
            self._disconnect("port now names another device")

    def read_frames(self, timeout: float) -> list[Frame]:
        """Wait up to `timeout` s for bytes; return the frames they complete (maybe [])."""
        deadline = self._clock() + max(0.0, timeout)
        while True:
            now = self._clock()
            if self._ser is None:
                self._try_open()
                if self._ser is None:
                    if now >= deadline:
                        return []
                    time.sleep(max(0.0, min(deadline, self._next_open) - now) or 0.001)
                    continue
            ser = self._ser
            try:
                ready, _, _ = select.select([ser.fileno()], [], [], max(0.0, deadline - now))
                data = ser.read(4096) if ready else b""
            except (OSError, serial.SerialException, TypeError, ValueError) as exc:
                self._disconnect(str(exc) or type(exc).__name__)
                continue
            if data:
                self._link["bytes_in"] += len(data)
                frames = self.parser.feed(data)
                if frames:
                    return frames
            if self._clock() >= deadline:
                self._check_path()
                return []

    def send(self, frame: Frame) -> bool:
        """Write one binary frame; False (and counted) when not connected or it fails."""
        ser = self._ser
        if ser is None:
            self._try_open()
            ser = self._ser
            if ser is None:
                self._link["write_errors"] += 1
                return False
        try:
            ser.write(encode(frame))
        except serial.SerialTimeoutException:
            self._link["write_errors"] += 1
            return False
        except (OSError, serial.SerialException) as exc:
            self._link["write_errors"] += 1
            self._disconnect(f"write failed: {exc}")
            return False
        self._link["sent"] += 1
        return True

    def _next_seq(self) -> int:
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFFFF
        return seq

    def send_motor_demand(self, left: float, right: float, flags: int = 0) -> bool:
        """Wheel demands in m/s (clamped to the wire's int16 mm/s by the caller's limits)."""
        return self.send(MotorDemandFrame(self._next_seq(), left, right, flags))

    def send_heartbeat(self, uptime_ms: int) -> bool:
        return self.send(HeartbeatFrame(self._next_seq(), uptime_ms & 0xFFFFFFFF))

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()

    def __enter__(self) -> SerialBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def device_identity(st: os.stat_result) -> tuple[int, int, int]:
    """What names a device node: a path reused by another device gives another identity."""
    return (st.st_dev, st.st_ino, st.st_rdev)
