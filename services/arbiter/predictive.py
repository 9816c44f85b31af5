"""The predictive arbiter core: each layer's footprint swept over the stopping horizon.

For a wheel demand (v_ml, v_mr) it predicts the stopping trajectory: the wheels ramp
from their measured speeds toward the demand (at `accel` speeding up, `decel` slowing,
as the motor driver does) for `reaction_time`, then ramp to zero at `decel`, through
the motors' first-order lag; the pose follows eqs 1-4. Along it, every layer's
footprint polygons (the chair profile's, not the ellipses) are checked against that
layer's obstacle points (current, remembered, and drop edges at legs level), in the
body frame of now. The demand is admissible when its stopping trajectory keeps
`margin`; it passes unchanged when it is admissible and its path ahead (held for
`look_ahead` metres of travel) is not blocked, so open space costs no time.
Otherwise each wheel demand is scaled by a factor in [0, 1] (never raised, never
reversed), as DLAFF damps, and the admissible pair of scales closest to the demand
(a dynamic window over the reachable commands, weighted to keep the driver's
direction) that leads round the block, held or along an S-bend (deflect, then
straighten), wins: unequal scales deflect the chair round an obstacle instead of
stopping it for good in front of it. When nothing leads round
(a wall), the admissible demand passes and the chair brakes as late as it safely
can. docs/assist.md has the equations (P1-P11).

The inner loops (the trajectories, the points' split, the grids' images, the
clearances) are compiled kernels (kernels.py); `warm_up` compiles them before a
service's loop. Pure: no I/O, no clock, no bus.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from services.arbiter import kernels
from shared.config import ChairProfile, ConfigError, DriveProfile, require
from shared.geometry import is_convex, points_in_polygon, polygon_area, triangulate
from shared.types import WheelDemand

_SQRT2 = math.sqrt(2.0)
_CHAMFER = 0.98  # cv2's 5x5 chamfer distance (1, 1.4, 2.1969) is within 2% of Euclidean
_GRID_MAX = 12.0  # m: no grid side is longer (the points are pruned to the reach first)
GROUP = 8  # boundary samples per group: a group far from every point is skipped whole
DENSE = 0.3  # when more of the groups than this are near points, check every sample
BATCH = 8  # search candidates evaluated at once, cheapest first
WAYS_ROUND = 8  # the cheapest moving candidates tried as a way round a block
KEEP_MOVING = 0.3  # a way round a block keeps at least this much of the demand's motion
REF_RADIUS = 0.5  # m: a turn of w moves the footprint about w * this (motion measure)


@dataclass(frozen=True)
class PredictParams:
    """Tuning of the prediction (docs/assist.md explains each term)."""

    reaction_time: float = 0.15  # s the demand holds before a stop can begin
    margin: float = 0.02  # m, guaranteed clearance of the stopping trajectory (in the model)
    cell: float = 0.025  # m, obstacle distance grid (for points beyond `near`)
    spacing: float = 0.025  # m between the footprint's boundary samples
    poses: int = 16  # checked poses per trajectory
    search_poses: int = 16  # the same for the search's candidates (fewer: wider gaps, eq P7)
    scales: int = 4  # steps of each wheel's scale in the search: 0, 1/n, ..., 1
    turn_weight: float = 2.0  # cost of a turn-rate change against a speed change (eq P9)
    look_ahead: float = 1.0  # m of f1's path a command must not lead into a block (eq P10)
    look_turn: float = 0.8  # rad of turn on the spot, the same
    look_time: float = 2.0  # s, the longest a command is held to look ahead
    dt: float = 0.02  # s, the dynamics' integration step
    look_dt: float = 0.05  # s, the same for the look ahead
    s_bend: bool = True  # the search also looks ahead along S-bends (eq P10b)

    def validate(self) -> None:
        for key in ("reaction_time", "margin"):
            v = getattr(self, key)
            require(v >= 0.0, key, f"must be >= 0, got {v}")
        for key in (
            "cell",
            "spacing",
            "dt",
            "look_dt",
            "turn_weight",
            "look_ahead",
            "look_turn",
            "look_time",
        ):
            v = getattr(self, key)
            require(v > 0.0, key, f"must be > 0, got {v}")
        for key in ("poses", "search_poses"):
            require(getattr(self, key) >= 2, key, f"must be >= 2, got {getattr(self, key)}")
        require(self.scales >= 1, "scales", f"must be >= 1, got {self.scales}")

    @property
    def loss(self) -> float:
        """What the grid and the boundary samples can hide of the true clearance (eq P6)."""
        return self.cell * _SQRT2 + self.spacing / 2.0


@dataclass(frozen=True)
class Prediction:
    """What the prediction chose, and why."""

    wheels: WheelDemand  # the command for the motors
    scale: tuple[float, float]  # (left, right) factors applied to the wheel demands
    admissible: bool  # the demand passed unchanged (then wheels == demand)
    clearance: float  # m, lower bound along the chosen stopping trajectory (inf: nothing near)
    layer: str  # the layer whose points stopped the demand ("" when it kept its margin)
    blocked: bool  # the demand's path ahead was blocked (eq P10)
    candidates: int  # stopping trajectories evaluated


# --- the chair's outline, sampled ------------------------------------------------------


@dataclass(frozen=True)
class _Outline:
    name: str
    polygons: tuple[np.ndarray, ...]
    samples: np.ndarray  # (S, 2) points on the boundary of the union of the polygons
    radius: float  # largest distance of a sample from f1
    groups: np.ndarray  # (G, GROUP, 2) the samples in runs along the outline (last padded)
    centres: np.ndarray  # (G, 2) each group's centre
    spread: np.ndarray  # (G,) largest distance from a group's centre to its samples
    planes: np.ndarray  # (E, 3) outward unit normal (nx, ny) and offset c of each edge
    pieces: np.ndarray  # (K,) where each convex piece's edges start in `planes`


def _boundary(polygons: Sequence[np.ndarray], spacing: float) -> np.ndarray:
    """Points every `spacing` (or closer) along the outline of the union of `polygons`:
    each polygon's edges, less what lies inside another polygon of the same layer."""
    out = []
    for i, poly in enumerate(polygons):
        ccw = polygon_area(poly) > 0.0
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            n = max(1, math.ceil(float(np.linalg.norm(b - a)) / spacing))
            t = np.arange(n) / n
            pts = a + t[:, None] * (b - a)
            d = b - a
            normal = np.array([d[1], -d[0]]) / max(float(np.linalg.norm(d)), 1e-12)
            probe = pts + (normal if ccw else -normal) * 1e-3  # just outside this polygon
            keep = np.ones(len(pts), dtype=bool)
            for j, other in enumerate(polygons):
                if j != i:
                    keep &= ~points_in_polygon(probe, other)
            out.append(pts[keep])
    return np.concatenate(out) if out else np.zeros((0, 2))


