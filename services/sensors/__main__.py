"""`forcefield sensors`: the chair's LIDAR and depth camera on the bus, instead of the sim.

Publishes what the sim publishes, so perception and everything after it run unchanged:
`sensors/scan` (LaserScan, one per LIDAR revolution, on the chair profile's grid unless
the devices profile sets fov_deg/step_deg), `sensors/depth` (16UC1 mm) and
`sensors/camera_info` for the chair's first depth camera, `sensors/depth/<name>` and
`sensors/camera_info/<name>` for each further one. The devices come from a devices
profile (`--config deploy/devices/chair.yaml`, or `--set devices=<file>`) with a
`lidar:` and a `depth:` entry, the latter one device or a list of them (one per camera
of the chair profile, in its order, or named by `camera:`); either may be `off`. Each
device runs in its own thread and hands finished messages to this thread, which
publishes them and answers the bus. A device that is unplugged, stalls or streams
garbage is reported and reopened; meanwhile its topic is silent, so perception's output
goes stale and the arbiter stops the chair.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field

from services.sensors.depthcam import (
    DepthDevice,
    DepthSource,
    DepthSpec,
    depth_messages,
    intrinsics_for,
    open_depth_source,
)
from services.sensors.rplidar import LidarDevice, LidarSpec, RplidarDriver, revolution_ranges
from shared import messages
from shared.config import ChairProfile, ConfigError, Params, require
from shared.schema import Document, Strict, did_you_mean, read_yaml
from shared.serial_link import DeviceBusy
from shared.service import ServiceContext, run_service

OPTIONS: dict[str, Any] = {"devices": "", "lidar": None, "depth": None}


@dataclass
class SensorsParams(Params):
    stall_timeout: float = 1.0  # s without a whole LIDAR revolution: restart the scan
    min_quality: int = 0  # LIDAR nodes of lower quality count as no return

    def validate(self) -> None:
        require(self.stall_timeout > 0, "stall_timeout", "must be > 0")
        require(0 <= self.min_quality <= 63, "min_quality", "must be in [0, 63]")


class DevicesProfile(Strict):
    """A devices profile (deploy/devices/*.yaml): the chair computer's LIDAR and depth cameras.

    Read by `forcefield sensors --config FILE` (so a service config's keys are allowed too)."""

    lidar: LidarSpec | Literal["off"] | None = Field(None, description="the LIDAR, or off")
    depth: DepthSpec | list[DepthSpec] | Literal["off"] | None = Field(
        None, description="the depth camera, a list of them (one per chair-profile camera), or off"
    )
    chair_id: str | None = None
    chair: str | None = Field(None, description="chair profile file")
    zenoh: str | None = Field(None, description="Zenoh config file")
    connect: list[str] | None = None
    listen: list[str] | None = None
    params: dict[str, Any] | None = Field(None, description="stall_timeout, min_quality")


def _off(v: Any) -> bool:
    return v is None or v is False or (isinstance(v, str) and v.lower() in ("off", "none", ""))


def device_config(
    options: Mapping[str, Any], config: Document | None = None
) -> tuple[LidarDevice | None, list[DepthDevice]]:
    """The lidar and depth entries: a `devices` file, overridden by `lidar`/`depth` keys
    (of the `--config` file, `config`, or of `--set`). Errors name the file and line.

    `depth` is one device or a list of them; off gives an empty list."""
    entries: dict[str, tuple[Any, Document]] = {}
    source = "--config"
    if options.get("devices"):
        doc = read_yaml(str(options["devices"]))
        source = doc.source
        if not isinstance(doc.data, dict):
            raise doc.error((), "expected a mapping with lidar and depth entries")
        known = ("lidar", "depth")
        for k in doc.data:
            if k not in known:
                raise doc.error(
                    (k,), f"unknown key{did_you_mean(str(k), known)} (known: lidar, depth)"
                )
        entries.update({k: (doc.data.get(k), doc) for k in known})
    for k in ("lidar", "depth"):
        v = options.get(k)
        if v is not None:
            ours = config is not None and isinstance(config.data, dict) and config.data.get(k) is v
            entries[k] = (v, config if ours and config is not None else Document({k: v}, "--set"))
    v, doc = entries.get("lidar", (None, None))
    if _off(v):
        lidar = None
    elif isinstance(v, Mapping) and doc is not None:
        lidar = LidarDevice.from_doc(doc, ("lidar",))
    else:
        raise ConfigError(f"{source}: lidar: expected a mapping or off, got {v!r}")
    v, doc = entries.get("depth", (None, None))
    if _off(v):
        depths: list[DepthDevice] = []
    elif isinstance(v, Mapping) and doc is not None:
        depths = [DepthDevice.from_doc(doc, ("depth",))]
    elif isinstance(v, list) and v and all(isinstance(d, Mapping) for d in v) and doc is not None:
        depths = [DepthDevice.from_doc(doc, ("depth", i)) for i in range(len(v))]
    else:
        raise ConfigError(f"{source}: depth: expected a mapping, a list of them or off, got {v!r}")
    if lidar is None and not depths:
        raise ConfigError(
            f"{source}: neither lidar nor depth is configured (see deploy/devices/chair.yaml)"
        )
    return lidar, depths


def camera_of(chair: ChairProfile, devices: list[DepthDevice]) -> list[tuple[int, DepthDevice]]:
    """Each depth device with the index of the chair's camera it is: named by `camera`,
    else by position. Errors name the device and the cameras the profile has."""
    names = [c.name for c in chair.cameras]
    out, seen = [], set()
    for i, dev in enumerate(devices):
        if dev.camera:
            if dev.camera not in names:
                raise ConfigError(
                    f"depth[{i}].camera: {dev.camera!r} is not a camera of the chair profile"
                    f" {chair.source} (its cameras: {', '.join(names)})"
                )
            k = names.index(dev.camera)
        elif i < len(names):
            k = i
        else:
            raise ConfigError(
                f"depth[{i}]: the chair profile {chair.source} has {len(names)} depth"
                f" camera(s) ({', '.join(names)}); name this one's with camera:"
            )
        if k in seen:
            raise ConfigError(f"depth[{i}]: a second device for camera {names[k]!r}")
        seen.add(k)
        out.append((k, dev))
    return out


class Outbox:
    """Finished messages from the device threads to the service thread (newest kept)."""

    def __init__(self, maxlen: int = 16) -> None:
        self._items: collections.deque[tuple[tuple[str, Any], ...]] = collections.deque(
            maxlen=maxlen
        )
        self._wake = threading.Event()

    def put(self, *items: tuple[str, Any]) -> None:
        self._items.append(items)
        self._wake.set()

    def take(self, timeout: float) -> list[tuple[str, Any]]:
        if not self._items:
            self._wake.wait(timeout)
        self._wake.clear()
        out: list[tuple[str, Any]] = []
        while self._items:
            out.extend(self._items.popleft())
        return out


def lidar_loop(
    ctx: ServiceContext, dev: LidarDevice, outbox: Outbox, report: Callable[[RplidarDriver], None]
) -> None:
    chair: ChairProfile = ctx.chair
    params: SensorsParams = ctx.params  # type: ignore[assignment]
    grid = dev.grid(chair.lidar)
    range_min, range_max = dev.ranges(chair.lidar)
    drv = RplidarDriver(dev, stall_timeout=params.stall_timeout)
    report(drv)
    ctx.log.info(
        "lidar %s: %d beams from %.1f deg, step %.2f deg, range [%.2f, %.1f] m",
        dev.port,
        grid.beams,
        math.degrees(grid.angle_min),
        math.degrees(grid.angle_increment),
        range_min,
        range_max,
    )
    try:
        while not ctx.stopping:
            drv.stall_timeout = params.stall_timeout
            for rev in drv.poll(0.1):
                ranges = revolution_ranges(
                    rev, grid, range_min, range_max, dev.angle_offset_deg, params.min_quality
                )
                msg = messages.scan_msg(
                    rev.start_ns,
                    ranges,
                    grid.angle_min,
                    grid.angle_increment,
                    range_min,
                    range_max,
                    rev.duration_s,
                    dev.frame_id,
                )
                outbox.put(("sensors/scan", msg))
    finally:
        drv.close()


def depth_loop(
    ctx: ServiceContext,
    dev: DepthDevice,
    outbox: Outbox,
    report: Callable[[DepthSource], None],
    index: int = 0,
) -> None:
    """Camera `index` of the chair profile: its frames on its topics (messages.depth_topics)."""
    profile = ctx.chair.cameras[index]
    image_topic, info_topic = messages.depth_topics(index, profile.name)
    frame_id = dev.frame_id or f"{profile.name}_optical"
    src = open_depth_source(dev, profile)
    report(src)
    ctx.log.info("depth %s (%s): %s on %s", profile.name, dev.driver, src.name, image_topic)
    intr = None
    try:
        while not ctx.stopping:
            frame = src.read(0.1)
            if frame is None:
                continue
            h, w = frame.depth.shape
            if intr is None or (intr.width, intr.height) != (w, h):
                intr = intrinsics_for(dev, profile, src.intrinsics, w, h)
                ctx.log.info(
                    "depth %dx%d: fx %.1f fy %.1f cx %.1f cy %.1f",
                    w,
                    h,
                    intr.fx,
                    intr.fy,
                    intr.cx,
                    intr.cy,
                )
            img, info = depth_messages(frame, intr, frame_id)
            outbox.put((image_topic, img), (info_topic, info))
    finally:
        src.close()


def serve(ctx: ServiceContext) -> None:
    lidar, depths = device_config(ctx.options)
    cams = camera_of(ctx.chair, depths)
    bus = ctx.bus
    bus.claim("sensors", "sensors service")  # one owner of the chair's devices
    outbox = Outbox()
    topics = ["sensors/scan"] + [
        t for k, _ in cams for t in messages.depth_topics(k, ctx.chair.cameras[k].name)
    ]
    pubs = {t: bus.publisher(t) for t in topics}
    devices: dict[str, Any] = {}
    errors: list[BaseException] = []
    names = {k: "depth" if k == 0 else f"depth/{ctx.chair.cameras[k].name}" for k, _ in cams}
    roles = [("lidar", lidar)] + [(names[k], dev) for k, dev in cams]

    def device_states() -> list[dict[str, Any]]:
        out = []
        for role, dev in roles:
            if dev is None:
                continue
            drv = devices.get(role)
            out.append(
                {
                    "role": role,
                    "path": getattr(dev, "port", None) or getattr(dev, "device", ""),
                    "connected": bool(drv is not None and getattr(drv, "connected", True)),
                    "detail": (getattr(drv, "detail", "") or getattr(getattr(drv, "status", None),
                               "detail", "")) if drv is not None else "not opened yet",
                }
            )  # fmt: skip
        return out

    bus.extra_stats = lambda: {
        "lidar": devices["lidar"].snapshot() if "lidar" in devices else None,
        **{n: dict(devices[n].counters) if n in devices else None for n in names.values()},
        "devices": device_states(),
    }

    def run(name: str, loop: Callable[..., None], dev: Any, *extra: Any) -> threading.Thread:
        def target() -> None:
            try:
                loop(ctx, dev, outbox, lambda d: devices.__setitem__(name, d), *extra)
            except BaseException as exc:  # noqa: BLE001 - reported on the service thread
                errors.append(exc)
                ctx.stop.set()

        t = threading.Thread(target=target, name=f"sensors-{name}", daemon=True)
        t.start()
        return t

    threads = []
    if lidar is not None:
        threads.append(run("lidar", lidar_loop, lidar))
    for k, dev in cams:
        threads.append(run(names[k], depth_loop, dev, k))
    try:
        while not ctx.stopping:
            for topic, msg in outbox.take(0.02):
                pubs[topic].put(msg)
            bus.poll(0)
    finally:
        ctx.stop.set()
        for t in threads:
            t.join(3.0)
    if errors:
        exc = errors[0]
        if isinstance(exc, ConfigError | DeviceBusy):
            raise exc
        ctx.log.error("a device thread failed: %s: %s", type(exc).__name__, exc)
        raise SystemExit(1)


HELP = """The chair's real LIDAR and depth camera on the bus, instead of the sim, for
everything after them to run unchanged. The devices come from a devices profile
(--config deploy/devices/chair.yaml, or --set devices=FILE) with a lidar and a depth
entry, either of which may be off. A device that is unplugged, stalls or sends garbage is
reported and reopened; meanwhile its data stops, so the chair stops."""


def main(argv: list[str] | None = None) -> int:
    return run_service(
        "sensors",
        serve,
        SensorsParams(),
        argv,
        HELP,
        options=dict(OPTIONS),
        check=lambda s, _p: device_config(s.options, s.config),
    )


if __name__ == "__main__":
    sys.exit(main())
