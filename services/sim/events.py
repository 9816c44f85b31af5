"""Run bookkeeping as the brief defines it: collisions, clearance, goal, drop, no progress.

Pure: the physics feeds contact starts and ends and the chair's pose with the sim time;
nothing here reads a clock or touches pymunk.

Definitions (the brief's "What a run measures", with the readings adopted here):
- A collision is the start of contact between a chair layer's footprint and an obstacle
  whose z band overlaps the layer's band. A contact with an obstacle that starts while
  another layer still touches it, or less than `merge_s` (1 s) after the last contact
  with it ended, belongs to the same collision (one wall scraped twice is one collision;
  the key is the obstacle, the layer recorded is the one that touched first).
- Where on the chair: the contact point in the body frame is `front` when x is within
  0.1 m of the layer footprint's largest x, `rear` within 0.1 m of its smallest x, else
  `side`.
- In view: at that moment some sensor could see the contact point (shared/visibility.py):
  at some height in the overlap of the layer's and the obstacle's bands inside a depth
  camera's frustum and range, or at the LIDAR's height (when the obstacle's band holds it)
  inside its fov and range, with nothing of the chair itself nor of the world on the line
  of sight (its last 3 cm aside: the point lies on the obstacle's surface).
- Completed: f1 inside the goal circle within the time limit, at rest there (|v| below
  `REST_V`, |w| below `REST_W`) for `SETTLE_S` (0.5 s): a driver "reaches" a desk or a
  door by stopping at it, and the contacts on the way in count. The run's time is when
  the chair came to rest. Without a motion (the monitor used alone) entering the goal is
  enough. Not completed: the time
  limit passes, a drive wheel is over a floor region more than `drop_depth` (0.04 m) below
  the floor, or no progress: over the last `no_progress_s` (10 s) f1 never got
  `progress_m` (0.1 m) or further from where it was at the start of that window
  (sampled every 0.1 s; turning on the spot or rocking in place is no progress).
- Minimum clearance per layer: the smallest distance between the layer's footprint and any
  obstacle whose band overlaps it, over the run; 0 on contact.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.sim import kernels
from shared.config import ChairProfile, LayerProfile
from shared.geometry import (
    points_in_polygon,
    polygon_edges,
    segments_intersect,
)
from shared.scenario import Obstacle, Scenario
from shared.types import CollisionEvent, Motion, Pose2D
from shared.visibility import Sight

MERGE_S = 1.0
NO_PROGRESS_S = 10.0
PROGRESS_M = 0.1
PROGRESS_SAMPLE_S = 0.1
DROP_DEPTH = 0.04
WHERE_MARGIN = 0.1
VIEW_HEIGHT_SAMPLES = 5  # heights at which a contact point is looked for


@dataclass(frozen=True)
class RunEvent:
    """A run-level event: `goal`, `drop`, `time_limit` or `no_progress`."""

    t: float
    kind: str
    detail: str = ""
    point: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class RunOutcome:
    """What a run measured so far (final once `ended`)."""

    completed: bool
    reason: str  # running, goal, time_limit, drop, no_progress
    time_s: float
    collisions: list[CollisionEvent] = field(default_factory=list)
    min_clearance: dict[str, float] = field(default_factory=dict)
    ended: bool = False
    distance_m: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (the `trial` run fields; an unmeasured clearance is null)."""
        return {
            "completed": self.completed,
            "reason": self.reason,
            "time_s": round(self.time_s, 4),
            "collisions": [
                {
                    "t": round(c.t, 4),
                    "layer": c.layer,
                    "obstacle": c.obstacle,
                    "where": c.where,
                    "in_view": c.in_view,
                    "point": [round(c.point[0], 4), round(c.point[1], 4)],
                }
                for c in self.collisions
            ],
            "min_clearance": {
                k: (round(v, 4) if math.isfinite(v) else None)
                for k, v in self.min_clearance.items()
            },
            "distance_m": round(self.distance_m, 4),
        }


def bands_overlap(a_min: float, a_max: float, b_min: float, b_max: float) -> bool:
    """Open-interval overlap: bands that only touch (desk top at 0.70 on legs to 0.45) do not."""
    return a_min < b_max and b_min < a_max


def classify_where(layer: LayerProfile, x_body: float, margin: float = WHERE_MARGIN) -> str:
    """front / rear / side of the contact point along the layer footprint's x extent."""
    if not layer.footprint:
        return "side"
    xs = [x for poly in layer.footprint for x, _ in poly]
    if x_body > max(xs) - margin:
        return "front"
    if x_body < min(xs) + margin:
        return "rear"
    return "side"