@lru_cache(maxsize=16)
def _outlines(footprints: tuple, spacing: float) -> tuple[_Outline, ...]:
    result = []
    for name, polys in footprints:
        arrays = tuple(np.asarray(p, dtype=np.float64) for p in polys)
        samples = _boundary(arrays, spacing)
        radius = float(np.hypot(samples[:, 0], samples[:, 1]).max()) if len(samples) else 0.0
        n_groups = max(1, math.ceil(len(samples) / GROUP))
        padded = np.concatenate(
            [samples, np.repeat(samples[-1:], n_groups * GROUP - len(samples), 0)]
        )
        groups = padded.reshape(n_groups, GROUP, 2)
        centres = groups.mean(axis=1)
        spread = np.linalg.norm(groups - centres[:, None, :], axis=2).max(axis=1)
        planes, pieces = _planes(arrays)
        for a in (samples, groups, centres, spread, planes, pieces):
            a.setflags(write=False)
        result.append(
            _Outline(name, arrays, samples, radius, groups, centres, spread, planes, pieces)
        )
    return tuple(result)


def _planes(polygons: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The footprint as convex pieces (a polygon that is not convex, by triangles), each
    as the half-planes n . p <= c of its edges."""
    rows, starts = [], []
    for poly in polygons:
        for piece in [poly] if is_convex(poly) else triangulate(poly):
            piece = np.asarray(piece, dtype=np.float64)
            if polygon_area(piece) < 0.0:
                piece = piece[::-1]
            starts.append(len(rows))
            for a, b in zip(piece, np.roll(piece, -1, axis=0), strict=True):
                d = b - a
                n = np.array([d[1], -d[0]]) / max(float(np.linalg.norm(d)), 1e-12)
                rows.append((n[0], n[1], float(n @ a)))
    return np.array(rows, dtype=np.float64).reshape(-1, 3), np.array(starts, dtype=np.intp)


def outlines(chair: ChairProfile, spacing: float) -> tuple[_Outline, ...]:
    """Each layer's outline samples (cached per chair and spacing)."""
    return _outlines(tuple((lp.name, lp.footprint) for lp in chair.layers if lp.footprint), spacing)


# --- stopping trajectories -------------------------------------------------------------


@lru_cache(maxsize=64)
def _lag_weights(dt: float, lag: float, n: int) -> tuple[int, float, int, np.ndarray, np.ndarray]:
    """The motors' first-order lag over n steps of dt (eq P3), y_0 = s0, y_j = (1 -
    alpha) y_(j-1) + alpha u_j, which `kernels.stop_motion` takes in closed form,
    y_(b+k) = beta^k (y_b + alpha sum_(i<=k) beta^-i u_(b+i)), in chunks short enough
    that beta^-k stays well inside float64: its mode (0: no lag, 1: a lag that settles
    within a step, 2: the closed form), alpha, the chunk, and numpy's powers beta^-k
    and beta^k for each step after the first."""
    alpha = 1.0 - math.exp(-dt / lag) if lag > 0.0 else 1.0
    beta = 1.0 - alpha
    chunk = max(1, int(300.0 / max(-math.log(beta), 1e-12))) if beta > 0.0 else 1
    grow, decay = np.zeros(max(n - 1, 0)), np.zeros(max(n - 1, 0))
    if beta > 0.0:
        for j in range(1, n, chunk):
            m = min(chunk, n - j)
            k = np.arange(1, m + 1)
            grow[j - 1 : j - 1 + m] = beta ** (-k.astype(np.float64))
            decay[j - 1 : j - 1 + m] = beta**k
    for a in (grow, decay):
        a.setflags(write=False)
    return (0 if lag <= 0.0 else 2 if beta > 0.0 else 1), alpha, chunk, grow, decay


@lru_cache(maxsize=16)
def _spread(poses: int) -> np.ndarray:
    """The poses' fractions of how far a trajectory moves, 0 to 1."""
    out = np.linspace(0.0, 1.0, poses)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Trajectories:
    """C stopping trajectories sampled at P poses each, in the body frame of now."""

    x: np.ndarray  # (C, P)
    y: np.ndarray
    yaw: np.ndarray
    path: np.ndarray  # (C, P) cumulative path length of f1 (m)
    turn: np.ndarray  # (C, P) cumulative |rotation| (rad)

    def take(self, rows: np.ndarray) -> Trajectories:
        return Trajectories(*(a[rows] for a in (self.x, self.y, self.yaw, self.path, self.turn)))

    @classmethod
    def concat(cls, *parts: Trajectories) -> Trajectories:
        fields = ("x", "y", "yaw", "path", "turn")
        return cls(*(np.concatenate([getattr(t, f) for t in parts]) for f in fields))


def stopping_trajectories(
    start: tuple[float, float],
    targets: np.ndarray,
    drive: DriveProfile,
    params: PredictParams,
    hold: np.ndarray | float | None = None,
    dt: float | None = None,
) -> Trajectories:
    """Eqs P1-P4: the wheels ramp from `start` (left, right, m/s) toward each target
    (C, 2) for `hold` s (default `reaction_time`; one for all or one per target), then
    to zero at `decel`, through the motor lag; poses from eqs 1-4, `poses` of them
    evenly spread over how far each trajectory moves until it stops."""
    # copies in the kernels' types (float64, C order, writable: one compiled version)
    targets = np.array(targets, dtype=np.float64).reshape(-1, 2)
    s0 = np.array(start, dtype=np.float64)
    dt = float(params.dt if dt is None else dt)
    held = params.reaction_time if hold is None else hold
    tr = np.array(np.broadcast_to(np.asarray(held, dtype=np.float64), len(targets)))
    # the wheels at the end of the hold; the stop after it takes |s1| / decel, and the
    # lag settles in 4 of its time constants
    lag = float(drive.motor_lag)
    accel, decel = float(drive.accel), float(drive.decel)
    s1, t_stop = kernels.hold_ends(s0, targets, tr, accel, decel, 4.0 * lag)
    n = int(math.ceil(t_stop / dt)) + 1
    mode, alpha, chunk, grow, decay = _lag_weights(dt, lag, n)
    v, w, yaw, mid = kernels.stop_motion(
        s0,
        targets,
        tr,
        s1,
        n,
        dt,
        accel,
        decel,
        mode,
        alpha,
        chunk,
        grow,
        decay,
        float(drive.track),
    )
    # the poses evenly spaced in how far the footprint moves (f1's path plus its turn at
    # REF_RADIUS), interpolated between the integration steps: eq P7's gaps even out
    at = kernels.stop_poses(
        v, w, yaw, np.cos(mid), np.sin(mid), dt, _spread(params.poses), REF_RADIUS
    )
    return Trajectories(*at)


# --- clearance -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Points:
    """A layer's obstacle points split for the checks: `far` on the distance grid, `near`
    (within `near_by` of the footprint now) exactly, with their distance now."""

    far: np.ndarray
    near: np.ndarray
    near_now: np.ndarray


def _split(points: np.ndarray, outline: _Outline, near_by: float, reach: float) -> _Points:
    """Drop the points farther than `reach` from f1 (NaN and inf too: no trajectory gets
    there) and those inside the chair's own outline now (the chair stands there: its
    own returns, a remembered point that odometry error moved under it), and set apart
    those within `near_by` of it."""
    pts = np.require(points, np.float64, ["C", "W"]).reshape(-1, 2)
    far, near, near_now = kernels.split_points(
        pts, float(reach * reach), outline.samples, outline.planes, outline.pieces, float(near_by)
    )
    return _Points(far, near, near_now)


@dataclass(frozen=True)
class _Grid:
    """The distance transform of a layer's points over the region the chair may sweep,
    on the lattice of cells of f1 now (cell (i, j) spans [i, i + 1) x [j, j + 1) cells)."""

    kx: int  # the grid's first cell, x / cell
    ky: int
    nx: int
    ny: int
    dist: np.ndarray  # (ny * nx,) metres from each cell's centre to the nearest point's cell


def distance_grid(
    points: np.ndarray, bounds: tuple[float, float, float, float], cell: float
) -> _Grid | None:
    """Eq P5: rasterise the points inside `bounds` (x0, y0, x1, y1), widened to whole
    cells of the lattice, and take the distance transform; None when no point lies
    inside. A point's cell is the same in any grid that holds it."""
    x0, y0, x1, y1 = bounds
    if not (x1 - x0 <= _GRID_MAX and y1 - y0 <= _GRID_MAX):
        raise ValueError(f"distance grid: bounds {bounds} wider than {_GRID_MAX} m")
    kx, ky = math.floor(x0 / cell), math.floor(y0 / cell)
    nx, ny = math.ceil(x1 / cell) - kx + 1, math.ceil(y1 / cell) - ky + 1
    pts = np.require(points, np.float64, ["C", "W"]).reshape(-1, 2)
    img, hit = kernels.rasterise(pts, kx, ky, nx, ny, 1.0 / float(cell))
    if not hit:
        return None
    dist = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_5).ravel()
    dist *= cell * _CHAMFER
    return _Grid(kx, ky, nx, ny, dist)


