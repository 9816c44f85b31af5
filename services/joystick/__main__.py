"""`forcefield joystick`: the joystick gateway, publishing `joystick` at 50 Hz.

Sources (`--set source=...`): a virtual driver profile (`proficient`, `novice`,
`cautious`: follows the scenario's route from `sim/truth`, never sees obstacles),
`serial:<port>` (the chair controller's bridge), `js:<path>` or `joystick`
(/dev/input/js0), `keyboard`, `replay:<file>` (the `/joystick` channel of a recording,
at its original timing with fresh stamps, then neutral). A source silent for `silence_s`
(100 ms) gives neutral, with the reason in the sample's header.frame_id (e.g. "serial:/dev/
ttyUSB0 neutral: serial: no frame for 100 ms") and in the log; a virtual driver without a
fresh pose gives neutral too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import sys
import time
from dataclasses import dataclass

from services.joystick.sources import neutral, neutral_on_silence, open_source
from services.joystick.virtual import PROFILES, VirtualDriver
from shared import contract, messages
from shared.bus import Publisher
from shared.config import ChairProfile, ConfigError, Params, bounded, contract_limit, require
from shared.freshness import SequenceGuard
from shared.scenario import load_scenario
from shared.schema import did_you_mean
from shared.service import ServiceContext, run_service
from shared.types import JoystickDemand, Pose2D

POSE_TIMEOUT_S = 0.2
RUN_END_KINDS = frozenset({"goal", "time_limit", "drop", "no_progress"})
REASON_LOG_S = 5.0


@dataclass
class JoystickParams(Params):
    source: str = "proficient"
    scenario: str = "desk-approach"  # the route a virtual driver follows
    seed: int = 0
    rate_hz: float = bounded(50.0, gt=0.0, le=1000.0)
    # s of a silent device before neutral: a stick position is never passed on older than
    # the arbiter would accept the sample that carries it
    silence_s: float = bounded(
        0.1, gt=0.0, le=contract_limit(contract.JOYSTICK_TIMEOUT_S, "joystick timeout")
    )

    def validate(self) -> None:
        kinds = ("serial:", "js:", "joystick", "keyboard", "virtual:", "replay:")
        require(
            self.source in PROFILES or self.source.startswith(kinds),
            "source",
            f"unknown source {self.source!r}{did_you_mean(self.source, PROFILES)}"
            f" (virtual: {', '.join(PROFILES)}; or"
            " serial:<port>, js:<path>, joystick, keyboard, replay:<file>)",
        )


class VirtualSource:
    """A virtual driver fed with the sim's ground-truth pose (what a person sees)."""

    def __init__(self, chair: ChairProfile, params: JoystickParams) -> None:
        scn = load_scenario(params.scenario)
        self.driver = VirtualDriver.for_scenario(scn, params.source, params.seed, chair.drive)
        self.name = self.driver.name
        self.pose: Pose2D | None = None
        self.motion = None
        self.pose_ns = 0
        self.t0_ns: int | None = None
        self.run_ended = ""  # the run's end (goal, time_limit, ...): the stick is let go

    def take(self, msg) -> None:  # noqa: ANN001
        self.pose = messages.odometry_pose(msg)
        self.motion = messages.odometry_motion(msg)
        self.pose_ns = messages.stamp_ns(msg)

    def on_event(self, msg) -> None:  # noqa: ANN001
        if msg.kind in RUN_END_KINDS and not self.run_ended:
            self.run_ended = msg.kind

    def demand(self, now_ns: int) -> tuple[JoystickDemand, str | None]:
        if self.run_ended:
            return neutral(self.name), f"virtual: the run ended ({self.run_ended}); stick let go"
        if self.pose is None:
            return neutral(self.name), "virtual: no pose from sim/truth yet"
        if now_ns - self.pose_ns > POSE_TIMEOUT_S * 1e9:
            return neutral(self.name), "virtual: sim/truth is stale"
        if self.t0_ns is None:  # the run's clock starts at the first fresh pose
            self.t0_ns = self.pose_ns
        try:
            d = self.driver.step((self.pose_ns - self.t0_ns) / 1e9, self.pose, self.motion)
        except ValueError as exc:
            return neutral(self.name), str(exc)
        if not (math.isfinite(d.speed) and math.isfinite(d.turn)):
            return neutral(self.name), "virtual: no finite demand for this pose"
        return d, None


def device_state(device, name: str) -> dict:  # noqa: ANN001
    """The source's device for the stats' `devices` (what `up` marks when missing)."""
    return {
        "role": "joystick",
        "path": name,
        "connected": bool(device.connected),
        "detail": getattr(device, "detail", "") or ("" if device.connected else "not connected"),
    }