class ClearanceGauge:
    """Distance from each layer's footprint to the nearest obstacle in its band, vectorised.

    For disjoint shapes the nearest pair is a vertex of one against an edge of the other,
    so two distance matrices per layer are enough: footprint vertices to obstacle edges,
    and obstacle vertices (circles: centres, less the radius) to footprint edges. Overlap
    is tested only when asked (`overlap_test`); the physics already knows its contacts.
    """

    def __init__(self, chair: ChairProfile, obstacles: Sequence[Obstacle]) -> None:
        self._layers: list[tuple[str, dict[str, Any]]] = []
        for lp in chair.layers:
            polys = [np.asarray(p, dtype=np.float64) for p in lp.footprint]
            if not polys:
                continue
            band = [o for o in obstacles if bands_overlap(lp.z_min, lp.z_max, o.z_min, o.z_max)]
            pol = [np.asarray(o.polygon, dtype=np.float64) for o in band if o.kind != "circle"]
            circ = [o for o in band if o.kind == "circle"]
            d: dict[str, Any] = {
                "polys": polys,
                "verts": np.concatenate(polys),
                "starts": np.concatenate([polygon_edges(p)[0] for p in polys]),
                "ends": np.concatenate([polygon_edges(p)[1] for p in polys]),
                "o_polys": pol,
            }
            pts = [np.zeros((0, 2))]
            radii = [np.zeros(0)]
            if pol:
                d["o_starts"] = np.concatenate([polygon_edges(p)[0] for p in pol])
                d["o_ends"] = np.concatenate([polygon_edges(p)[1] for p in pol])
                pts.append(d["o_starts"])
                radii.append(np.zeros(len(d["o_starts"])))
            if circ:
                pts.append(np.array([o.center for o in circ], dtype=np.float64))
                radii.append(np.array([o.radius for o in circ], dtype=np.float64))
            d["o_points"] = np.concatenate(pts)
            d["o_radii"] = np.concatenate(radii)
            d["n_poly_points"] = len(d["o_points"]) - len(circ)
            self._layers.append((lp.name, d))
        self._pairs = _GaugePairs([d for _, d in self._layers])
        # every layer's vertices, then edge starts, then edge ends, in one array: one
        # product places them all (row by row what each layer's own product gives) and
        # each kind's rows of every layer are one contiguous slice, as `nearest` wants them
        kinds = [[d[k] for _, d in self._layers] for k in ("verts", "starts", "ends")]
        self._stack = np.concatenate([a for rows in kinds for a in rows] or [np.zeros((0, 2))])
        at, self._slices = 0, []
        for rows in kinds:
            self._slices.append([])
            for a in rows:
                self._slices[-1].append(slice(at, at + len(a)))
                at += len(a)
        # each kind's rows of every layer, one slice: `_GaugePairs.nearest`'s `flat`
        self._kind_slices = [slice(r[0].start, r[-1].stop) for r in self._slices if r]

    @property
    def layers(self) -> list[str]:
        return [name for name, _ in self._layers]

    def measure(
        self, pose: Pose2D, *, overlap_test: bool = True, skip: Iterable[str] = ()
    ) -> dict[str, float]:
        """Clearance per layer at `pose` (inf when the layer's band holds no obstacle).

        Layers in `skip` are left out (the caller knows they touch something).
        """
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot = R p
        off = np.array([pose.x, pose.y])
        skip = set(skip)
        at = self._stack @ rot + off
        flat = [at[sl].ravel() for sl in self._kind_slices] if self._layers else None
        nearest = self._pairs.nearest([], flat, (float(pose.x), float(pose.y)))
        out = {}
        for i, (name, d) in enumerate(self._layers):
            if name not in skip:
                # the placed footprint only when the overlap test reads it
                v, a, b = (at[rows[i]] for rows in self._slices) if overlap_test else (at, at, at)
                out[name] = self._layer(d, v, a, b, nearest[i], overlap_test)
        return out

    @staticmethod
    def _layer(
        d: dict[str, Any],
        verts: np.ndarray,
        starts: np.ndarray,
        ends: np.ndarray,
        best: float,
        overlap_test: bool,
    ) -> float:
        if len(d["o_points"]) == 0:
            return math.inf
        if best <= 0.0:
            return 0.0
        if overlap_test:
            if (
                "o_starts" in d
                and segments_intersect(starts, ends, d["o_starts"], d["o_ends"]).any()
            ):
                return 0.0
            for p in d["o_polys"]:
                if points_in_polygon(verts, p).any():
                    return 0.0
            k = 0
            for p in d["polys"]:
                m = len(p)
                if points_in_polygon(d["o_points"], verts[k : k + m]).any():
                    return 0.0
                k += m
        return best


