"""`forcefield bridge`: owns the bridge module's one serial port, serves it as two links.

For a bridge with a single port (most USB-serial modules): the joystick gateway and the
motor driver each open their own link, a pty whose name this service keeps at
`joystick_link` and `motor_link` (symlinks, like the udev names of a two-port adapter),
and run exactly as they do on two ports. Frames are routed by type (`core.Routing`);
bytes a link's reader leaves unread for `stale_s` are flushed, so nothing old is read
later as new. The port reconnects after an unplug (`SerialBridge`); meanwhile the links
stay and carry nothing, so the gateway gives neutral after its 100 ms of silence and
the controller's own watchdog stops the chair. If this process dies, both links vanish:
the same as unplugging the module.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import sys
import termios
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from services.bridge.core import JOYSTICK_LINK, LINKS, MOTOR_LINK, Backlog, Routing
from shared import contract
from shared.bridge import Frame, FrameParser, encode
from shared.config import ConfigError, Params, bounded, contract_limit, require
from shared.service import ServiceContext, run_service

LOOP_S = 0.01


@dataclass
class BridgeParams(Params):
    port: str = "/dev/forcefield-bridge"
    baud: int = 115200
    joystick_link: str = "/run/forcefield/bridge-joystick"
    motor_link: str = "/run/forcefield/bridge-motor"
    # s: bytes left unread longer are flushed, never read later as a new stick position
    stale_s: float = bounded(
        0.1, gt=0.0, le=contract_limit(contract.JOYSTICK_TIMEOUT_S, "joystick timeout")
    )
    reopen_interval: float = 0.2

    def validate(self) -> None:
        require(bool(self.port), "port", "must name the serial port")
        require(self.baud > 0, "baud", f"must be > 0, got {self.baud}")
        for key in ("joystick_link", "motor_link"):
            require(bool(getattr(self, key)), key, "must name a path for the link")
        require(
            self.joystick_link != self.motor_link,
            "motor_link",
            f"must differ from joystick_link ({self.joystick_link})",
        )
        require(
            self.reopen_interval > 0,
            "reopen_interval",
            f"must be > 0 s, got {self.reopen_interval}",
        )


class PtyLink:
    """One link: a pty pair whose slave's name sits at `path`; we keep the master.

    We also hold the slave open so the master never reads EIO while the link's owner
    is away (restarting); its unread input is then flushed by the backlog rule.
    """

    def __init__(self, name: str, path: Path, stale_s: float) -> None:
        self.name = name
        self.path = path
        self.parser = FrameParser()
        self.backlog = Backlog(stale_s)
        self.counters = {"bytes_in": 0, "bytes_out": 0, "write_drops": 0, "flushed": 0}
        path.parent.mkdir(parents=True, exist_ok=True)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no line editing: the bytes pass as they are
        os.set_blocking(self.master, False)
        tmp = path.with_name(path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(self.slave))
        tmp.replace(path)

    def pending(self) -> int:
        """Bytes written to the link that its owner has not read yet."""
        buf = fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0")
        return int.from_bytes(buf, sys.byteorder)

    def flush_if_stale(self, now: float) -> None:
        pending = self.pending()
        if self.backlog.stale(now, pending):
            termios.tcflush(self.slave, termios.TCIFLUSH)
            self.counters["flushed"] += pending

    def write(self, frames: list[Frame]) -> None:
        for f in frames:
            data = encode(f)
            try:
                os.write(self.master, data)
                self.counters["bytes_out"] += len(data)
            except BlockingIOError:
                self.counters["write_drops"] += 1

    def read_frames(self) -> list[Frame]:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return []
        except OSError as exc:
            if exc.errno == errno.EIO:
                return []
            raise
        self.counters["bytes_in"] += len(data)
        return self.parser.feed(data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            if self.path.is_symlink() and os.readlink(self.path) == os.ttyname(self.slave):
                self.path.unlink()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def serve(ctx: ServiceContext) -> None:
    from shared.serial_link import SerialBridge

    p: BridgeParams = ctx.params  # type: ignore[assignment]
    ctx.bus.claim("bridge", "bridge service")  # before its links replace another's
    routing = Routing()
    links: dict[str, PtyLink] = {}
    for name, path in ((JOYSTICK_LINK, p.joystick_link), (MOTOR_LINK, p.motor_link)):
        try:
            links[name] = PtyLink(name, Path(path), p.stale_s)
        except OSError as exc:
            for link in links.values():
                link.close()
            raise ConfigError(f"{name}_link: cannot make the link {path}: {exc}") from None
    port = SerialBridge(p.port, p.baud, reopen_interval=p.reopen_interval, logger=ctx.log)
    ctx.log.info(
        "bridge %s: joystick link %s, motor link %s", p.port, p.joystick_link, p.motor_link
    )
    ctx.bus.extra_stats = lambda: {
        "connected": port.connected,
        "port": port.counters,
        "devices": [{"role": "bridge port", **port.device()}],
        "routing": dict(routing.counters),
        "links": {name: dict(link.counters) for name, link in links.items()},
    }
    masters = {link.master: link for link in links.values()}
    try:
        while not ctx.stopping:
            fds = list(masters)
            port_fd = port.fileno()
            if port_fd is not None:
                fds.append(port_fd)
            ready, _, _ = select.select(fds, [], [], LOOP_S)
            for fd in ready:
                if fd in masters:
                    link = masters[fd]
                    for frame in routing.to_port(link.name, link.read_frames()):
                        port.send(frame)
            for name, frames in routing.from_port(port.read_frames(0)).items():
                links[name].write(frames)
            now = time.monotonic()
            for name in LINKS:
                links[name].flush_if_stale(now)
            ctx.bus.poll(0)
    finally:
        port.close()
        for link in links.values():
            link.close()


HELP = """For a bridge module with a single serial port: this service owns the port and
offers it to the joystick gateway and the motor driver as two links (joystick_link and
motor_link), as a two-port adapter would. It reconnects after an unplug; meanwhile the
links carry nothing, so the joystick goes neutral and the controller's own watchdog stops
the chair."""


def main(argv: list[str] | None = None) -> int:
    return run_service("bridge", serve, BridgeParams(), argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
