"""Obstacle memory: what left the sensors' view keeps acting (the `predictive` mode).

Per layer, obstacle points are kept in the odometry frame (poses from `motor/state`,
never the sim's truth), one per `cell` x `cell` square (the newest sighting), so that a
shelf that has slid out of the camera's view beside the chair is still there when the
head swings toward it. A point is forgotten when

- a sensor sees free space through it: in its polar bin the layer was seen free over
  [free_from, free_to) and the point lies inside that interval by `free_tolerance`
  (odometry error and the bin's width); NaN bins (not seen) clear nothing;
- it was not seen again for `horizon` seconds;
- it is further than `radius` from the chair;
- the memory holds more than `cap` points (all layers together): the oldest go first.

Drop edges (floor lower than perception's `drop_threshold`) are remembered in a layer
of their own, `DROP`, acting at legs level (docs/assist.md). The floor beyond an edge is
not "free" in any band; an edge is forgotten where a camera saw the floor level around
it (`floor_level`: per bin and CELL of range, level floor and nothing deeper, in every
cell within `free_tolerance`), and by the horizon, the radius and the cap. An edge seen
from 3 m drifts with the odometry as the chair comes on (a few cm per metre at that
range), and the same edge seen again nearer lands in another cell: the older sightings
would stand inside the pavement for `drop_travel`.

The interface per frame is `Observation`: per layer and bin the nearest obstacle and
the interval seen free, plus the drop edges. `observation_from_layers` builds it from
`perception/layers` (each bin's `seen_from`/`seen_to`); `with_remembered` puts what the
memory holds back into the layers, per bin the nearest remembered point (`remembered`,
`remembered_drop`), which is how perception publishes it and the arbiter reads it.

The per-frame loops over the points are compiled (services/perception/kernels.py); the
bearings' atan2 and the bins' cos and sin are numpy's, as they always were.

Pure: no I/O, no clock, no bus.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from services.perception import kernels
from services.perception.wholeview import CELL
from shared.config import require
from shared.types import LayeredRanges, Pose2D

DROP = "drop"  # the memory layer of drop edges; the arbiter checks it with the legs footprint
TURN_RADIUS = 0.2  # m: a turn of a radians counts as this times a metres of motion
SCAN = "scan"  # the LIDAR's slice (perception's scan layer): checked with the legs footprint


@dataclass(frozen=True)
class MemoryParams:
    """The memory's settings, checked when made (not run-time parameters of a service yet)."""

    cell: float = 0.05  # m, one remembered point per cell and layer
    horizon: float = 30.0  # s, a point not seen again for this long is forgotten
    cap: int = 20000  # points in all layers together; the oldest are forgotten first
    radius: float = 5.0  # m, points further than this from the chair are forgotten
    free_tolerance: float = 0.1  # m inside the seen-free interval before a point is cleared
    travel: float = 4.0  # m of the chair's motion (path + 0.2 m x turn) after which a point
    # not seen again is forgotten: odometry drifts with motion, not with time
    drop_travel: float = 12.0  # m, the same for drop edges: the camera sees the floor only
    # from 1.4 m ahead, so an edge beside the chair is never seen again; a chair that works
    # its way to and fro beside a kerb must not forget it (a drifted edge stops, never drops)

    def __post_init__(self) -> None:
        for key in ("cell", "horizon", "radius", "travel", "drop_travel"):
            v = getattr(self, key)
            require(v > 0, key, f"must be > 0, got {v}")
        require(self.cap >= 1, "cap", f"must be >= 1, got {self.cap}")
        require(
            self.free_tolerance >= 0, "free_tolerance", f"must be >= 0, got {self.free_tolerance}"
        )


@dataclass(frozen=True)
class LayerObservation:
    """One frame's word on one layer, per polar bin around f1 (body frame, metres).

    `ranges`: the nearest obstacle (+inf free, NaN unseen), as in `perception/layers`.
    `free_from`, `free_to`: the layer was seen free over [free_from, free_to) along the
    bin (NaN: nothing was seen); free_to is at most the obstacle's range.
    """

    name: str
    ranges: np.ndarray
    free_from: np.ndarray
    free_to: np.ndarray
    whole: np.ndarray | None = None  # (bins, cells) the band seen whole (wholeview.CELL)
    # the newest frame of the sensors behind it (None: always new): a frame already taken
    # is not taken again at a later pose (it was seen from where the chair was then)
    source_ns: int | None = None


@dataclass(frozen=True)
class Observation:
    """What the memory takes per frame: bins of equal width over 360 degrees."""

    stamp_ns: int
    angle_min: float
    angle_increment: float
    layers: tuple[LayerObservation, ...]
    drops: np.ndarray | None = None  # (N,) nearest drop edge per bin, NaN none
    # (N, cells) bool: the floor seen level in the cell (CELL of range), nothing deeper
    floor_level: np.ndarray | None = None

    @property
    def bins(self) -> int:
        return len(self.layers[0].ranges) if self.layers else 0

    def bearings(self) -> np.ndarray:
        return self.angle_min + (np.arange(self.bins) + 0.5) * self.angle_increment