class _GaugePairs:
    """Every layer's (obstacle point, footprint edge) and (footprint vertex, obstacle edge)
    pairs in two flat lists, grouped by point: one distance per pair, each as
    `point_segment_distance` gives it, in a few array operations for all layers."""

    def __init__(self, layers: list[dict[str, Any]]) -> None:
        n_edges = [len(d["starts"]) for d in layers]
        n_verts = [len(d["verts"]) for d in layers]
        edge0 = np.cumsum([0] + n_edges[:-1])
        vert0 = np.cumsum([0] + n_verts[:-1])
        p_pt, p_edge, p_rad, v_vert, v_a, v_b = [], [], [], [], [], []
        of_point: list[int] = []
        of_vert: list[int] = []
        for i, d in enumerate(layers):
            for pt, rad in zip(d["o_points"], d["o_radii"], strict=True):
                p_pt.append(np.repeat(pt[None, :], n_edges[i], axis=0))
                p_edge.append(edge0[i] + np.arange(n_edges[i]))
                p_rad.append(rad)
                of_point.append(i)
            for j in range(n_verts[i] if "o_starts" in d else 0):
                v_vert.append(np.full(len(d["o_starts"]), vert0[i] + j))
                v_a.append(d["o_starts"])
                v_b.append(d["o_ends"])
                of_vert.append(i)
        self.layers = len(layers)
        # how far each layer's footprint reaches from f1: what bounds a pair from below
        self._reach = np.array([float(np.hypot(*d["verts"].T).max()) for d in layers])
        self._no_reach = np.full(len(layers), math.inf)
        self._layer_of_point = np.asarray(of_point, dtype=np.intp)
        self._layer_of_vert = np.asarray(of_vert, dtype=np.intp)
        pt = np.concatenate(p_pt) if p_pt else np.zeros((0, 2))
        edge = np.concatenate(p_edge).astype(np.intp) if p_edge else np.zeros(0, np.intp)
        vert = np.concatenate(v_vert).astype(np.intp) if v_vert else np.zeros(0, np.intp)
        a = np.concatenate(v_a) if v_a else np.zeros((0, 2))
        b = np.concatenate(v_b) if v_b else np.zeros((0, 2))
        self._radii = np.asarray(p_rad, dtype=np.float64)
        self._point_rows = np.cumsum([0] + [n_edges[i] for i in of_point[:-1]]).astype(np.intp)
        self._vert_rows = (  # empty when no obstacle has a vertex (a room of circles, or none)
            np.cumsum([0] + [len(layers[i]["o_starts"]) for i in of_vert[:-1]]).astype(np.intp)
            if len(of_vert)
            else np.zeros(0, np.intp)
        )
        # contiguous coordinates, and which placed edge or vertex each pair takes
        self._pt_x, self._pt_y = (np.ascontiguousarray(c) for c in pt.T)
        self._edge, self._vert = edge, vert
        self._ab = np.ascontiguousarray(np.concatenate([a.T, b.T]))  # (4, pairs) ax ay bx by

    def nearest(
        self,
        placed: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
        flat: list[np.ndarray] | None = None,
        center: tuple[float, float] | None = None,
    ) -> list[float]:
        """Per layer, the least distance over its pairs (inf: none), with the footprints
        `placed` (vertices, edge starts, edge ends) in the world; `flat`, if given, each
        kind's rows of every layer already in one array (x, y flattened); `center`, if
        given, where f1 is placed: the kernel then skips the pairs too far to matter."""
        if flat is None:
            empty = np.zeros(0)
            flat = [
                np.concatenate([p[i] for p in placed]).ravel() if placed else empty
                for i in range(3)
            ]
        verts, starts, ends = flat
        return kernels.gauge_nearest(
            self.layers,
            self._pt_x,
            self._pt_y,
            self._edge,
            self._point_rows,
            self._radii,
            self._layer_of_point,
            starts,
            ends,
            self._vert,
            self._ab,
            self._vert_rows,
            self._layer_of_vert,
            verts,
            *((0.0, 0.0) if center is None else center),
            self._no_reach if center is None else self._reach,
        ).tolist()


