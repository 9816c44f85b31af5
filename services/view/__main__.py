"""`forcefield view`: the stack in Rerun, as in the paper's Fig. 7.

`--out FILE.rrd` records the scene to a file (the default, recordings/<time>.rrd);
`--live` spawns a local viewer (or joins one already running), `--live URL` streams to
a viewer elsewhere (e.g. rerun+http://laptop:9876/proxy). Without a screen `--live`
says so and records to the file instead. `--web[=[HOST:]PORT]` serves Rerun's web viewer
to a browser (loopback, port 9090, unless told; services/view/web.py). The scene itself is `scene.Scene`; this shell
only subscribes, hands it the decoded samples and, on SIGTERM, flushes the file whole.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import rerun as rr

from services.view.scene import Scene, blueprint
from shared.config import ConfigError, Params, require
from shared.service import ServiceContext, run_service

# time series and events: every sample; the 3D scene and the depth image: the newest
QUEUED = ("arbiter/command", "joystick", "motor/state", "motor/command", "sim/events")
LATEST = ("arbiter/field", "perception/layers", "sim/truth", "sensors/depth", "sensors/camera_info")
FLUSH_TIMEOUT_S = 5.0
FILE_BATCH_S = 2.0
FILE_BATCH_BYTES = 8 << 20
LOG_EVERY_S = 5.0


@dataclass
class ViewParams(Params):
    scene_hz: float = 10.0  # the 3D scene (pose, obstacles, field) at most this often
    depth_hz: float = 5.0  # the depth image at most this often
    depth_step: int = 2  # keep every n-th depth pixel in each direction

    def validate(self) -> None:
        require(0 < self.scene_hz <= 100, "scene_hz", f"must be in (0, 100], got {self.scene_hz}")
        require(0 < self.depth_hz <= 60, "depth_hz", f"must be in (0, 60], got {self.depth_hz}")
        require(
            1 <= self.depth_step <= 16, "depth_step", f"must be in [1, 16], got {self.depth_step}"
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--out",
        metavar="FILE",
        help="write the view to this .rrd file (default: recordings/<time>.rrd)",
    )
    g.add_argument(
        "--live",
        nargs="?",
        const="spawn",
        metavar="URL",
        help="show it in a viewer: one on this computer (needs a screen), or the one at URL"
        " (default: write the file)",
    )
    g.add_argument(
        "--web",
        nargs="?",
        const="web",
        metavar="[HOST:]PORT",
        help="serve Rerun's web viewer to a browser (default 127.0.0.1:9090)",
    )


def default_out() -> str:
    return f"recordings/{datetime.datetime.now():%Y%m%d-%H%M%S}.rrd"


def has_screen() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_sink(
    ctx: ServiceContext, rec: rr.RecordingStream
) -> tuple[str, Callable[[], None] | None]:
    """Attach the recording to a viewer or a file; returns where it goes and what to
    close at the end (the web viewer's server), if anything."""
    args = ctx.args
    bp = blueprint()
    if args.web:
        from services.view.web import WebViewer, parse_web

        try:
            host, port = parse_web(args.web)
            web = WebViewer(host, port)
        except (ValueError, OSError) as exc:
            raise ConfigError(f"--web: {exc}") from None
        rec.connect_grpc(web.proxy, default_blueprint=bp)
        ctx.log.info("web viewer: open %s in a browser", web.url)
        return f"the web viewer at {web.url}", web.close
    if args.live and args.live != "spawn":
        rec.connect_grpc(args.live, default_blueprint=bp)
        return f"viewer at {args.live}", None
    if args.live == "spawn":
        if has_screen():
            exe = Path(sys.executable).parent / "rerun"
            rr.spawn(
                recording=rec,
                default_blueprint=bp,
                executable_path=str(exe) if exe.exists() else None,
            )
            return "a local viewer", None
        ctx.log.warning("--live: no screen (DISPLAY is not set); recording to a file instead")
    out = Path(args.out or default_out())
    out.parent.mkdir(parents=True, exist_ok=True)
    rec.save(out, default_blueprint=bp)
    return str(out), None


def serve(ctx: ServiceContext) -> None:
    params: ViewParams = ctx.params  # type: ignore[assignment]
    # to a file, chunks of 2 s: ten times fewer than Rerun's default 0.2 s, so less schema
    # repeated in the file and a smaller chunk index held in memory until the footer
    batching = (
        rr.ChunkBatcherConfig(flush_tick=FILE_BATCH_S, flush_num_bytes=FILE_BATCH_BYTES)
        if not (ctx.args.live or ctx.args.web) or (ctx.args.live == "spawn" and not has_screen())
        else None
    )
    rec = rr.RecordingStream(
        "forcefield", recording_id=f"{ctx.chair_id}-{time.time_ns()}", batcher_config=batching
    )
    where, close_sink = open_sink(ctx, rec)
    scene = Scene(rec, ctx.chair, params.scene_hz, params.depth_hz, params.depth_step)
    scene.setup()
    bus = ctx.bus
    bus.subscribe(QUEUED, latest=LATEST)
    received = errors = 0
    last_error_log = 0.0
    bus.extra_stats = lambda: {
        "view": {"to": where, "received": received, "logged": scene.logged, "errors": errors}
    }
    ctx.log.info("viewing %s to %s", ", ".join(QUEUED + LATEST), where)
    next_tick = time.monotonic()
    try:
        while not ctx.stopping:
            # one batch per tick of the scene rate, not one wake-up per sample: with the
            # newest-only topics this bounds the decoding as well as the drawing
            ctx.sleep(max(0.0, next_tick - time.monotonic()))
            next_tick = time.monotonic() + 1.0 / max(params.scene_hz, params.depth_hz)
            scene.set_rates(params.scene_hz, params.depth_hz, params.depth_step)
            for r in bus.poll(0):
                received += 1
                try:
                    scene.on(r.topic, r.msg)
                except Exception as exc:  # noqa: BLE001 - a viewer must not stop on one sample
                    errors += 1
                    if time.monotonic() - last_error_log >= LOG_EVERY_S:
                        ctx.log.warning("could not show %s (%d so far): %s", r.topic, errors, exc)
                        last_error_log = time.monotonic()
            scene.flush()
    finally:
        scene.flush()
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        rec.disconnect()
        if close_sink is not None:
            close_sink()
        ctx.log.info(
            "showed %d messages in %d log calls to %s (%d errors)",
            received,
            scene.logged,
            where,
            errors,
        )


def main(argv: list[str] | None = None) -> int:
    return run_service("view", serve, ViewParams(), argv, HELP, add_arguments)


HELP = """The stack in Rerun: the chair, its three layers' force fields, the obstacles each
layer sees, the depth image and the speeds over time.

--out FILE.rrd writes the view to a file (the default, recordings/<time>.rrd; open it
with `rerun FILE.rrd`); --live opens a viewer on this computer (or joins one already
running), --live URL streams to a viewer elsewhere, e.g. rerun+http://laptop:9876/proxy.
Without a screen --live says so and writes the file instead."""


if __name__ == "__main__":
    sys.exit(main())
