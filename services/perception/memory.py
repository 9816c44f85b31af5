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
not "free" in any band, so only the horizon, the radius and the cap forget them.

The interface per frame is `Observation`: per layer and bin the nearest obstacle and
the interval seen free, plus the drop edges. `observation_from_layers` builds it from
`perception/layers` (each bin's `seen_from`/`seen_to`); `with_remembered` puts what the
memory holds back into the layers, per bin the nearest remembered point (`remembered`,
`remembered_drop`), which is how perception publishes it and the arbiter reads it.

Pure: no I/O, no clock, no bus.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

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


@dataclass(frozen=True)
class Observation:
    """What the memory takes per frame: bins of equal width over 360 degrees."""

    stamp_ns: int
    angle_min: float
    angle_increment: float
    layers: tuple[LayerObservation, ...]
    drops: np.ndarray | None = None  # (N,) nearest drop edge per bin, NaN none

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


_OFFSET = 1 << 31


def _cell_keys(x: np.ndarray, y: np.ndarray, cell: float) -> np.ndarray:
    ix = np.floor(x / cell).astype(np.int64) + _OFFSET
    iy = np.floor(y / cell).astype(np.int64) + _OFFSET
    return (ix << 32) | iy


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
        bearings = obs.bearings()
        inc = obs.angle_increment
        for lo in obs.layers:
            mem = self._layers.get(lo.name)
            if mem is None:
                continue
            if len(mem.keys):
                self._clear_seen_free(mem, pose, c, s, obs.angle_min, inc, lo)
            self._remember(
                mem, pose, c, s, np.asarray(lo.ranges, np.float64), bearings, obs.stamp_ns
            )
        if obs.drops is not None:
            drops = np.asarray(obs.drops, np.float64)
            self._remember(self._layers[DROP], pose, c, s, drops, bearings, obs.stamp_ns)
        self._forget(pose, obs.stamp_ns)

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
        dx, dy = mem.x - pose.x, mem.y - pose.y
        bx, by = c * dx + s * dy, c * dy - s * dx
        r = np.hypot(bx, by)
        n = len(lo.ranges)
        b = ((np.arctan2(by, bx) - angle_min) / inc).astype(np.intp) % n
        tol = self.params.free_tolerance
        lo_r = np.asarray(lo.free_from, np.float64)[b] + tol
        hi_r = np.asarray(lo.free_to, np.float64)[b] - tol
        with np.errstate(invalid="ignore"):
            seen_through = (r >= lo_r) & (r < hi_r)  # NaN: no
        if lo.whole is not None:  # the band seen whole around the point, tol either way
            whole = np.asarray(lo.whole, dtype=bool)
            cells = whole.shape[1]
            k = int(math.ceil(tol / CELL))
            at = (r / CELL).astype(np.intp)
            around = np.ones(len(r), dtype=bool)
            for j in range(-k, k + 1):
                cj = at + j
                inside = (cj >= 0) & (cj < cells)
                ok = np.zeros(len(r), dtype=bool)
                ok[inside] = whole[b[inside], cj[inside]]
                around &= ok
            seen_through |= around
        if seen_through.any():
            self.cleared += int(np.count_nonzero(seen_through))
            mem.keep(~seen_through)

    def _remember(
        self,
        mem: _Layer,
        pose: Pose2D,
        c: float,
        s: float,
        ranges: np.ndarray,
        bearings: np.ndarray,
        stamp_ns: int,
    ) -> None:
        hit = np.isfinite(ranges) & (ranges > 0.0)
        if not hit.any():
            return
        r, t = ranges[hit], bearings[hit]
        bx, by = r * np.cos(t), r * np.sin(t)
        self._insert(mem, pose.x + c * bx - s * by, pose.y + s * bx + c * by, stamp_ns)

    def add(self, name: str, points: np.ndarray, stamp_ns: int) -> None:
        """Remember odometry-frame points (K, 2) of a layer as seen at `stamp_ns` (a map
        known beforehand; the cap and the horizon apply from the next update)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            self._insert(self._layers[name], pts[:, 0], pts[:, 1], stamp_ns)

    def _insert(self, mem: _Layer, x: np.ndarray, y: np.ndarray, stamp_ns: int) -> None:
        keys = _cell_keys(x, y, self.params.cell)
        keys, first = np.unique(keys, return_index=True)
        x, y = x[first], y[first]
        at = np.searchsorted(mem.keys, keys)
        found = at < len(mem.keys)
        found[found] = mem.keys[at[found]] == keys[found]
        old = at[found]
        mem.x[old], mem.y[old], mem.t[old], mem.m[old] = x[found], y[found], stamp_ns, self.odometer
        new = ~found
        if new.any():
            mem.keys = np.insert(mem.keys, at[new], keys[new])
            mem.x = np.insert(mem.x, at[new], x[new])
            mem.y = np.insert(mem.y, at[new], y[new])
            mem.t = np.insert(mem.t, at[new], stamp_ns)
            mem.m = np.insert(mem.m, at[new], self.odometer)

    def _forget(self, pose: Pose2D, now_ns: int) -> None:
        p = self.params
        oldest = now_ns - int(p.horizon * 1e9)
        r2 = p.radius * p.radius
        for name, mem in self._layers.items():
            if not len(mem.keys):
                continue
            keep = (mem.t >= oldest) & ((mem.x - pose.x) ** 2 + (mem.y - pose.y) ** 2 <= r2)
            keep &= mem.m >= self.odometer - (p.drop_travel if name == DROP else p.travel)
            if not keep.all():
                self.expired += int(len(keep) - np.count_nonzero(keep))
                mem.keep(keep)
        excess = len(self) - p.cap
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
        for name, pts in self.points(pose).items():
            ranges = np.full(bins, np.inf)
            if len(pts):
                at = np.floor((np.arctan2(pts[:, 1], pts[:, 0]) - angle_min) / angle_increment)
                np.minimum.at(ranges, at.astype(np.intp) % bins, np.hypot(pts[:, 0], pts[:, 1]))
            ranges[np.isinf(ranges)] = np.nan
            out[name] = ranges.astype(np.float32)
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
    drops = None
    scan = next((lr for lr in layers.layers if lr.name == SCAN), None)
    for i, lr in enumerate(layers.layers):
        if i == 0 and lr.drop_range is not None:
            drops = np.asarray(lr.drop_range, dtype=np.float64)
        r = np.asarray(lr.ranges, dtype=np.float64)
        if lr.name == SCAN:
            if lr.seen_from is None or lr.seen_to is None:
                continue
            lo = np.asarray(lr.seen_from, dtype=np.float64)
            hi = np.asarray(lr.seen_to, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                free_to = np.where(np.isnan(lo), np.nan, np.fmin(r, hi))
            out.append(LayerObservation(SCAN, r, lo, free_to))
            continue
        if names is not None and lr.name not in names:
            continue
        if i == 0 and scan is not None and len(scan.ranges) == len(r):
            s = np.asarray(scan.ranges, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                lidars = np.isfinite(s) & ~(r < s - CELL)  # its nearest is the LIDAR's
            r = np.where(lidars, np.inf, r)
        none = np.full(len(r), np.nan)
        out.append(LayerObservation(lr.name, r, none, none, lr.seen_whole))
    return Observation(layers.stamp_ns, layers.angle_min, layers.angle_increment, tuple(out), drops)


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