NEAR_EPS = 1e-5  # m: a near point may come this much closer (rounding, not motion)


@dataclass(frozen=True)
class _Stack:
    """Every layer's outline groups stacked, for the kernels: (G, 2) centres, (G, GROUP)
    sample x and y, (G,) spread and layer index; (L,) each outline's radius."""

    centres: np.ndarray
    gsx: np.ndarray
    gsy: np.ndarray
    spread: np.ndarray
    layer_of: np.ndarray
    radius: np.ndarray


@lru_cache(maxsize=16)
def _stack(footprints: tuple, spacing: float) -> _Stack:
    """The outlines' groups stacked (cached with the outlines)."""
    ols = _outlines(footprints, spacing)
    groups = np.concatenate([ol.groups for ol in ols]) if ols else np.zeros((0, GROUP, 2))
    out = _Stack(
        np.concatenate([ol.centres for ol in ols]) if ols else np.zeros((0, 2)),
        np.ascontiguousarray(groups[..., 0]),
        np.ascontiguousarray(groups[..., 1]),
        np.concatenate([ol.spread for ol in ols]) if ols else np.zeros(0),
        np.concatenate([np.full(len(ol.centres), li, np.intp) for li, ol in enumerate(ols)])
        if ols
        else np.zeros(0, np.intp),
        np.array([ol.radius for ol in ols], dtype=np.float64),
    )
    for f in dataclasses.fields(out):
        getattr(out, f.name).setflags(write=False)
    return out