@dataclass
class _Layer:
    keys: np.ndarray  # (K,) int64, sorted: the cell of each point
    x: np.ndarray  # (K,) odometry frame
    y: np.ndarray
    t: np.ndarray  # (K,) int64 ns, last seen
    m: np.ndarray  # (K,) the memory's odometer (m of motion) when last seen

    @classmethod
    def empty(cls) -> _Layer:
        z = np.zeros(0)
        return cls(np.zeros(0, np.int64), z, z.copy(), np.zeros(0, np.int64), z.copy())

    def keep(self, mask: np.ndarray) -> None:
        arrays = (self.keys, self.x, self.y, self.t, self.m)
        self.keys, self.x, self.y, self.t, self.m = (a[mask] for a in arrays)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.keys, self.x, self.y, self.t, self.m

    def set(self, arrays: tuple[np.ndarray, ...]) -> None:
        self.keys, self.x, self.y, self.t, self.m = arrays


_NO_WHOLE = np.zeros((0, 0), dtype=bool)  # a layer not seen whole anywhere


class ObstacleMemory:
    """Remembered obstacle points per layer in the odometry frame; see the module doc."""

    def __init__(self, layers: Sequence[str], params: MemoryParams | None = None) -> None:
        self.params = params or MemoryParams()
        names = (*layers, *(n for n in (SCAN, DROP) if n not in layers))
        self._layers: dict[str, _Layer] = {n: _Layer.empty() for n in names}
        self.cleared = 0  # points forgotten because a sensor saw through them
        self.expired = 0  # ... after the horizon or beyond the radius
        self.dropped = 0  # ... to keep the cap
        self.odometer = 0.0  # m of motion so far: path + TURN_RADIUS x |turn|
        self._last: Pose2D | None = None
        self._trig: tuple[tuple[float, float, int], np.ndarray, np.ndarray] | None = None
        self._taken: dict[str, int] = {}  # per layer, the source frame last taken

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._layers)

    def __len__(self) -> int:
        return sum(len(m.keys) for m in self._layers.values())

    def update(self, pose: Pose2D, obs: Observation) -> None:
        """Take one frame seen from `pose` (odometry frame): clear what it saw free,
        remember what it saw, forget what is too old or too far, keep to the cap."""
        if self._last is not None:
            turn = math.remainder(pose.yaw - self._last.yaw, math.tau)
            step = math.hypot(pose.x - self._last.x, pose.y - self._last.y)
            if math.isfinite(step) and math.isfinite(turn):
                self.odometer += step + TURN_RADIUS * abs(turn)
        self._last = pose
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        bearings = self._bearings(obs)
        inc = obs.angle_increment
        fresh = {lo.name: self._fresh(lo) for lo in obs.layers}
        for lo in obs.layers:
            mem = self._layers.get(lo.name)
            if mem is None or not fresh[lo.name]:
                continue
            if len(mem.keys):
                self._clear_seen_free(mem, pose, c, s, obs.angle_min, inc, lo)
            self._remember(mem, pose, c, s, lo.ranges, bearings, obs.stamp_ns)
        cameras = fresh.get(obs.layers[0].name, True) if obs.layers else True
        if cameras and obs.floor_level is not None and len(self._layers[DROP].keys):
            self._clear_level(self._layers[DROP], pose, c, s, obs)
        if cameras and obs.drops is not None:
            self._remember(self._layers[DROP], pose, c, s, obs.drops, bearings, obs.stamp_ns)
        self._forget(pose, obs.stamp_ns)

    def _fresh(self, lo: LayerObservation) -> bool:
        """Whether the layer's row holds a frame not taken yet (and note it taken)."""
        if lo.source_ns is None:
            return True
        if self._taken.get(lo.name) == lo.source_ns:
            return False
        self._taken[lo.name] = lo.source_ns
        return True

    def _bearings(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin of the frame's bin bearings, kept while the bins stay the same."""
        geometry = (obs.angle_min, obs.angle_increment, obs.bins)
        if self._trig is None or self._trig[0] != geometry:
            b = obs.bearings()
            self._trig = (geometry, np.cos(b), np.sin(b))
        return self._trig[1], self._trig[2]

    def _clear_seen_free(
        self,
        mem: _Layer,
        pose: Pose2D,
        c: float,
        s: float,
        angle_min: float,
        inc: float,
        lo: LayerObservation,
    ) -> None:
        bx, by, r = kernels.memory_body(mem.x, mem.y, pose.x, pose.y, c, s)
        tol = self.params.free_tolerance
        # the band seen whole around the point, tol either way, also clears it
        whole = _NO_WHOLE if lo.whole is None else np.ascontiguousarray(lo.whole, dtype=bool)
        kept, cleared = kernels.memory_clear(
            *mem.arrays(),
            r,
            np.arctan2(by, bx),
            angle_min,
            inc,
            np.ascontiguousarray(lo.free_from, dtype=np.float64),
            np.ascontiguousarray(lo.free_to, dtype=np.float64),
            tol,
            whole,
            int(math.ceil(tol / CELL)),
            CELL,
        )
        if cleared:
            self.cleared += cleared
            mem.set(kept)

    def _clear_level(self, mem: _Layer, pose: Pose2D, c: float, s: float, obs: Observation) -> None:
        """Forget the drop edges where the floor was seen level, `free_tolerance` either
        way: an edge seen from afar drifts with the odometry, and each sighting nearer
        adds its own; without this the oldest, furthest drifted, would stand inside the
        pavement for `drop_travel`."""
        bx, by, r = kernels.memory_body(mem.x, mem.y, pose.x, pose.y, c, s)
        tol = self.params.free_tolerance
        none = np.full(obs.bins, np.nan)
        kept, cleared = kernels.memory_clear(
            *mem.arrays(),
            r,
            np.arctan2(by, bx),
            obs.angle_min,
            obs.angle_increment,
            none,
            none,
            tol,
            np.ascontiguousarray(obs.floor_level, dtype=bool),
            int(math.ceil(tol / CELL)),
            CELL,
        )
        if cleared:
            self.cleared += cleared
            mem.set(kept)

    def _remember(
        self,
        mem: _Layer,
        pose: Pose2D,
        c: float,
        s: float,
        ranges: np.ndarray,
        bearings: tuple[np.ndarray, np.ndarray],
        stamp_ns: int,
    ) -> None:
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        x, y = kernels.memory_sightings(r, *bearings, pose.x, pose.y, c, s)
        if x.size:
            self._insert(mem, x, y, stamp_ns)

    def add(self, name: str, points: np.ndarray, stamp_ns: int) -> None:
        """Remember odometry-frame points (K, 2) of a layer as seen at `stamp_ns` (a map
        known beforehand; the cap and the horizon apply from the next update)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            x, y = (np.ascontiguousarray(pts[:, i]) for i in (0, 1))
            self._insert(self._layers[name], x, y, stamp_ns)

    def _insert(self, mem: _Layer, x: np.ndarray, y: np.ndarray, stamp_ns: int) -> None:
        """One point per cell (the first of a cell); a cell already held is moved there
        and stamped."""
        args = (int(stamp_ns), self.odometer, self.params.cell)
        mem.set(kernels.memory_insert(*mem.arrays(), x, y, *args))

    def _forget(self, pose: Pose2D, now_ns: int) -> None:
        p = self.params
        oldest = now_ns - int(p.horizon * 1e9)
        r2 = p.radius * p.radius
        for name, mem in self._layers.items():
            if not len(mem.keys):
                continue
            kept, expired = kernels.memory_forget(
                *mem.arrays(),
                oldest,
                pose.x,
                pose.y,
                r2,
                self.odometer - (p.drop_travel if name == DROP else p.travel),
            )
            if expired:
                self.expired += expired
                mem.set(kept)
        self._keep_to_cap()

    def _keep_to_cap(self) -> None:
        """The oldest points forgotten, as many as the cap is exceeded by."""
        excess = len(self) - self.params.cap
        if excess > 0:
            stamps = np.concatenate([m.t for m in self._layers.values()])
            cut = np.partition(stamps, excess - 1)[excess - 1]  # the excess-th oldest stamp
            below = int(np.count_nonzero(stamps < cut))
            at_cut = excess - below  # how many stamped exactly `cut` must go too
            for mem in self._layers.values():
                drop = mem.t < cut
                if at_cut > 0:
                    tied = np.flatnonzero(mem.t == cut)[:at_cut]
                    drop[tied] = True
                    at_cut -= len(tied)
                if drop.any():
                    self.dropped += int(np.count_nonzero(drop))
                    mem.keep(~drop)

    def points(self, pose: Pose2D, frame: str = "body") -> dict[str, np.ndarray]:
        """Every remembered point per layer (K, 2): in the body frame at `pose`, or in
        the odometry frame (`frame="odom"`)."""
        out = {}
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        for name, mem in self._layers.items():
            if frame == "odom":
                out[name] = np.stack([mem.x, mem.y], axis=1)
            else:
                dx, dy = mem.x - pose.x, mem.y - pose.y
                out[name] = np.stack([c * dx + s * dy, c * dy - s * dx], axis=1)
        return out

    def nearest(
        self, pose: Pose2D, angle_min: float, angle_increment: float, bins: int
    ) -> dict[str, np.ndarray]:
        """Per layer (and `DROP`), the range from f1 of the nearest remembered point in
        each polar bin around f1 at `pose`, float32, NaN where the memory holds none:
        `remembered` of `perception/layers` (`with_remembered`)."""
        out = {}
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        for name, mem in self._layers.items():
            bx, by, r = kernels.memory_body(mem.x, mem.y, pose.x, pose.y, c, s)
            angle = np.arctan2(by, bx)
            out[name] = kernels.memory_nearest(r, angle, angle_min, angle_increment, bins)
        return out


def with_remembered(
    layers: LayeredRanges, memory: ObstacleMemory | None, pose: Pose2D | None
) -> LayeredRanges:
    """`layers` with what `memory` holds, seen from the odometry pose `pose`, in the
    same bins: each layer the memory keeps gets `remembered` (the nearest remembered
    point per bin, NaN none), the first (lowest) layer also `remembered_drop` (the
    remembered drop edges). Without a memory or a pose (no odometry, or stale) the
    layers go out as they are, `remembered` None: nothing is remembered rather than
    remembered in the wrong place. Update the memory with the frame first
    (`observation_from_layers`), as perception does, so that what is seen now is also
    remembered."""
    if memory is None or pose is None or not layers.layers:
        return layers
    near = memory.nearest(pose, layers.angle_min, layers.angle_increment, layers.bins)
    out = []
    for i, lr in enumerate(layers.layers):
        extra: dict[str, np.ndarray] = {}
        if lr.name in near and lr.name != DROP:
            extra["remembered"] = near[lr.name]
        if i == 0:
            extra["remembered_drop"] = near[DROP]
        out.append(replace(lr, **extra) if extra else lr)
    return replace(layers, layers=tuple(out))


def remember_frame(
    memory: ObstacleMemory, pose: Pose2D | None, layers: LayeredRanges
) -> LayeredRanges:
    """One fused frame through the memory, as perception publishes it (on the bus and
    in lockstep alike): the memory takes the frame seen from the odometry pose `pose`,
    and the layers go out with what it holds (`with_remembered`). Without a pose the
    memory is left as it is and the layers go out without `remembered`."""
    if pose is None:
        return layers
    memory.update(pose, observation_from_layers(layers, memory.names))
    return with_remembered(layers, memory, pose)


# --- perception/layers as an Observation ---------------------------------------------------


def observation_from_layers(
    layers: LayeredRanges, names: Sequence[str] | None = None
) -> Observation:
    """Perception's layers as an Observation for the memory.

    A chair layer clears remembered points only where perception saw its whole band
    (`seen_whole`, in-process: services/perception/wholeview.py): `seen_from`/`seen_to`
    say where a band was crossed at some height, which would also forget a desk top
    hidden under the rays that pass over it; without `seen_whole` (off the bus) it
    clears nothing. The LIDAR's slice is remembered as its own layer (SCAN), cleared
    where its beams passed (a thin band: crossed is seen), and the lowest layer's points
    that are the LIDAR's are left to it, so that the LIDAR can forget what it alone saw.
    Drop edges come from the first layer's `drop_range`."""
    out = []
    drops = level = None
    scan = next((lr for lr in layers.layers if lr.name == SCAN), None)
    for i, lr in enumerate(layers.layers):
        if i == 0 and lr.drop_range is not None:
            drops = np.asarray(lr.drop_range, dtype=np.float64)
        if i == 0:
            level = lr.floor_level
        r = np.asarray(lr.ranges, dtype=np.float64)
        if lr.name == SCAN:
            if lr.seen_from is None or lr.seen_to is None:
                continue
            lo = np.asarray(lr.seen_from, dtype=np.float64)
            hi = np.asarray(lr.seen_to, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                free_to = np.where(np.isnan(lo), np.nan, np.fmin(r, hi))
            out.append(LayerObservation(SCAN, r, lo, free_to, source_ns=lr.source_ns))
            continue
        if names is not None and lr.name not in names:
            continue
        if i == 0 and scan is not None and len(scan.ranges) == len(r):
            s = np.asarray(scan.ranges, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                lidars = np.isfinite(s) & ~(r < s - CELL)  # its nearest is the LIDAR's
            r = np.where(lidars, np.inf, r)
        none = np.full(len(r), np.nan)
        out.append(LayerObservation(lr.name, r, none, none, lr.seen_whole, lr.source_ns))
    return Observation(
        layers.stamp_ns, layers.angle_min, layers.angle_increment, tuple(out), drops, level
    )


__all__ = [
    "DROP",
    "SCAN",
    "LayerObservation",
    "MemoryParams",
    "Observation",
    "ObstacleMemory",
    "observation_from_layers",
    "remember_frame",
    "with_remembered",
]