class _DropRegion:
    """A drop's outline for one point at a time: `points_in_polygon`'s crossing number in
    plain floats, operation for operation, behind a bounding box outside which it cannot
    hold (no edge straddles the point's y there, or every one that does is crossed)."""

    MARGIN = 1e-6  # m, far beyond the rounding of a crossing's x

    def __init__(self, poly: np.ndarray) -> None:
        a, b = polygon_edges(poly)
        self._a = a.tolist()
        self._b = b.tolist()
        self._x0, self._x1 = float(a[:, 0].min()) - self.MARGIN, float(a[:, 0].max()) + self.MARGIN
        self._y0, self._y1 = float(a[:, 1].min()), float(a[:, 1].max())

    def contains(self, px: float, py: float) -> bool:
        if not (self._x0 < px < self._x1 and self._y0 <= py < self._y1):
            return False
        inside = False
        for (a0, a1), (b0, b1) in zip(self._a, self._b, strict=True):
            if (a1 > py) != (b1 > py):
                dy = b1 - a1
                x_cross = a0 + (py - a1) * (b0 - a0) / (1.0 if dy == 0.0 else dy)
                if px < x_cross:
                    inside = not inside
        return inside


REST_V = 0.05  # m/s
REST_W = 0.2  # rad/s
SETTLE_S = 0.5  # s


