"""The serial link to the chair controller's bridge module (docs/serial-protocol.md).

Common to the joystick gateway (JOYSTICK frames in), the motor driver (MOTOR_DEMAND and
HEARTBEAT frames out) and the single-port bridge, which owns the module's one port.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import time
from collections.abc import Callable

import serial

from shared.bridge import Frame, FrameParser, HeartbeatFrame, MotorDemandFrame, encode

log = logging.getLogger("forcefield.joystick")

REOPEN_INTERVAL_S = 0.2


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
    ) -> None:
        self.port = port
        self.baud = baud
        self.name = f"serial:{port}"
        self.reopen_interval = reopen_interval
        self.write_timeout = write_timeout
        self.parser = FrameParser()
        self._clock = clock
        self._ser: serial.Serial | None = None
        self._ident: tuple[int, int, int] | None = None
        self._next_open = 0.0
        self._next_check = 0.0
        self._outage_logged = False
        self._tx_seq = 0
        self._link = dict.fromkeys(
            ("opens", "open_failures", "disconnects", "write_errors", "bytes_in", "sent"), 0
        )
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
        return {**self._link, **self.parser.counters}

    def _try_open(self) -> None:
        now = self._clock()
        if now < self._next_open:
            return
        try:
            ser = serial.Serial(self.port, self.baud, timeout=0, write_timeout=self.write_timeout)
            self._ident = device_identity(os.fstat(ser.fileno()))
        except (OSError, serial.SerialException, ValueError) as exc:
            self._link["open_failures"] += 1
            self._next_open = now + self.reopen_interval
            if not self._outage_logged:
                log.warning(
                    "%s: cannot open (%s); retrying every %.1f s",
                    self.name,
                    exc,
                    self.reopen_interval,
                )
                self._outage_logged = True
            return
        self._ser = ser
        self._link["opens"] += 1
        self._next_check = now + 0.5
        if self._outage_logged:
            log.warning("%s: reconnected", self.name)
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
        if not self._outage_logged:
            log.warning(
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
