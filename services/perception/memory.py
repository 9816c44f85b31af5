"""Obstacle memory: what left the sensors' view keeps acting (the `predictive` mode).

Per layer, obstacle points are kept in the odometry frame (poses from `motor/state`,
never the sim's truth; aligned by the LIDAR, below), one per `cell` x `cell` square (the newest sighting), so that a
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

Odometry drifts (a few hundredths of a radian a second while turning), and what the
memory holds drifts with it: a kerb seen 2.5 m ahead stood 15-20 cm inside the pavement
by the time it was beside the chair. So the memory keeps its own frame, the odometry
frame corrected by the LIDAR (`_align`): each new scan's returns, as measured, are
matched point to line with what the memory holds of the LIDAR's slice, and the pose at
which they fit becomes the chair's pose in the memory's frame, for every layer. Only
what the returns constrain is corrected (down a corridor the motion along it is left to
odometry), at most `align_step` and `align_turn` a frame, and a frame that asks for more
than three times that is refused (another surface matched).

Each sensor's frame is taken once (`source_ns`): the cameras' layers are not placed
again at the pose of the LIDAR's next frame, when the chair has moved on.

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
from shared.geometry import compose, inverse, transform_points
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

    align: bool = True  # the LIDAR's slice aligned with what the memory holds of it
    align_range: float = 3.0  # m, the LIDAR returns the alignment uses
    align_gate: float = 0.15  # m, a return further than this from the memory is another thing
    align_pairs: int = 30  # fewer returns near remembered ones: no alignment that frame
    align_step: float = 0.05  # m the alignment moves the memory per m of the chair's motion
    align_turn: float = 0.05  # rad it turns it per m of motion (odometry drifts with motion)
    align_refuse: float = 0.05  # m or rad in one go: another surface matched, not drift

    def __post_init__(self) -> None:
        for key in (
            "cell",
            "horizon",
            "radius",
            "travel",
            "drop_travel",
            "align_range",
            "align_gate",
            "align_step",
            "align_turn",
            "align_refuse",
        ):
            v = getattr(self, key)
            require(v > 0, key, f"must be > 0, got {v}")
        require(self.cap >= 1, "cap", f"must be >= 1, got {self.cap}")
        require(self.align_pairs >= 3, "align_pairs", f"must be >= 3, got {self.align_pairs}")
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
    # the LIDAR's slice: its returns as measured (K, 2), beam order; None: the bins only
    returns: np.ndarray | None = None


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
        # the memory's own frame against odometry's: the LIDAR's alignments (identity
        # until one), so that odometry's drift stops moving what the chair remembers
        self._to_map = Pose2D(0.0, 0.0, 0.0)
        # what the alignment matches against: the LIDAR's returns at their first sighting
        # (the slice's layer moves a point to each new sighting, and a scan matched with
        # the last one would add up each frame's error), forgotten as the others are
        self._reference = _Layer.empty()
        self._motion = 0.0  # odometer's reading at the last alignment
        self.aligned = 0  # frames whose alignment moved the memory
        self.misaligned = 0  # frames whose alignment was refused (more than 3x a step)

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
        bearings = self._bearings(obs)
        inc = obs.angle_increment
        fresh = {lo.name: self._fresh(lo) for lo in obs.layers}
        scan = next((lo for lo in obs.layers if lo.name == SCAN), None)
        pose = self.in_map(pose)
        if self.params.align and scan is not None and fresh[SCAN]:
            pose = self._align(pose, scan, bearings)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        for lo in obs.layers:
            mem = self._layers.get(lo.name)
            if mem is None or not fresh[lo.name]:
                continue
            if len(mem.keys):
                self._clear_seen_free(mem, pose, c, s, obs.angle_min, inc, lo)
            if lo.returns is not None:  # the LIDAR's returns as measured, every one
                pts = transform_points(pose, lo.returns)
                x, y = (np.ascontiguousarray(pts[:, i]) for i in (0, 1))
                if x.size:
                    self._insert(mem, x, y, obs.stamp_ns)
            else:
                x, y = self._remember(mem, pose, c, s, lo.ranges, bearings, obs.stamp_ns)
            if lo.name == SCAN and x.size:
                self._refer(x, y, obs.stamp_ns)
        cameras = fresh.get(obs.layers[0].name, True) if obs.layers else True
        if cameras and obs.floor_level is not None and len(self._layers[DROP].keys):
            self._clear_level(self._layers[DROP], pose, c, s, obs)
        if cameras and obs.drops is not None:
            self._remember(self._layers[DROP], pose, c, s, obs.drops, bearings, obs.stamp_ns)
        self._forget(pose, obs.stamp_ns)
        self._forget_reference(pose, obs.stamp_ns)

    def in_map(self, pose: Pose2D) -> Pose2D:
        """An odometry pose in the memory's frame."""
        return compose(self._to_map, pose)

    def _align(
        self, pose: Pose2D, scan: LayerObservation, bearings: tuple[np.ndarray, np.ndarray]
    ) -> Pose2D:
        """The pose, in the memory's frame, at which the LIDAR's returns now lie on what
        the memory holds of its slice; the memory's frame follows it.

        Point to line (each return's line through its neighbouring bins'), a few Gauss-
        Newton steps, and only along what the returns constrain: beside one straight
        wall or down a corridor the motion along it is not seen, and is left to
        odometry (the information matrix's weak directions are dropped). The matching is
        against the returns' first sightings (`_reference`), so that frames' errors do not
        add up; a correction is capped by the motion since the last (`align_step`,
        `align_turn` per metre: a chair standing still does not drift, and gains only
        noise), and one of more than `align_refuse` is another surface matched, refused."""
        p = self.params
        mem = self._reference
        moved = min(self.odometer - self._motion, 1.0)  # m (and turn) since the last one
        if moved < 1e-3 or len(mem.keys) < p.align_pairs:
            return pose  # a chair standing still does not drift: nothing to take out
        if scan.returns is not None:  # as measured
            lx, ly = scan.returns[:, 0], scan.returns[:, 1]
            ok = np.hypot(lx, ly) <= p.align_range
        else:  # at the bins' centres
            r = np.asarray(scan.ranges, dtype=np.float64)
            cos_b, sin_b = bearings
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(r) & (r > 0.0) & (r <= p.align_range)
            lx, ly = r * cos_b, r * sin_b
        lx, ly = np.where(ok, lx, np.nan), np.where(ok, ly, np.nan)
        tx, ty = np.roll(lx, -1) - np.roll(lx, 1), np.roll(ly, -1) - np.roll(ly, 1)
        span = np.hypot(tx, ty)
        with np.errstate(invalid="ignore"):
            use = ok & np.isfinite(span) & (span > 1e-6) & (span < 2.0 * p.align_gate)
        if np.count_nonzero(use) < p.align_pairs:
            return pose
        lx, ly = np.ascontiguousarray(lx[use]), np.ascontiguousarray(ly[use])
        nx, ny = -ty[use] / span[use], tx[use] / span[use]
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        bx, by, rr = kernels.memory_body(mem.x, mem.y, pose.x, pose.y, c, s)
        near = rr <= p.align_range + p.align_gate
        if np.count_nonzero(near) < p.align_pairs:
            return pose
        mx, my = bx[near], by[near]
        th = dx = dy = 0.0  # the memory's points, body frame: u = R(th) m + (dx, dy)
        for _ in range(4):
            ct, st = math.cos(th), math.sin(th)
            ux = np.ascontiguousarray(ct * mx - st * my + dx)
            uy = np.ascontiguousarray(st * mx + ct * my + dy)
            idx, d2 = kernels.nearest_pairs(lx, ly, ux, uy, p.align_gate)
            good = d2 <= p.align_gate * p.align_gate
            if np.count_nonzero(good) < p.align_pairs:
                return pose
            k = idx[good]
            qx, qy, gx, gy = ux[k], uy[k], nx[good], ny[good]
            e = (qx - lx[good]) * gx + (qy - ly[good]) * gy
            jac = np.stack([qx * gy - qy * gx, gx, gy], axis=1)
            info = jac.T @ jac
            w, v = np.linalg.eigh(info)
            strong = w > 0.25 * w[-1]  # directions the returns constrain well
            step = -(v[:, strong] @ ((v[:, strong].T @ (jac.T @ e)) / w[strong]))
            cd, sd = math.cos(step[0]), math.sin(step[0])
            dx, dy = cd * dx - sd * dy + step[1], sd * dx + cd * dy + step[2]
            th += step[0]
            if abs(step[0]) < 1e-5 and abs(step[1]) + abs(step[2]) < 1e-4:
                break
        shift = math.hypot(dx, dy)
        if abs(th) > p.align_refuse or shift > p.align_refuse:
            self.misaligned += 1
            return pose
        self._motion = self.odometer
        step, turn = p.align_step * moved, p.align_turn * moved
        f = min(1.0, turn / max(abs(th), 1e-12), step / max(shift, 1e-12))
        if f * (abs(th) + shift) < 1e-7:
            return pose
        th, dx, dy = th * f, dx * f, dy * f
        # u = A m with A = (dx, dy, th); the pose at which m is seen where it is now: pose A^-1
        corrected = compose(pose, inverse(Pose2D(dx, dy, th)))
        self._to_map = compose(corrected, inverse(compose(inverse(self._to_map), pose)))
        self.aligned += 1
        return corrected

    def _refer(self, x: np.ndarray, y: np.ndarray, stamp_ns: int) -> None:
        """The returns in cells the reference does not hold yet go into it."""
        if not self.params.align:
            return
        cell = self.params.cell
        keys = ((np.floor(x / cell).astype(np.int64) + (1 << 31)) << 32) | (
            np.floor(y / cell).astype(np.int64) + (1 << 31)
        )
        new = ~np.isin(keys, self._reference.keys)
        if new.any():
            args = (int(stamp_ns), self.odometer, cell)
            ref = self._reference
            ref.set(kernels.memory_insert(*ref.arrays(), x[new], y[new], *args))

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
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each bin's obstacle remembered; their odometry-frame points."""
        r = np.ascontiguousarray(ranges, dtype=np.float64)
        x, y = kernels.memory_sightings(r, *bearings, pose.x, pose.y, c, s)
        if x.size:
            self._insert(mem, x, y, stamp_ns)
        return x, y

    def add(self, name: str, points: np.ndarray, stamp_ns: int) -> None:
        """Remember odometry-frame points (K, 2) of a layer as seen at `stamp_ns` (a map
        known beforehand; the cap and the horizon apply from the next update)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            m = self._to_map
            cm, sm = math.cos(m.yaw), math.sin(m.yaw)
            x = np.ascontiguousarray(m.x + cm * pts[:, 0] - sm * pts[:, 1])
            y = np.ascontiguousarray(m.y + sm * pts[:, 0] + cm * pts[:, 1])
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

    def _forget_reference(self, pose: Pose2D, now_ns: int) -> None:
        """The alignment's reference forgotten as the obstacles are (horizon, radius,
        travel): what odometry placed long ago is no reference."""
        p, ref = self.params, self._reference
        if len(ref.keys):
            oldest = now_ns - int(p.horizon * 1e9)
            kept, _ = kernels.memory_forget(
                *ref.arrays(), oldest, pose.x, pose.y, p.radius**2, self.odometer - p.travel
            )
            ref.set(kept)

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
        """Every remembered point per layer (K, 2): in the body frame at the odometry
        pose `pose`, or in the odometry frame (`frame="odom"`)."""
        out = {}
        back = inverse(self._to_map)
        pose = self.in_map(pose)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        cb, sb = math.cos(back.yaw), math.sin(back.yaw)
        for name, mem in self._layers.items():
            if frame == "odom":
                ox, oy = back.x + cb * mem.x - sb * mem.y, back.y + sb * mem.x + cb * mem.y
                out[name] = np.stack([ox, oy], axis=1)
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
        pose = self.in_map(pose)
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
            out.append(LayerObservation(SCAN, r, lo, free_to, None, lr.source_ns, lr.returns))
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