class _Field:
    """Every layer at once over one set of trajectories: rows 0..n-1 are stopping
    trajectories (checked between their poses too), rows n..2n-1 their look aheads.

    The layers' distance grids are stacked (one flat array, each layer's grid at its
    offset, built over the region its outline sweeps), so that one kernel checks every
    layer's outline groups: far points through the grids (eq P6); near points exactly
    (eq P11)."""

    def __init__(
        self,
        layers: Sequence[tuple[_Outline, _Points]],
        stack: _Stack,
        traj: Trajectories,
        n: int,
        p: PredictParams,
    ) -> None:
        self.traj, self.n, self.p, self.stack = traj, n, p, stack
        self.names = [ol.name for ol, _ in layers]
        self.x, self.y, yaw = (np.ascontiguousarray(a) for a in (traj.x, traj.y, traj.yaw))
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)
        # the footprint's steps between poses (eq P7); the reach beyond every sample
        # from which a point cannot decide anything (only the stops are checked between
        # their poses); the box the group centres sweep
        self.delta, self.reach, box = kernels.field_setup(
            self.x,
            self.y,
            self.cos,
            self.sin,
            np.ascontiguousarray(traj.path),
            np.ascontiguousarray(traj.turn),
            stack.radius,
            n,
            stack.centres,
            stack.layer_of,
            float(p.margin),
            float(p.loss),
            float(p.cell),
        )
        self.near = [(li, pts) for li, (_, pts) in enumerate(layers) if len(pts.near)]
        self.outlines = [ol for ol, _ in layers]
        nl = len(layers)
        self.grid_kx, self.grid_ky = np.zeros(nl, np.intp), np.zeros(nl, np.intp)
        self.grid_nx, self.grid_off = np.zeros(nl, np.intp), np.full(nl, -1, np.intp)
        self.dist = np.zeros(0, np.float32)
        # the region each layer's grid must cover: the box its group centres sweep, padded
        # by the reach and a group's spread, on cells aligned to f1 now (so that any set
        # of trajectories reads the same distances); None: nothing far on that layer
        c = p.cell
        self.bounds: list[tuple[float, float, float, float] | None] = []
        for li, (ol, pts) in enumerate(layers):
            if not len(pts.far):
                self.bounds.append(None)  # nothing far: this layer's grid clearance is +inf
                continue
            pad = float(ol.spread.max()) + float(self.reach[li]) + 2.0 * c
            self.bounds.append(
                (
                    math.floor((box[li, 0] - pad) / c) * c,
                    math.floor((box[li, 1] - pad) / c) * c,
                    math.ceil((box[li, 2] + pad) / c) * c,
                    math.ceil((box[li, 3] + pad) / c) * c,
                )
            )

    def use_grids(self, grids: Sequence[_Grid | None]) -> None:
        """Read each layer's far points through `grids` (one per layer, each covering the
        layer's `bounds`; None: no point in them)."""
        dists = []
        offset = 0
        for li, grid in enumerate(grids):
            if grid is None:
                continue
            dists.append(grid.dist)
            self.grid_kx[li], self.grid_ky[li], self.grid_nx[li] = grid.kx, grid.ky, grid.nx
            self.grid_off[li] = offset
            offset += len(grid.dist)
        self.dist = np.concatenate(dists) if dists else np.zeros(0, np.float32)

    def clearance(self, rows: np.ndarray, give_up: float = -math.inf) -> np.ndarray:
        """Eq P6 per row, pose and layer: (len(rows), P, L), +inf beyond reach (and past
        the first pose below `give_up`, last to first, when it is finite)."""
        st, p = self.stack, self.p
        return kernels.grid_clearance(
            np.ascontiguousarray(rows, dtype=np.intp),
            self.x,
            self.y,
            self.cos,
            self.sin,
            st.centres,
            st.gsx,
            st.gsy,
            st.spread,
            st.layer_of,
            self.grid_kx,
            self.grid_ky,
            self.grid_nx,
            self.grid_off,
            self.reach,
            self.dist,
            float(1.0 / p.cell),
            float(p.cell * _SQRT2),
            float(p.loss),
            float(give_up),
        )

    def judge(
        self, rows: np.ndarray, ahead: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """For target rows: admissible (eqs P8, P11), its stopping trajectory's clearance,
        not blocked ahead (eq P10; all False when `ahead` is off), and the first layer
        that refused row 0 (-1: none). Near points are checked exactly on the stops; the
        look ahead, which guards progress and not contact, sees them on no grid."""
        p = self.p
        rows = np.ascontiguousarray(rows, dtype=np.intp)
        c = self.clearance(np.concatenate([rows, rows + self.n]) if ahead else rows)
        stop_clear, ahead_clear = kernels.stop_clearance(c, self.delta, rows)  # eq P7
        stop_ok = stop_clear >= p.margin  # eq P8, per layer
        for li, pts in self.near:  # eq P11
            e = self._near_distances(rows, pts.near, self.outlines[li])  # (n, P, K)
            need = np.minimum(pts.near_now, p.margin) - NEAR_EPS
            kept = (e[:, 1:, :] >= need).all(axis=(1, 2))
            step = self.delta[rows][..., li][..., None]
            apart = (e[:, :-1, :] + e[:, 1:, :] > step).all(axis=(1, 2))
            stop_ok[:, li] &= kept & apart
            stop_clear[:, li] = np.minimum(stop_clear[:, li], e[:, 1:, :].min(axis=(1, 2)))
        ok = stop_ok.all(axis=1)
        first = int(np.argmin(stop_ok[0])) if rows[0] == 0 and not ok[0] else -1
        if ahead:
            leads = ok & (ahead_clear >= p.margin).all(axis=1)  # eq P10: poses alone
        else:
            leads = np.zeros(len(rows), dtype=bool)
        return ok, stop_clear.min(axis=1), leads, first

    def clear_at(self, rows: np.ndarray) -> np.ndarray:
        """Whether these trajectories (look aheads: rows >= n) keep the margin at their
        poses from every layer (eqs P10, P10b)."""
        rows = np.ascontiguousarray(rows, dtype=np.intp)
        c = self.clearance(rows, give_up=self.p.margin)
        return (c >= self.p.margin).all(axis=(1, 2))

    def _near_distances(self, rows: np.ndarray, near: np.ndarray, ol: _Outline) -> np.ndarray:
        """Exact distance (len(rows), P, K) from the footprint at every pose to each near
        point."""
        cos, sin = self.cos[rows][..., None], self.sin[rows][..., None]
        dx = near[:, 0] - self.traj.x[rows][..., None]
        dy = near[:, 1] - self.traj.y[rows][..., None]
        body = np.stack([cos * dx + sin * dy, cos * dy - sin * dx], axis=-1)
        return footprint_distance(body, ol)


def _field(
    targets: np.ndarray,
    start: tuple[float, float],
    layers: Sequence[tuple[_Outline, _Points]],
    stack: _Stack,
    drive: DriveProfile,
    p: PredictParams,
    bends: np.ndarray | None = None,
) -> _Field:
    """The stopping trajectories and the look aheads of `targets`: for the demand alone
    in one integration, for the search's many on a coarser step for the look aheads
    (they guard progress, not contact), with their S-bends (eq P10b) as a third block
    when `p.s_bend`, and after it the S-bends of `bends` (more commands, on the same
    distance grids)."""
    n = len(targets)
    hold = _look_hold(targets, drive, p)
    if n == 1:
        both = np.concatenate([targets, targets])
        holds = np.array([p.reaction_time, float(hold[0])])
        traj = stopping_trajectories(start, both, drive, p, hold=holds)
        return _Field(layers, stack, traj, n, p)
    coarse = dataclasses.replace(p, poses=p.search_poses)  # eq P7's gaps keep it safe
    stop = stopping_trajectories(start, targets, drive, coarse)
    ahead = stopping_trajectories(start, targets, drive, coarse, hold=hold, dt=p.look_dt)
    blocks = [stop, ahead]
    if p.s_bend:
        more = targets if bends is None else np.concatenate([targets, bends])
        blocks.append(s_bends(more, drive, p, p.search_poses))
    return _Field(layers, stack, Trajectories.concat(*blocks), n, p)


def _give_grids(
    fields: Sequence[_Field], layers: Sequence[tuple[_Outline, _Points]], p: PredictParams
) -> None:
    """Eq P5 once for fields over the same points: per layer, the grid made for the last
    field serves every field whose bounds lie inside its own (the demand's inside the
    search's, as a rule), another field gets its own. On cells aligned to f1 now, a grid
    reads the same distance at a cell whichever region it covers, once the region holds
    every point within the reach (its pad)."""
    per_field: list[list[_Grid | None]] = [[None] * len(layers) for _ in fields]
    for li, (_, pts) in enumerate(layers):
        made: list[tuple[tuple[float, float, float, float], _Grid | None]] = []
        for fi in reversed(range(len(fields))):
            b = fields[fi].bounds[li]
            if b is None:
                continue
            cover = [
                g
                for o, g in made
                if o[0] <= b[0] and o[1] <= b[1] and o[2] >= b[2] and o[3] >= b[3]
            ]
            if cover:
                per_field[fi][li] = cover[0]
                continue
            grid = distance_grid(pts.far, b, p.cell)
            made.append((b, grid))
            per_field[fi][li] = grid
    for field, grids in zip(fields, per_field, strict=True):
        field.use_grids(grids)


def _cost(
    wheels: np.ndarray, demand: tuple[float, float], drive: DriveProfile, turn_weight: float
) -> np.ndarray:
    """Eq P9: distance to the demand in (v, w), w weighted to keep the driver's direction."""
    vl, vr = wheels[:, 0], wheels[:, 1]
    v, w = 0.5 * (vl + vr), (vr - vl) / drive.track
    vd, wd = 0.5 * (demand[0] + demand[1]), (demand[1] - demand[0]) / drive.track
    return ((v - vd) / drive.max_speed) ** 2 + turn_weight * ((w - wd) / drive.max_turn) ** 2


def _scales(n: int, demand: tuple[float, float]) -> np.ndarray:
    """Every pair of wheel scales on the grid 0, 1/n, ..., 1, without (1, 1) and without
    pairs that give the same command (a wheel whose demand is zero has no scale)."""
    return _scale_grid(n, demand[0] == 0.0, demand[1] == 0.0)


def _straight(demand: tuple[float, float]) -> np.ndarray:
    """The demand without its turn, at its slower wheel's speed (0 or 1 rows of scales): a
    driver turning toward a block keeps going straight past it (eq P9's grid misses it)."""
    left, right = demand
    if left * right <= 0.0 or left == right:
        return np.zeros((0, 2))
    m = min(abs(left), abs(right))
    return np.array([[m / abs(left), m / abs(right)]])


@lru_cache(maxsize=16)
def _scale_grid(n: int, left_zero: bool, right_zero: bool) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)
    pairs = np.stack(np.meshgrid(s, s, indexing="ij"), axis=-1).reshape(-1, 2)
    for i, zero in enumerate((left_zero, right_zero)):
        if zero:
            pairs[:, i] = 1.0
    pairs = np.unique(pairs, axis=0)
    out = pairs[~np.all(pairs == 1.0, axis=1)]
    out.setflags(write=False)
    return out