def serve(ctx: ServiceContext) -> None:
    params: JoystickParams = ctx.params  # type: ignore[assignment]
    bus = ctx.bus
    pub = bus.publisher("joystick")
    if params.source.startswith("replay:"):
        replay_joystick(ctx, params, pub)
        return
    guard = SequenceGuard()
    virtual = None
    device = None
    if params.source in PROFILES or params.source.startswith("virtual:"):
        virtual = VirtualSource(ctx.chair, params)
        bus.subscribe(["sim/truth", "sim/events"])
        name = virtual.name
    else:
        if not params.source.startswith("keyboard"):
            bus.claim("joystick", "joystick gateway on a device")
        device = open_source(params.source, ctx.log)
        name = params.source
    neutral_count = {"neutral": 0}
    bus.extra_stats = lambda: {
        "source": name,
        "neutral_published": neutral_count["neutral"],
        "device": dict(getattr(device, "counters", {}) or {}),
        "devices": [device_state(device, name)] if hasattr(device, "connected") else [],
    }
    ctx.log.info("joystick source %s at %.0f Hz", name, params.rate_hz)
    last: JoystickDemand | None = None
    last_ns: int | None = None
    reason_logged: dict[str, float] = {}
    period = 1.0 / params.rate_hz
    next_tick = time.monotonic()
    try:
        while not ctx.stopping:
            wait = max(0.0, next_tick - time.monotonic())
            if device is not None:
                sample = device.poll(min(wait, 0.01))
                if sample is not None:
                    last, last_ns = sample, time.time_ns()
                bus.poll(0)  # parameter and stats queries
            else:
                for r in bus.poll(wait):
                    if not guard.accept(r.topic, r.envelope):
                        continue
                    if r.topic == "sim/truth":
                        virtual.take(r.msg)
                    elif r.topic == "sim/events":
                        virtual.on_event(r.msg)
            if time.monotonic() < next_tick:
                continue
            next_tick += period
            if next_tick < time.monotonic():
                next_tick = time.monotonic() + period
            now_ns = time.time_ns()
            if virtual is not None:
                out, reason = virtual.demand(now_ns)
            else:
                out, reason = neutral_on_silence(last, last_ns, now_ns, name, params.silence_s)
            if reason:
                neutral_count["neutral"] += 1
            if reason and time.monotonic() - reason_logged.get(reason, -1e9) > REASON_LOG_S:
                level = (
                    logging.INFO if virtual is not None and virtual.run_ended else logging.WARNING
                )
                ctx.log.log(level, "neutral: %s", reason)
                reason_logged[reason] = time.monotonic()
            if reason:  # the reason travels with the sample (header.frame_id) and is recorded
                out = dataclasses.replace(out, source=f"{name} neutral: {reason}")
            pub.put(messages.joy(out, now_ns))
    finally:
        if device is not None:
            device.close()


def replay_joystick(ctx: ServiceContext, params: JoystickParams, pub: Publisher) -> None:
    """`replay:<file>`: the recorded joystick samples at their original times, restamped
    with their recorded age (`shared/recording.py`); neutral at `rate_hz` after."""
    from shared import recording as player

    path = params.source[len("replay:") :]
    try:
        rec = player.Recording(path)
        clock = None
        for m in player.prefetched(rec.messages(["joystick"]), ctx.stop):
            with contextlib.suppress(messages.DecodeError):
                if clock is None:  # the first encode builds the serialiser: before the clock
                    player.restamp("joystick", m.payload, m.log_ns, 0)
                    clock = player.Clock(m.log_ns, time.monotonic_ns())
                if not player.wait_until(clock.due_ns(m.log_ns), ctx.stop, ctx.bus.poll):
                    return
                pub.put_raw(player.restamp("joystick", m.payload, m.log_ns, time.time_ns()))
    except player.RecordingError as exc:
        raise ConfigError(f"source replay:{path}: {exc}") from None
    ctx.log.warning("replay: end of %s%s; neutral from now", path, " (cut off)" * rec.truncated)
    while not ctx.stopping:
        pub.put(messages.joy(neutral(f"replay:{path}"), time.time_ns()))
        ctx.sleep(1.0 / params.rate_hz)
        ctx.bus.poll(0)


HELP = """The joystick gateway, at 50 Hz. source: a virtual driver (proficient, novice,
cautious: follows the scenario's route and never sees obstacles), serial:<port> (the
chair controller's bridge), js:<path> or joystick (/dev/input/js0), keyboard, or
replay:<file> (the joystick of a recording). A source that falls silent for silence_s
gives a neutral stick, and says why in the log."""


def main(argv: list[str] | None = None) -> int:
    return run_service("joystick", serve, JoystickParams(), argv, HELP, check=check)


def check(_settings: object, params: JoystickParams) -> None:
    """A virtual driver's route: its scenario must load."""
    if params.source in PROFILES or params.source.startswith("virtual:"):
        load_scenario(params.scenario)


if __name__ == "__main__":
    sys.exit(main())
