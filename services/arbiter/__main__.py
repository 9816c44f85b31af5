"""`forcefield arbiter`: joystick + perception/layers + motor/state -> arbiter/command.

The shell around the pure DLAFF core (`dlaff.step`): it keeps the newest fresh input
of each kind, computes a command on every joystick sample and at least every
`period` seconds (so stale inputs turn into zero commands even when nothing arrives),
and publishes the field it acted on.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from services.arbiter.dlaff import ArbiterParams, joystick_to_body, speed_turn_actual, step
from services.arbiter.predictive import warm_up
from shared import messages
from shared.bus import Received
from shared.freshness import SequenceGuard
from shared.service import ServiceContext, run_service
from shared.types import JoystickDemand, LayeredRanges, Motion

PERIOD_S = 0.02


@dataclass
class Inputs:
    demand: JoystickDemand | None = None
    demand_ns: int | None = None
    layers: LayeredRanges | None = None
    motion: Motion | None = None
    motion_ns: int | None = None


def serve(ctx: ServiceContext) -> None:
    params: ArbiterParams = ctx.params  # type: ignore[assignment]
    if params.mode == "predictive":  # its compiled kernels: loaded (or built) now, not mid-loop
        t0 = time.monotonic()
        warm_up(ctx.chair, params.predict_params())
        ctx.log.info("predictive kernels ready in %.2f s", time.monotonic() - t0)
    bus = ctx.bus
    bus.subscribe(["joystick", "motor/state"], latest=["perception/layers"])
    cmd_pub = bus.publisher("arbiter/command")
    field_pub = bus.publisher("arbiter/field")
    guard = SequenceGuard()
    override = {"sum": 0.0, "n": 0}
    future: dict[str, int] = {}  # samples stamped further ahead than future_tolerance
    bus.extra_stats = lambda: {
        "rejected": guard.counts(),
        "future": dict(future),
        "override": override["sum"] / override["n"] if override["n"] else 0.0,
        "commands": override["n"],
    }
    inp = Inputs()
    next_tick = time.monotonic()
    while not ctx.stopping:
        triggered = False
        for r in bus.poll(max(0.0, next_tick - time.monotonic())):
            if not guard.accept(r.topic, r.envelope):
                continue
            if messages.stamp_ns(r.msg) - time.time_ns() > params.future_tolerance * 1e9:
                future[r.topic] = future.get(r.topic, 0) + 1  # never displaces a fresh input
                continue
            triggered |= take(inp, r)
        now = time.monotonic()
        if not triggered and now < next_tick:
            continue
        next_tick = now + PERIOD_S
        now_ns = time.time_ns()
        res = step(
            now_ns,
            inp.demand,
            inp.demand_ns,
            inp.layers,
            inp.motion,
            inp.motion_ns,
            ctx.chair,
            params,
        )
        demand = inp.demand or JoystickDemand(0.0, 0.0)
        if triggered:  # per joystick sample, as a trial in lockstep counts it
            override["sum"] += (
                abs(res.demand.left - res.wheels.left) + abs(res.demand.right - res.wheels.right)
            ) / (2 * ctx.chair.drive.max_speed)
            override["n"] += 1
        cmd_pub.put(
            messages.wheel_command_msg(
                now_ns,
                params.mode,
                demand,
                res.demand.left,
                res.demand.right,
                res.wheels.left,
                res.wheels.right,
                res.force,
                res.reason,
            )
        )
        if res.layers:
            v, w = (
                (inp.motion.v, inp.motion.w)
                if inp.motion
                else joystick_to_body(demand, ctx.chair.drive)
            )
            sa, ta = speed_turn_actual(v, w, ctx.chair.drive)
            field_pub.put(
                messages.field_msg(now_ns, params.mode, sa, ta, res.force, list(res.layers))
            )


def take(inp: Inputs, r: Received) -> bool:
    """Keep the newest input; True when it should trigger a command at once."""
    if r.topic == "joystick":
        inp.demand = messages.joystick_demand(r.msg)
        inp.demand_ns = messages.stamp_ns(r.msg)
        return True
    if r.topic == "perception/layers":
        inp.layers = messages.layered_ranges(r.msg)
    elif r.topic == "motor/state":
        inp.motion = messages.odometry_motion(r.msg)
        inp.motion_ns = messages.stamp_ns(r.msg)
    return False


HELP = """The assistance: takes the joystick, the obstacles around the chair (perception) and
the chair's motion, and damps each drive wheel by the force field of the assistance mode
(mode: none, dlaff2d, dlaff3d). It commands zero when the joystick is older than
joystick_timeout or the obstacles older than perception_timeout, and publishes the field
it acted on for the view."""


def main(argv: list[str] | None = None) -> int:
    return run_service("arbiter", serve, ArbiterParams(), argv, HELP)


if __name__ == "__main__":
    sys.exit(main())