def _look_hold(targets: np.ndarray, drive: DriveProfile, p: PredictParams) -> np.ndarray:
    """Eq P10: how long each command is held to look ahead: until f1 has gone
    `look_ahead` metres or turned `look_turn` radians, whichever comes first, so that
    slowing down alone never clears a block (the path is the same at any speed). Row 0,
    the demand, holds at most `look_time`; the search's candidates, which keep at least
    KEEP_MOVING of its motion, that over KEEP_MOVING, so that they cover its path too."""
    v = np.abs(0.5 * (targets[:, 0] + targets[:, 1]))
    w = np.abs(targets[:, 1] - targets[:, 0]) / drive.track
    with np.errstate(divide="ignore", over="ignore"):
        hold = np.minimum(p.look_ahead / v, p.look_turn / w)
    cap = np.full(len(targets), max(p.look_time, p.reaction_time) / KEEP_MOVING)
    cap[0] = max(p.look_time, p.reaction_time)
    return np.clip(hold, p.reaction_time, cap)


def s_bends(targets: np.ndarray, drive: DriveProfile, p: PredictParams, poses: int) -> Trajectories:
    """Eq P10b: each command's S-bend look ahead, in the body frame of now. The command
    (v, w) is held until f1 has gone `look_ahead`/2 or turned `look_turn`, its mirror
    (v, -w) as long (back to the heading of now, shifted sideways), then (v, 0) for the
    rest of `look_ahead` metres, then a straight stop (v^2 / 2 decel, and v over the
    motor lag). The path is `look_ahead` long whatever the turn, so that a pivot's S
    leads nowhere (it has no path: it is never a way round). Kinematic: the ramps to
    and between the commands are left out (the look ahead guards progress, not
    contact; the command's own stop is checked with its dynamics). The poses are
    evenly spread in how far the footprint moves."""
    t = np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 2)
    at = kernels.s_bend_poses(
        t,
        float(drive.track),
        float(p.look_ahead),
        float(p.look_turn),
        float(drive.decel),
        float(drive.motor_lag),
        _spread(poses),
        REF_RADIUS,
    )
    return Trajectories(*at)