class RunMonitor:
    """Turns contact starts/ends and poses into the brief's run measures."""

    def __init__(
        self,
        scenario: Scenario,
        chair: ChairProfile,
        *,
        merge_s: float = MERGE_S,
        no_progress_s: float = NO_PROGRESS_S,
        progress_m: float = PROGRESS_M,
        drop_depth: float = DROP_DEPTH,
    ) -> None:
        self.scenario = scenario
        self.chair = chair
        self.merge_s = merge_s
        self.no_progress_s = no_progress_s
        self.progress_m = progress_m
        self.gauge = ClearanceGauge(chair, scenario.obstacles)
        self.sight = Sight(chair, scenario.obstacles)
        self._layers = {lp.name: lp for lp in chair.layers}
        self._obstacles = {o.name: o for o in scenario.obstacles}
        half = chair.drive.track / 2.0
        self._wheels = ((0.0, half), (0.0, -half))  # left, right drive wheel
        self._drops = [
            _DropRegion(np.asarray(f.polygon, dtype=np.float64))
            for f in scenario.floor
            if f.height < -drop_depth
        ]
        self._touching: dict[str, set[str]] = {}  # obstacle -> layers in contact now
        self._last_end: dict[str, float] = {}  # obstacle -> when its last contact ended
        self._collisions: list[CollisionEvent] = []
        self._min_clearance = {lp.name: math.inf for lp in chair.layers}
        self._samples: deque[tuple[float, float, float]] = deque()
        self._last_xy: tuple[float, float] | None = None
        self._distance = 0.0
        self._t = 0.0
        self._ended: RunEvent | None = None
        self._rest_since: float | None = None

    @property
    def ended(self) -> bool:
        return self._ended is not None

    @property
    def collisions(self) -> list[CollisionEvent]:
        return list(self._collisions)

    def in_contact(self, layer: str) -> bool:
        return any(layer in layers for layers in self._touching.values())

    def contact_begin(
        self, t: float, layer: str, obstacle: str, point: tuple[float, float], pose: Pose2D
    ) -> CollisionEvent | None:
        """A layer started touching an obstacle at world `point`: a new collision, or merged.

        After the run ended the collision is still returned (the session's: the stack's
        status counts it) but the run's outcome no longer changes."""
        touching = self._touching.setdefault(obstacle, set())
        merged = bool(touching) or t - self._last_end.get(obstacle, -math.inf) < self.merge_s
        touching.add(layer)
        if not self.ended:  # after the run: still a collision of the session, not of the run
            self._min_clearance[layer] = 0.0
        if merged:
            return None
        lp = self._layers[layer]
        ob = self._obstacles.get(obstacle)
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        dx, dy = point[0] - pose.x, point[1] - pose.y
        pb = np.array([[c * dx + s * dy, -s * dx + c * dy]])
        z_lo = max(lp.z_min, ob.z_min) if ob else lp.z_min
        z_hi = min(lp.z_max, ob.z_max) if ob else lp.z_max
        in_view = self.sight.contact_in_view(
            pose,
            (float(pb[0, 0]), float(pb[0, 1])),
            (z_lo, z_hi),
            (ob.z_min, ob.z_max) if ob else (z_lo, z_hi),
            VIEW_HEIGHT_SAMPLES,
        )
        ev = CollisionEvent(
            t=t,
            layer=layer,
            obstacle=obstacle,
            where=classify_where(lp, float(pb[0, 0])),
            in_view=in_view,
            point=(float(point[0]), float(point[1])),
        )
        if not self.ended:
            self._collisions.append(ev)
        return ev

    def contact_end(self, t: float, layer: str, obstacle: str) -> None:
        touching = self._touching.get(obstacle)
        if touching is None:
            return
        touching.discard(layer)
        if not touching:
            self._last_end[obstacle] = t

    def update(
        self,
        t: float,
        pose: Pose2D,
        *,
        measure_clearance: bool = True,
        motion: Motion | None = None,
    ) -> list[RunEvent]:
        """Advance to time `t` with f1 at `pose`; returns the run event that ended it, if any."""
        if self.ended:
            return []
        self._t = t
        xy = (pose.x, pose.y)
        if self._last_xy is not None:
            self._distance += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        if measure_clearance:
            touching = {name for layers in self._touching.values() for name in layers}
            for name, d in self.gauge.measure(pose, overlap_test=False, skip=touching).items():
                if d < self._min_clearance[name]:
                    self._min_clearance[name] = d
        ev = self._check_end(t, pose, motion)
        if ev is not None:
            self._ended = ev
            return [ev]
        return []

    def _check_end(self, t: float, pose: Pose2D, motion: Motion | None) -> RunEvent | None:
        if self._drops:
            # transform_points, in floats: rotate by the yaw, then translate
            c, s = math.cos(pose.yaw), math.sin(pose.yaw)
            wheels = [
                (c * bx - s * by + pose.x, s * bx + c * by + pose.y) for bx, by in self._wheels
            ]
            for region in self._drops:
                for i, (wx, wy) in enumerate(wheels):
                    if region.contains(wx, wy):
                        return RunEvent(t, "drop", ("left", "right")[i] + " drive wheel", (wx, wy))
        g = self.scenario.goal
        in_goal = math.hypot(pose.x - g.center[0], pose.y - g.center[1]) <= g.radius
        at_rest = motion is None or (abs(motion.v) < REST_V and abs(motion.w) < REST_W)
        if in_goal and at_rest and t <= self.scenario.time_limit:
            if self._rest_since is None:
                self._rest_since = t
            if motion is None or t - self._rest_since >= SETTLE_S - 1e-9:
                return RunEvent(self._rest_since, "goal", "", (pose.x, pose.y))
        else:
            self._rest_since = None
        if t > self.scenario.time_limit:
            return RunEvent(t, "time_limit", f"{self.scenario.time_limit:g} s", (pose.x, pose.y))
        return self._check_progress(t, pose)

    def _check_progress(self, t: float, pose: Pose2D) -> RunEvent | None:
        if not math.isfinite(self.no_progress_s):
            return None  # a person drives: standing still is theirs to choose
        s = self._samples
        if s and t < s[-1][0] + PROGRESS_SAMPLE_S - 1e-9:
            return None
        s.append((t, pose.x, pose.y))
        start = t - self.no_progress_s
        while len(s) > 1 and s[1][0] <= start + 1e-9:
            s.popleft()
        if s[0][0] > start + 1e-9:
            return None  # the window is not yet full
        arr = np.asarray(s)
        moved = float(np.hypot(arr[:, 1] - arr[0, 1], arr[:, 2] - arr[0, 2]).max())
        if moved < self.progress_m:
            return RunEvent(
                t,
                "no_progress",
                f"f1 moved {moved:.3f} m in {self.no_progress_s:g} s",
                (pose.x, pose.y),
            )
        return None

    def outcome(self) -> RunOutcome:
        ev = self._ended
        return RunOutcome(
            completed=ev is not None and ev.kind == "goal",
            reason=ev.kind if ev is not None else "running",
            time_s=ev.t if ev is not None else self._t,
            collisions=list(self._collisions),
            min_clearance=dict(self._min_clearance),
            ended=ev is not None,
            distance_m=self._distance,
        )


def obstacles_in_band(obstacles: Iterable[Obstacle], z_min: float, z_max: float) -> list[Obstacle]:
    """The obstacles whose z band overlaps [z_min, z_max]."""
    return [o for o in obstacles if bands_overlap(z_min, z_max, o.z_min, o.z_max)]


__all__ = [
    "ClearanceGauge",
    "RunEvent",
    "RunMonitor",
    "RunOutcome",
    "bands_overlap",
    "classify_where",
    "obstacles_in_band",
]
