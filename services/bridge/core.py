"""One serial port, two owners: which frame goes where (pure: no I/O, no clock).

A bridge module with a single USB serial port carries both directions of the protocol
(docs/serial-protocol.md), but a port has one owner. `forcefield bridge` owns it and
serves two links in its place, one to the joystick gateway and one to the motor driver,
so each keeps the port it would have on a two-port adapter. This module decides what
crosses: from the port, JOYSTICK frames to the joystick link, MOTOR_STATE frames to the
motor link, HEARTBEATs to both; to the port, only what the motor driver may send
(MOTOR_DEMAND, HEARTBEAT). Anything else is dropped and counted.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from shared.bridge import Frame, HeartbeatFrame, JoystickFrame, MotorDemandFrame, MotorStateFrame

JOYSTICK_LINK = "joystick"
MOTOR_LINK = "motor"
LINKS = (JOYSTICK_LINK, MOTOR_LINK)

_FROM_PORT: dict[type, tuple[str, ...]] = {
    JoystickFrame: (JOYSTICK_LINK,),
    MotorStateFrame: (MOTOR_LINK,),
    HeartbeatFrame: LINKS,
}
_TO_PORT: dict[str, tuple[type, ...]] = {
    MOTOR_LINK: (MotorDemandFrame, HeartbeatFrame),
    JOYSTICK_LINK: (),  # the joystick gateway only listens
}


@dataclass
class Routing:
    """Routes frames between the port and the links, counting per link and kind."""

    counters: Counter = field(default_factory=Counter)

    def from_port(self, frames: list[Frame]) -> dict[str, list[Frame]]:
        out: dict[str, list[Frame]] = {link: [] for link in LINKS}
        for f in frames:
            links = _FROM_PORT.get(type(f), ())
            if not links:
                self.counters["port_unrouted"] += 1
            for link in links:
                out[link].append(f)
                self.counters[f"to_{link}"] += 1
        return out

    def to_port(self, link: str, frames: list[Frame]) -> list[Frame]:
        allowed = _TO_PORT[link]
        keep = [f for f in frames if isinstance(f, allowed)]
        self.counters[f"from_{link}"] += len(keep)
        self.counters[f"{link}_refused"] += len(frames) - len(keep)
        return keep


class Backlog:
    """Bytes a link's reader has left unread for `max_age` s are stale: flush them.

    A joystick frame that waited in a link nobody reads (the gateway restarting) must not
    reach the gateway later as if it were new; it stamps what it reads on arrival.
    """

    def __init__(self, max_age: float) -> None:
        self.max_age = max_age
        self._since: float | None = None

    def stale(self, now: float, pending: int) -> bool:
        """Whether to flush, given the bytes unread now."""
        if pending <= 0:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        if now - self._since > self.max_age:
            self._since = None
            return True
        return False


__all__ = ["JOYSTICK_LINK", "LINKS", "MOTOR_LINK", "Backlog", "Routing"]