def footprint_distance(points: np.ndarray, outline: _Outline) -> np.ndarray:
    """Distance from each point (..., 2) to the footprint, 0 inside it: per convex piece
    the largest of its half-planes' signed distances (the distance itself where an edge
    is nearest, less near a corner: never more than the Euclidean distance), the least
    over the pieces."""
    pl = outline.planes
    signed = points[..., 0, None] * pl[:, 0] + points[..., 1, None] * pl[:, 1] - pl[:, 2]
    per_piece = np.maximum.reduceat(signed, outline.pieces, axis=-1)
    return np.maximum(per_piece.min(axis=-1), 0.0)


def predict(
    demand: WheelDemand,
    start: WheelDemand,
    obstacles: Mapping[str, np.ndarray],
    chair: ChairProfile,
    params: PredictParams | None = None,
) -> Prediction:
    """The command for the motors: `demand` unchanged when it is admissible and leads
    into no block, else the closest admissible scaling of its two wheel demands (eqs
    P8-P11).

    `start` is the wheels' measured speed now (m/s). `obstacles` maps a layer name to
    (K, 2) points in the body frame (m); layers without points are free; NaN or inf
    points are ignored.
    """
    p = params or PredictParams()
    drive = chair.drive
    d = (float(demand.left), float(demand.right))
    if not all(math.isfinite(v) for v in (*d, start.left, start.right)):
        raise ConfigError("predict: demand and start must be finite")
    s0 = (float(start.left), float(start.right))
    scales = np.concatenate([[[1.0, 1.0]], _scales(p.scales, d), _straight(d)])  # row 0: the demand
    targets = scales * np.array([d])
    # every trajectory stays within this of f1: the points are pruned to it once
    key = tuple((lp.name, lp.footprint) for lp in chair.layers if lp.footprint)
    ols, stack = _outlines(key, p.spacing), _stack(key, p.spacing)
    reach_all = _reach(targets, s0, drive, p) + max((ol.radius for ol in ols), default=0.0)
    near_by = p.margin + 2.0 * p.loss + 0.01  # closer than the grid can tell from the margin
    layers = []
    for ol in ols:
        pts = obstacles.get(ol.name)
        layers.append(
            (ol, _split(np.zeros((0, 2)) if pts is None else pts, ol, near_by, reach_all))
        )

    rows = list(range(1, len(targets)))
    cost = dict(zip(rows, _cost(targets[1:], d, drive, p.turn_weight).tolist(), strict=True))
    order = sorted(rows, key=cost.__getitem__)
    motion = np.abs(targets.sum(axis=1)) * 0.5 + np.abs(targets[:, 1] - targets[:, 0]) * (
        REF_RADIUS / drive.track
    )
    # a way round keeps moving, and takes another path: equal scales keep the demand's
    moving = {
        r
        for r in rows
        if motion[r] >= KEEP_MOVING * motion[0]
        and motion[r] > 0.0
        and scales[r, 0] != scales[r, 1]
        and d[0] != 0.0
        and d[1] != 0.0
    }
    ways = [r for r in order if r in moving][:WAYS_ROUND]
    # the dearer moving commands, whose S-bends the ways round's field carries too
    rest = [r for r in order if r in moving and r not in ways] if p.s_bend else []
    stages: list[tuple[_Field, dict[int, int]]] = []

    stage = _field(targets[:1], s0, layers, stack, drive, p)  # the demand alone first
    if ways:  # and the ways round's, so that one set of grids serves both
        sub = [0, *ways]
        extra = targets[rest] if rest else None
        search = _field(targets[sub], s0, layers, stack, drive, p, extra)
        stages.append((search, {r: i for i, r in enumerate(sub)}))
        _give_grids([stage, search], layers, p)
    else:
        _give_grids([stage], layers, p)
    ok, clear, open_ahead, first = stage.judge(np.array([0]))
    demand_ok, demand_clear = bool(ok[0]), float(clear[0])
    layer = layers[first][0].name if first >= 0 else ""
    if demand_ok and open_ahead[0]:
        return Prediction(WheelDemand(*d), (1.0, 1.0), True, demand_clear, "", False, 1)
    # The search (eq P9), cheapest first, in batches: the first command that is
    # admissible, keeps moving and leads round the block, with its ties (deflecting left
    # or right) and the one with the most room among them. The other rows' trajectories
    # are made only when the ways round lead nowhere.
    if not rows:  # the demand is a stop (both wheels zero): nothing slows it further
        return Prediction(WheelDemand(*d), (1.0, 1.0), False, demand_clear, layer, True, 1)
    seen: dict[int, tuple[bool, float, bool]] = {}
    # how far each look ahead that leads round gets in the demand's direction (m)
    gone: dict[int, float] = {}
    forward = -1.0 if d[0] + d[1] < 0.0 else 1.0

    def stage_for(todo: list[int]) -> tuple[_Field, dict[int, int]]:
        """A field that has every row of `todo`: the ways round's (and the demand's) first,
        every row's when one is not a way round."""
        found = [(st, loc) for st, loc in stages if all(r in loc for r in todo)]
        if found:
            return found[0]
        first = all(r in ways for r in todo)
        sub = [0, *(ways if first else rows)]
        extra = targets[rest] if first and rest else None
        field = _field(targets[sub], s0, layers, stack, drive, p, extra)
        _give_grids([field], layers, p)
        stages.append((field, {r: i for i, r in enumerate(sub)}))
        return stages[-1]

    def judge(batch: list[int], ahead: bool = True) -> None:
        todo = [r for r in batch if r not in seen]
        if not todo:
            return
        stage, local = stage_for(todo)
        at = np.array([local[r] for r in todo])
        okb, clb, aheadb, _ = stage.judge(at, ahead)
        for r, o, c, a in zip(todo, okb.tolist(), clb.tolist(), aheadb.tolist(), strict=True):
            seen[r] = (o, c, a)
        if ahead:
            end_x = (forward * stage.traj.x[at + stage.n, -1]).tolist()
            gone.update(zip(todo, end_x, strict=True))

    bent: dict[int, bool] = {}

    def bend(batch: list[int]) -> None:
        """Eq P10b for the admissible ways round whose held look ahead is blocked."""
        todo = [r for r in batch if r in moving and seen[r][0] and not seen[r][2]]
        todo = [r for r in todo if r not in bent]
        if todo and p.s_bend:
            stage, local = stage_for(todo)
            at = np.array([local[r] for r in todo])
            leads = stage.clear_at(at + 2 * stage.n).tolist()
            bent.update(zip(todo, leads, strict=True))
            end_x = stage.traj.x[at + 2 * stage.n, -1].tolist()
            gone.update((r, forward * x) for r, x, a in zip(todo, end_x, leads, strict=True) if a)

    def leads_round(r: int) -> bool:
        return r in moving and seen[r][0] and (seen[r][2] or bent.get(r, False))

    def pick(good: list[int]) -> int:
        """The cheapest; of its ties (a block dead ahead: left or right), the one that
        gets furthest the demand's way, then the one with the most room."""
        cheapest = min(cost[r] for r in good)
        ties = [r for r in good if cost[r] <= cheapest + 1e-9]
        return max(ties, key=lambda r: (gone[r], seen[r][1], -r))

    best = -1
    for k in range(0, len(ways), BATCH):
        batch = ways[k : k + BATCH]
        judge(batch)
        bend(batch)
        good = [r for r in batch if leads_round(r)]
        if good:
            cheapest = min(cost[r] for r in good)
            ties = [r for r in ways[k + BATCH :] if cost[r] <= cheapest + 1e-9]
            judge(ties)
            bend(ties)
            good += [r for r in ties if leads_round(r)]
            best = pick(good)
            break
    if best < 0:
        # the dearer moving commands, by their S-bends alone: a held arc this far from
        # the demand "leads round" by turning away before it meets anything
        # (their S-bends first: a wall ahead blocks them all, and then no stop of
        # theirs is worth judging)
        if rest:
            stage, _ = stage_for(ways)
            at = 3 * stage.n + np.arange(len(rest))
            clear = stage.clear_at(at).tolist()
            ends = stage.traj.x[at, -1].tolist()
            gone.update((r, forward * x) for r, x, c in zip(rest, ends, clear, strict=True) if c)
            rest = [r for r, c in zip(rest, clear, strict=True) if c]
            bent.update((r, True) for r in rest)
            judge(rest, ahead=False)
        good = [r for r in rest if seen[r][0] and bent.get(r, False)]
        if good:
            best = pick(good)
    judged = 1 + len(seen) + len(bent)
    if best < 0 and demand_ok:  # nothing leads round (a wall): brake late, not early
        return Prediction(WheelDemand(*d), (1.0, 1.0), True, demand_clear, "", True, judged)
    if best < 0:
        judge(order, ahead=False)
        judged = 1 + len(seen) + len(bent)
        ok_rows = [r for r in order if seen[r][0]]
        # the cheapest admissible; if nothing is, the command with the most room
        best = ok_rows[0] if ok_rows else max(order, key=lambda r: (seen[r][1], -cost[r]))
    sl, sr = (float(v) for v in scales[best])
    wheels = WheelDemand(left=d[0] * sl + 0.0, right=d[1] * sr + 0.0)
    return Prediction(wheels, (sl, sr), False, seen[best][1], layer, True, judged)


def warm_up(chair: ChairProfile, params: PredictParams | None = None) -> Prediction:
    """One step that runs every kernel (a wall across the path ahead on every layer, a
    point beside the footprint), so that a service compiles them, or loads them from
    numba's cache, before its loop and not on its first message."""
    ols = outlines(chair, (params or PredictParams()).spacing)
    y = np.linspace(-1.5, 1.5, 61)
    wall = np.stack([np.full_like(y, 0.9), y], axis=1)
    obstacles = {ol.name: wall for ol in ols}
    if ols:
        side = ols[0].samples[np.argmax(ols[0].samples[:, 1])] + (0.0, 0.03)
        obstacles[ols[0].name] = np.concatenate([wall, side[None, :]])
    demand = WheelDemand(0.5, 0.6)
    return predict(demand, demand, obstacles, chair, params)


def _reach(
    targets: np.ndarray, start: tuple[float, float], drive: DriveProfile, p: PredictParams
) -> float:
    """A bound on how far f1 can get along any of the step's trajectories, plus what
    the clearance checks look beyond the footprint (margin, loss, a step, near)."""
    top = max(float(np.abs(targets).max(initial=0.0)), abs(start[0]), abs(start[1]))
    hold = max(p.look_time, p.reaction_time)
    # the look ahead's hold covers look_ahead metres at the target's speed; slowing to it
    # from a faster start adds at most top^2 / decel; then the stop after either hold
    held = min(top * hold, p.look_ahead + top * top / drive.decel)
    travel = held + top * (p.reaction_time + drive.motor_lag * 4) + top * top / (2.0 * drive.decel)
    return travel + p.margin + 2.0 * p.loss + 0.2


def points_from_ranges(ranges: np.ndarray, bearings: np.ndarray) -> np.ndarray:
    """Obstacle points (K, 2) in the body frame from per-bin nearest ranges: the bin's
    centre bearing at its range; +inf (free) and NaN (unseen) give no point."""
    r = np.asarray(ranges, dtype=np.float64)
    t = np.asarray(bearings, dtype=np.float64)
    ok = np.isfinite(r)
    return np.stack([r[ok] * np.cos(t[ok]), r[ok] * np.sin(t[ok])], axis=1)


__all__ = [
    "PredictParams",
    "Prediction",
    "Trajectories",
    "distance_grid",
    "footprint_distance",
    "outlines",
    "points_from_ranges",
    "predict",
    "s_bends",
    "stopping_trajectories",
    "warm_up",
]
