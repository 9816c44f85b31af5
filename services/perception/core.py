"""Perception core: depth frames and a LIDAR scan to the nearest obstacle per layer and bin.

The paper (section on 3D collision avoidance) takes every depth point's position, sorts
it into a height layer by its z, and keeps the nearest obstacle per layer; the legs layer
is fused with a LIDAR slice. This module does that around f1 in polar bins over 360 deg,
so that the arbiter decides from `LayeredRanges` alone (`perception/layers`; what every
field means is in shared/msg/LayerRanges.msg and docs/perception.md).

Each sensor is a source (`DepthSource` per camera, `ScanSource` for the LIDAR) that
turns its latest frame into body-frame points, drops the returns on the chair itself
(shared/body.py), and says what it saw: per layer and bin the nearest obstacle, and the
range over which its rays crossed the layer's band (`seen_from`, `seen_to`), each ray
only as far as it went before its return. The fusion is a loop over the sources. The
per-frame loops over pixels, beams and rays are compiled (services/perception/kernels.py);
what is fixed per sensor geometry is built here, once, with numpy.
Two kinds of empty are kept apart: `+inf` = nothing seen, and the band was seen from the
chair's own outline outwards; `NaN` = nothing seen, and the band next to the chair was
not (nothing looked there, or only from further out). Pure: no I/O, no clock, no bus.

Frames: body frame f1 (x forward, y left, z up). A mount's rpy follows ROS (roll about
x, then pitch about y, then yaw about z, fixed axes; positive pitch tilts +x down). The
camera's optical frame is z forward, x right, y down (REP 103), and a depth pixel holds
the optical z of its point (REP 118), so point = depth * (ray with optical z = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.perception import kernels
from services.perception.wholeview import CELL, STRIDE, WholeView
from shared.body import chair_solids, contains, seen_by
from shared.config import ChairProfile, DepthCameraProfile, LayerProfile, Mount
from shared.geometry import LINK_FROM_OPTICAL, mount_rotation
from shared.scenario import Obstacle
from shared.types import LayeredRanges, LayerRanges
from shared.visibility import Solids

SCAN_LAYER = "scan"
SCAN_HALF_BAND = 0.05  # m either side of the LIDAR's height: the 2D method's slice
SELF_MARGIN = 0.02  # m: a return this close to one of the chair's solids is the chair
SELF_NOISE_SIGMAS = 4.0  # and along a LIDAR beam that meets the chair, this many noise sd more
NEAR_GAP = 0.05  # m: +inf needs the band seen from no further than this beyond the chair
VIS_COLUMNS = 80  # visibility rays across a depth image (0.7 deg apart at 57 deg), edges included
VIS_ROWS = 60  # and down it (0.7 deg apart at 43 deg)
PAIR_BUDGET = 16000  # (ray, band, bin) crossings per camera; sparser rays past it
OUTLINE_SAMPLES = 8  # bearings per bin sampled for the chair's outline
_NONE = np.zeros(0, np.float32)  # what a part without floor_drop or drop_range passes on


@dataclass(frozen=True)
class CameraModel:
    """Pinhole depth camera and its mount; caches its per-pixel rays per downsample step."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    range_min: float  # m, on the optical z the pixel holds
    range_max: float
    mount: Mount
    _rays: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict, init=False, repr=False, compare=False, hash=False
    )

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CameraModel.{name}: must be a finite number > 0, got {v}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CameraModel: size must be positive, got {self.width}x{self.height}")
        # the principal point inside the image: a NaN or a far-off one would send every
        # ray elsewhere (a NaN once crashed the binning, a far one blinds the field)
        for name, side in (("cx", self.width), ("cy", self.height)):
            v = getattr(self, name)
            if not (math.isfinite(v) and -0.5 <= v <= side - 0.5):
                raise ValueError(
                    f"CameraModel.{name}: {v} is outside the {self.width}x{self.height} image"
                )
        if not (math.isfinite(self.range_min) and 0 <= self.range_min < self.range_max):
            raise ValueError(
                f"CameraModel: range [{self.range_min}, {self.range_max}] needs 0 <= min < max"
            )

    @classmethod
    def from_profile(cls, p: DepthCameraProfile) -> CameraModel:
        return cls(p.width, p.height, p.fx, p.fy, p.cx, p.cy, p.range_min, p.range_max, p.mount)

    @classmethod
    def from_k(
        cls,
        width: int,
        height: int,
        k: Sequence[float],
        range_min: float,
        range_max: float,
        mount: Mount,
    ) -> CameraModel:
        """From `sensor_msgs/CameraInfo.k` (row-major [fx 0 cx; 0 fy cy; 0 0 1])."""
        kk = [float(v) for v in k]
        if len(kk) != 9:
            raise ValueError(f"CameraInfo.k: expected 9 numbers, got {len(kk)}")
        return cls(int(width), int(height), kk[0], kk[4], kk[2], kk[5], range_min, range_max, mount)

    def rays(self, downsample: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Body-frame ray (dx, dy, dz) of every kept pixel, scaled to optical z = 1.

        Flattened row-major over the pixels `[::downsample, ::downsample]`; computed once
        per camera model and step, since the rays only change with the intrinsics.
        """
        cached = self._rays.get(downsample)
        if cached is not None:
            return cached
        u = (np.arange(0, self.width, downsample, dtype=np.float64) - self.cx) / self.fx
        v = (np.arange(0, self.height, downsample, dtype=np.float64) - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        optical = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
        body = mount_rotation(self.mount) @ LINK_FROM_OPTICAL @ optical
        out = tuple(np.ascontiguousarray(body[i], dtype=np.float32) for i in range(3))
        self._rays[downsample] = out  # type: ignore[assignment]
        return out  # type: ignore[return-value]


@dataclass(frozen=True)
class ScanInput:
    """A planar LIDAR scan as `sensor_msgs/LaserScan` gives it, with the sensor's mount."""

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    mount: Mount


def _to_millimetres(depth: np.ndarray) -> np.ndarray:
    """32FC1 metres to 16UC1 millimetres, invalid (NaN, inf, <= 0) as 0, as drivers do."""
    mm = depth.astype(np.float32, copy=False) * np.float32(1000.0)
    mm = np.nan_to_num(mm, nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(mm, 0.0, 65535.0, out=mm)
    return np.rint(mm).astype(np.uint16)


def _depth_grid(
    depth: np.ndarray, cam: CameraModel, despeckle: int, downsample: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every kept pixel as body-frame x, y, z (float32), whether its depth is valid, and
    the depth (m, optical z) itself.

    Invalid pixels stay in the arrays (at the camera) so that the hot path never has to
    compress them out; callers mask them. One pass over the kept pixels (`kernels`).
    """
    x, y, z, d, valid = kernels.depth_points(*_grid_args(depth, cam, despeckle, downsample))
    return x, y, z, valid, d


def _grid_args(depth: np.ndarray, cam: CameraModel, despeckle: int, downsample: int) -> tuple:
    """`kernels.depth_points`' arguments for a frame: its 16UC1 millimetres (checked,
    despeckled), the step, the valid range in mm, the rays and the camera's position."""
    if depth.ndim != 2 or depth.shape != (cam.height, cam.width):
        raise ValueError(
            f"depth image: shape {depth.shape} does not match the camera model"
            f" {cam.height}x{cam.width}"
        )
    if depth.dtype not in (np.uint16, np.float32, np.float64):
        raise ValueError(
            f"depth image: expected uint16 (16UC1) or float32 (32FC1), got {depth.dtype}"
        )
    n = max(1, int(downsample))
    step = n  # the kernel keeps every step-th pixel of mm
    if despeckle in (3, 5):
        mm = depth if depth.dtype == np.uint16 else _to_millimetres(depth)
        # A median never invents a depth between foreground and background.
        mm = cv2.medianBlur(np.ascontiguousarray(mm), despeckle)
    elif depth.dtype == np.uint16:
        mm = np.ascontiguousarray(depth)
    else:
        mm, step = _to_millimetres(np.ascontiguousarray(depth[::n, ::n])), 1
    lo = max(1, math.ceil(cam.range_min * 1000.0 - 1e-6))
    hi = math.floor(cam.range_max * 1000.0 + 1e-6)
    dx, dy, dz = cam.rays(n)
    tx, ty, tz = (np.float32(c) for c in cam.mount.xyz)
    return mm, step, lo, hi, dx, dy, dz, tx, ty, tz


BEARING_SLACK = 1e-5  # rad: 40 float32 ulps at pi, far past any arctan2's error


def _bearings(
    x: np.ndarray, y: np.ndarray, valid: np.ndarray, pi: np.float32, scale: np.float32, bins: int
) -> np.ndarray:
    """The valid points' bearings, each in the bin numpy's arctan2 puts it in, as the bins
    always were (kernels); 0 at the others, which the kernels never read. numpy's float32
    arctan2 (libm's atan2f here, some 20 ns a point) only near a bin's edge."""
    out, ask = kernels.bearings(x, y, valid, pi, scale, bins, BEARING_SLACK)
    if ask.size:
        out[ask] = np.arctan2(y[ask], x[ask])
    return out


def depth_to_points(
    depth: np.ndarray, cam: CameraModel, despeckle: int = 3, downsample: int = 1
) -> np.ndarray:
    """Body-frame points (N, 3) float32 of the valid pixels of a 16UC1 or 32FC1 depth image.

    0, NaN, inf and depths outside [range_min, range_max] are invalid and dropped;
    `despeckle` 3 or 5 is the median aperture (0 or 1 = off), applied before keeping
    every `downsample`-th pixel in each direction.
    """
    x, y, z, valid, _ = _depth_grid(depth, cam, despeckle, downsample)
    return np.stack([x[valid], y[valid], z[valid]], axis=1)


def scan_to_points(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    mount: Mount,
) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame beam end points (M, 3) float32 and which of them are free (M,) bool.

    A beam with range >= range_max or +inf saw nothing out to range_max: its end point
    is put at range_max and flagged free. NaN, -inf, 0 and ranges below range_min are
    no observation and dropped. Angles are ccw from the sensor's +x (LaserScan).
    """
    r = np.asarray(ranges, dtype=np.float32).ravel()
    angle = (angle_min + np.arange(r.size) * angle_increment).astype(np.float32)
    free = r >= range_max  # +inf included, NaN not
    hit = (r > 0.0) & (r >= range_min) & (r < range_max)
    idx = np.flatnonzero(free | hit)
    rr = np.where(free[idx], np.float32(range_max), r[idx])
    a = angle[idx]
    sensor = np.stack([rr * np.cos(a), rr * np.sin(a), np.zeros_like(rr)])
    body = mount_rotation(mount).astype(np.float32) @ sensor
    body += np.asarray(mount.xyz, dtype=np.float32)[:, None]
    return np.ascontiguousarray(body.T), free[idx]


def _layer_ranges(
    name: str,
    z_min: float,
    z_max: float,
    ranges: np.ndarray,
    floor_drop: np.ndarray | None,
    seen_from: np.ndarray,
    seen_to: np.ndarray,
    drop_range: np.ndarray | None,
    seen_whole: np.ndarray | None,
    floor_level: np.ndarray | None,
    source_ns: int,
    returns: np.ndarray | None,
) -> LayerRanges:
    """A LayerRanges of `fuse`'s (remembered, remembered_drop None), its fields set as
    one dict: the frozen dataclass's __init__ sets them one object.__setattr__ at a
    time, 3 us a row and five rows a fuse; this is a quarter of that. The same object
    (tests/test_perception.py checks it against the constructor: LayerRanges has no
    __post_init__ to skip)."""
    lr = object.__new__(LayerRanges)
    object.__setattr__(
        lr,
        "__dict__",
        {
            "name": name,
            "z_min": z_min,
            "z_max": z_max,
            "ranges": ranges,
            "floor_drop": floor_drop,
            "seen_from": seen_from,
            "seen_to": seen_to,
            "drop_range": drop_range,
            "remembered": None,
            "remembered_drop": None,
            "seen_whole": seen_whole,
            "floor_level": floor_level,
            "source_ns": source_ns,
            "returns": returns,
        },
    )
    return lr


class _Footprint:
    """One polygon of the chair, grown by a margin: points inside or near it are the chair
    (inside by its crossing number, or within `margin` of its outline: `kernels`)."""

    def __init__(self, poly: Sequence[tuple[float, float]], margin: float) -> None:
        self.margin = float(margin)
        pts = [(float(px), float(py)) for px, py in poly]
        edges = []
        for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
            dx, dy = x2 - x1, y2 - y1
            slope = dx / dy if dy != 0.0 else 0.0
            inv_len2 = 1.0 / (dx * dx + dy * dy) if (dx or dy) else 0.0
            edges.append((x1, y1, x2, y2, slope, inv_len2))
        # its edges as float32 columns (x1, y1, x2, y2, dx/dy, 1/|e|^2), (6, E)
        self.edges = np.array(edges, dtype=np.float32).T.copy()
        self.radius = max(math.hypot(px, py) for px, py in pts) + self.margin
        xs, ys = [q[0] for q in pts], [q[1] for q in pts]
        m = self.margin
        self.box = (min(xs) - m, max(xs) + m, min(ys) - m, max(ys) + m)


class SelfFilter:
    """The chair's solids grown by a margin in 3D: a return inside one of them is the chair.

    The margin holds in z too, so a return on the top of the footrests that noise puts a
    millimetre into the band above is still the chair's.
    """

    def __init__(self, solids: Sequence[Obstacle], margin: float = SELF_MARGIN) -> None:
        self.margin = float(margin)
        radius = 0.0
        # for the kernels, per solid: float32 (z0, z1, box x0 x1 y0 y1 | cx cy r^2 -) and
        # (kind 0 polygon 1 circle, its edges' span in `edges`); the edges (6, E) float32
        table_f, table_i, edges, at = [], [], [], 0
        for s in solids:
            z0, z1 = s.z_min - margin, s.z_max + margin
            if s.kind == "circle":
                cx, cy = s.center
                rr = s.radius + margin
                radius = max(radius, math.hypot(cx, cy) + s.radius + margin)
                table_f.append((z0, z1, cx, cy, rr * rr, 0.0))
                table_i.append((1, 0, 0))
            else:
                fp = _Footprint(s.polygon, margin)
                radius = max(radius, fp.radius)
                table_f.append((z0, z1, *fp.box))
                table_i.append((0, at, at + fp.edges.shape[1]))
                edges.append(fp.edges)
                at += fp.edges.shape[1]
        self.radius = radius
        self._radius32 = np.float32(radius)
        self._m2 = np.float32(self.margin**2)
        self._table_f = np.asarray(table_f, np.float32).reshape(-1, 6)
        self._table_i = np.asarray(table_i, np.intp).reshape(-1, 3)
        self._edges = np.ascontiguousarray(
            np.concatenate(edges, axis=1) if edges else np.zeros((6, 0)), dtype=np.float32
        )

    def mask(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Which points (body frame, float32; r = their range from f1) are the chair."""
        f32 = [np.ascontiguousarray(v, dtype=np.float32).ravel() for v in (x, y, z, r)]
        return kernels.chair_mask(*f32, *self.kernel_args()).reshape(np.shape(x))

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.float32, np.float32]:
        """The solids as the kernels take them: table_f, table_i, edges, margin^2, radius."""
        return self._table_f, self._table_i, self._edges, self._m2, self._radius32


def edge_nearer(
    ex: np.ndarray, ey: np.ndarray, mount: tuple[float, float, float], pitch: float
) -> tuple[np.ndarray, np.ndarray]:
    """A drop's edge, the nearest it can be: a ray that reaches the lower floor crosses
    z = 0 at E beyond the edge, and the sample before it (one `pitch` radian nearer) may
    have seen floor up to one sample's footprint r pitch / sin(phi) = r^2 pitch / z_c short
    of E (r the ray's length to E, phi its depression, z_c the camera's height). E pulled
    back toward the camera by that much: at 160x120 (downsample 2) and 1.5 m, 4 cm."""
    tx, ty, tz = mount
    dx, dy = ex - np.float32(tx), ey - np.float32(ty)
    h = np.sqrt(dx * dx + dy * dy)
    step = (h * h + np.float32(tz * tz)) * np.float32(pitch / tz)
    k = np.maximum(h - step, 0.0) / np.maximum(h, np.float32(1e-6))
    return np.float32(tx) + k * dx, np.float32(ty) + k * dy


def chair_outline(solids: Sequence[Obstacle], band: tuple[float, float], bins: int) -> np.ndarray:
    """Per bin, how far from f1 the chair reaches in a height band (m; 0 where it does not).

    The farthest crossing of the solids' outlines over OUTLINE_SAMPLES bearings per bin:
    no obstacle can be nearer than the chair itself.
    """
    z0, z1 = band
    n = bins * OUTLINE_SAMPLES
    th = -math.pi + (np.arange(n) + 0.5) * (2.0 * math.pi / n)
    ux, uy = np.cos(th), np.sin(th)
    far = np.zeros(n)
    for s in solids:
        if not (s.z_min < z1 and z0 < s.z_max):
            continue
        if s.kind == "circle":
            cx, cy = s.center
            b = ux * cx + uy * cy
            disc = b * b - (cx * cx + cy * cy - s.radius**2)
            with np.errstate(invalid="ignore"):
                t = b + np.sqrt(disc)
            far = np.fmax(far, np.where(disc >= 0.0, t, 0.0))
            continue
        p = np.asarray(s.polygon, dtype=float)
        q = np.roll(p, -1, axis=0)
        ex, ey = q[:, 0] - p[:, 0], q[:, 1] - p[:, 1]
        # f1 + t u = p + s e: t = (p x e) / (u x e), s = (p x u) / (u x e)
        den = ux[:, None] * ey[None, :] - uy[:, None] * ex[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (p[:, 0] * ey - p[:, 1] * ex)[None, :] / den
            sp = (p[None, :, 0] * uy[:, None] - p[None, :, 1] * ux[:, None]) / den
        ok = (sp >= 0.0) & (sp <= 1.0) & (t > 0.0)
        far = np.maximum(far, np.where(ok, t, 0.0).max(axis=1))
    return far.reshape(bins, OUTLINE_SAMPLES).max(axis=1).astype(np.float32)


class RayBands:
    """Where each ray of one sensor crosses each height band, bin by bin around f1.

    The static half of visibility, built once per sensor geometry. Ray i runs from the
    sensor's origin c along d (p = c + t d, t in [0, t_max]); in band k it is between
    t_lo and t_hi, and its horizontal path there sweeps a few bins (its bearing from f1
    is monotonic along it, its range from f1, rho(t)^2 = A t^2 + 2 B t + C, convex).
    Each (ray, band, bin) it crosses is a pair, with the part [t0, t1] of the ray inside
    the bin's wedge, up to where the ray meets the chair itself (`t_stop`: the chair's
    solids hide what lies beyond). Only what lies beyond the chair's outline counts as seen, so a pair
    keeps the nearest range beyond the outline along its part (`near`) and how far along
    the ray that is (`t_need`), and the farthest (`far`, at an end: rho is convex).
    Per frame, `observe(t_end)` takes how far each ray went (its return; its reach when
    it saw nothing; -1 when it observed nothing, e.g. a pixel without a return): a pair
    was seen near when t_end >= t_need, and seen whole when t_end >= t1. A ray that
    stopped inside a pair's part saw as far as its return; the caller adds the returns
    (`Perception._returns_seen`).
    """

    def __init__(
        self,
        origin: Sequence[float],
        dirs: np.ndarray,
        t_max: float,
        bands: Sequence[tuple[float, float]],
        outline: np.ndarray,
        max_range: float,
        t_stop: np.ndarray | None = None,
    ) -> None:
        cx, cy, cz = (float(v) for v in origin)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        # where each ray meets the chair itself (its reach beyond is never seen)
        t_stop = np.full(len(d), np.inf) if t_stop is None else np.asarray(t_stop, float)
        nk, nb = outline.shape
        self.bands, self.bins, self.rays = len(bands), nb, len(d)
        inc = 2.0 * math.pi / nb
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        a = dx * dx + dy * dy
        b = cx * dx + cy * dy
        c = cx * cx + cy * cy
        # farthest t with rho <= max_range (the larger root of rho^2 = max_range^2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_r = (-b + np.sqrt(np.maximum(b * b - a * (c - max_range**2), 0.0))) / a
        t_r = np.where(a > 0.0, t_r, np.inf if c <= max_range**2 else -np.inf)
        cols: dict[str, list[np.ndarray]] = {k: [] for k in ("ray", "key", "t0", "t1")}
        for k, (z0, z1) in enumerate(bands):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (z0 - cz) / dz, (z1 - cz) / dz
            inside = z0 <= cz < z1
            flat = dz == 0.0
            lo = np.where(flat, 0.0 if inside else np.inf, np.minimum(ta, tb))
            hi = np.where(flat, np.inf if inside else -np.inf, np.maximum(ta, tb))
            lo = np.maximum(lo, 0.0)
            hi = np.minimum(np.minimum(np.minimum(hi, t_max), t_r), t_stop)
            ray = np.flatnonzero(hi > lo)
            if not ray.size:
                continue
            lo, hi = lo[ray], hi[ray]
            ax, ay = cx + lo * dx[ray], cy + lo * dy[ray]
            bx, by = cx + hi * dx[ray], cy + hi * dy[ray]
            sweep = np.arctan2(ax * by - ay * bx, ax * bx + ay * by)
            ua = (np.arctan2(ay, ax) + math.pi) / inc
            ka = np.floor(ua).astype(np.int64)
            kb = np.floor(ua + sweep / inc).astype(np.int64)
            n = np.abs(kb - ka) + 1
            step = np.sign(kb - ka)
            own = np.repeat(np.arange(ray.size), n)
            m = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
            kk = ka[own] + step[own] * m
            fwd = step[own] >= 0
            beta_in = -math.pi + inc * np.where(fwd, kk, kk + 1)
            beta_out = -math.pi + inc * np.where(fwd, kk + 1, kk)
            r = ray[own]

            def t_at(beta: np.ndarray, r: np.ndarray = r) -> np.ndarray:
                # the path crosses the line through f1 at bearing beta: u x (c + t d) = 0
                cb, sb = np.cos(beta), np.sin(beta)
                with np.errstate(divide="ignore", invalid="ignore"):
                    return -(cb * cy - sb * cx) / (cb * dy[r] - sb * dx[r])

            lo_p, hi_p = lo[own], hi[own]
            t0 = np.where(m == 0, lo_p, t_at(beta_in))
            t1 = np.where(m == n[own] - 1, hi_p, t_at(beta_out))
            t0 = np.clip(np.nan_to_num(t0, nan=0.0), lo_p, hi_p)
            t1 = np.clip(np.nan_to_num(t1, nan=0.0), t0, hi_p)
            cols["ray"].append(r)
            cols["key"].append(k * nb + np.mod(kk, nb))
            cols["t0"].append(t0)
            cols["t1"].append(t1)
        # per pair (sorted by key): its ray, its (band, bin) key, and float32 (t_need, t1,
        # near, far); `kernels.observe` takes them with each cell's first pair (`_start`)
        self.pairs = 0
        self._ray = self._key = np.zeros(0, np.intp)
        self._pf = np.zeros((4, 0), np.float32)
        self._set_kernel_args()
        if not cols["ray"]:
            return
        ray = np.concatenate(cols["ray"])
        key = np.concatenate(cols["key"])
        t0, t1 = np.concatenate(cols["t0"]), np.concatenate(cols["t1"])
        o = outline.reshape(-1)[key].astype(np.float64)
        ar, br = a[ray], b[ray]

        def rho(t: np.ndarray) -> np.ndarray:
            return np.sqrt(np.maximum((ar * t + 2.0 * br) * t + c, 0.0))

        with np.errstate(divide="ignore", invalid="ignore"):
            tn = np.clip(np.where(ar > 0.0, -br / ar, t0), t0, t1)  # least rho on the part
            # where the path crosses the outline's radius (rho = o), if it does
            disc = np.sqrt(np.maximum(br * br - ar * (c - o * o), 0.0))
            t_enter, t_leave = (-br - disc) / ar, (-br + disc) / ar
        r0, r1, rn = rho(t0), rho(t1), rho(tn)
        beyond = rn >= o
        # nearest beyond the outline: rho(tn) if that is beyond, else o where the path
        # first is beyond it (coming in, at t_enter, or going out, at t_leave)
        t_need = np.where(beyond, tn, np.where(r0 >= o, np.maximum(t0, t_enter), t_leave))
        reach = beyond | (r0 >= o) | (r1 >= o)
        t_need = np.where(reach & np.isfinite(t_need), np.clip(t_need, t0, t1), np.inf)
        near = np.where(beyond, rn, o)
        far = np.maximum(r0, r1)
        keep = np.isfinite(t_need)
        if not keep.any():
            return
        order = np.argsort(key[keep], kind="stable")
        sel = np.flatnonzero(keep)[order]
        self._ray = ray[sel].astype(np.intp)
        self._key = key[sel].astype(np.intp)
        self._pf = np.stack([t_need[sel], t1[sel], near[sel], far[sel]]).astype(np.float32)
        self.pairs = len(sel)
        self._set_kernel_args()

    def _set_kernel_args(self) -> None:
        cells = self.bands * self.bins
        # the kernels' indices unsigned (no wraparound test per read), the pairs of cell
        # k start[k]:start[k + 1]; the pairs with a NaN near or far (pair, cell)
        self._ray32 = self._ray.astype(np.uint32)
        self._start = np.searchsorted(self._key, np.arange(cells + 1)).astype(np.uint32)
        nan = np.flatnonzero(np.isnan(self._pf[2]) | np.isnan(self._pf[3]))
        self._nan_pairs = np.ascontiguousarray(np.stack([nan, self._key[nan]]), dtype=np.intp)

    def pairs_of(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pairs (sorted by key): ray, (band, bin) key, (t_need, t1, near, far)."""
        return self._ray, self._key, self._pf

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The pairs as the kernels take them: ray (uint32), each cell's first pair
        (cells + 1, uint32), (t_need, t1, near, far), the NaN pairs (2, m: pair, cell)."""
        return self._ray32, self._start, self._pf, self._nan_pairs

    def observe(self, t_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(nearest, farthest) range seen per band and bin, (bands, bins) float32; inf and
        -inf where the band was not seen there (returns inside a part not counted)."""
        t = np.ascontiguousarray(t_end, dtype=np.float32).ravel()
        if t.size != self.rays:
            raise ValueError(f"RayBands.observe: {t.size} ranges for {self.rays} rays")
        near, far = kernels.observe(t, *self.kernel_args(), self.bands * self.bins)
        return near.reshape(self.bands, self.bins), far.reshape(self.bands, self.bins)


@dataclass
class Part:
    """What one source's latest frame says, per band row (layers, then the scan slice)."""

    nearest: np.ndarray  # (rows, bins) float32, inf = no obstacle
    seen_near: np.ndarray  # (rows, bins) float32, inf = not seen
    seen_far: np.ndarray  # (rows, bins) float32, -inf = not seen
    floor_drop: np.ndarray | None = None  # (bins,) float32, NaN = floor not seen
    drop_range: np.ndarray | None = None  # (bins,) float32, NaN = no drop edge seen
    whole: np.ndarray | None = None  # (layers, bins, cells) bool: band seen whole (wholeview)
    floor_level: np.ndarray | None = None  # (bins, cells) bool: floor seen level, none deep
    returns: np.ndarray | None = None  # (K, 2) a LIDAR's obstacle returns in its slice, beam order


class DepthSource:
    """One depth camera: its frames as body-frame points and what its rays saw of each band.

    `update` hands it a frame (and the camera model, if camera_info changed it); `part`
    fuses that frame once and keeps the result until the next frame (frames are matched
    by identity: do not modify an array after passing it in).
    """

    def __init__(self, perception: Perception, camera: CameraModel, name: str = "depth") -> None:
        self.name = name
        self._p = perception
        self.camera = camera
        self.stamp_ns: int | None = None
        self._image: np.ndarray | None = None
        self._part: Part | None = None
        self._bands: RayBands | None = None
        self._vis: np.ndarray | None = None
        self._whole: tuple[WholeView, np.ndarray] | None = None

    def update(self, image: np.ndarray, stamp_ns: int, camera: CameraModel | None = None) -> None:
        if camera is not None and camera != self.camera:
            self.camera, self._bands, self._part, self._whole = camera, None, None, None
        if image is not self._image:
            self._part = None
        self._image, self.stamp_ns = image, int(stamp_ns)

    def clear(self) -> None:
        """Forget the frame (one that could not be fused): no frame until the next."""
        self._image, self._part, self.stamp_ns = None, None, None

    def _ray_bands(self) -> tuple[RayBands, np.ndarray]:
        if self._bands is None:
            cam, p = self.camera, self._p.params
            n = max(1, int(p.downsample))
            hk, wk = -(-cam.height // n), -(-cam.width // n)
            dx, dy, dz = cam.rays(n)
            nl = len(self._p.layers)
            n_rows, n_cols = VIS_ROWS, VIS_COLUMNS
            while True:
                rows = np.unique(np.rint(np.linspace(0, hk - 1, min(hk, n_rows))).astype(int))
                cols = np.unique(np.rint(np.linspace(0, wk - 1, min(wk, n_cols))).astype(int))
                vis = (rows[:, None] * wk + cols[None, :]).ravel()
                dirs = np.stack([dx[vis], dy[vis], dz[vis]], axis=1)
                bands = RayBands(
                    cam.mount.xyz,
                    dirs,
                    cam.range_max,
                    self._p.bands[:nl],
                    self._p.outline[:nl],
                    p.max_range,
                    self._p.chair_hit(cam.mount.xyz, dirs),
                )
                # a camera beside f1 sweeps many bins per ray: fewer rays say as much
                if bands.pairs <= PAIR_BUDGET or n_cols <= 20:
                    break
                n_rows, n_cols = int(n_rows * 0.75), int(n_cols * 0.75)
            self._bands, self._vis = bands, np.ascontiguousarray(vis, dtype=np.intp)
        assert self._vis is not None
        return self._bands, self._vis

    def _whole_view(self) -> tuple[WholeView, np.ndarray]:
        """The camera's rays for the whole-band view (every STRIDE-th visibility ray) and
        the raw pixels they run through."""
        if self._whole is None:
            cam, p = self.camera, self._p.params
            n = max(1, int(p.downsample))
            hk, wk = -(-cam.height // n), -(-cam.width // n)
            rows = np.unique(np.rint(np.linspace(0, hk - 1, min(hk, VIS_ROWS // STRIDE))))
            cols = np.unique(np.rint(np.linspace(0, wk - 1, min(wk, VIS_COLUMNS // STRIDE))))
            rows, cols = rows.astype(np.intp), cols.astype(np.intp)
            idx = (rows[:, None] * wk + cols[None, :]).ravel()
            dx, dy, dz = cam.rays(n)
            dirs = np.stack([dx[idx], dy[idx], dz[idx]], axis=1)
            nl = len(self._p.layers)
            view = WholeView(
                cam.mount.xyz,
                dirs,
                cam.range_max,
                self._p.chair_hit(cam.mount.xyz, dirs),
                self._p.bands[:nl],
                self._p.outline[:nl],
                p.max_range,
                p.floor_clearance,
            )
            pixels = ((rows * n)[:, None] * cam.width + (cols * n)[None, :]).ravel()
            self._whole = (view, np.ascontiguousarray(pixels, dtype=np.intp))
        return self._whole

    def part(self) -> Part | None:
        if self._image is None:
            return None
        if self._part is None:
            part = self._p._fuse_depth(self._image, self.camera, *self._ray_bands())
            if not self._p.seen_whole:
                self._part = part
                return part
            view, pixels = self._whole_view()
            cam = self.camera
            lo, hi = np.float32(cam.range_min), np.float32(cam.range_max)
            if self._image.dtype == np.uint16:  # 16UC1: mm, as the rays' pixels hold them
                t_end = kernels.pixel_reach(np.ravel(self._image), pixels, lo, hi)
            else:  # 32FC1: m, NaN out of range
                m = self._image.reshape(-1)[pixels].astype(np.float32)
                with np.errstate(invalid="ignore"):
                    t_end = np.where((m >= lo) & (m <= hi), m, np.float32(-1.0))
            part.whole = view.seen(t_end)
            self._part = part
        return self._part


@dataclass(frozen=True)
class _Fan:
    """What a scan's beam geometry fixes: the visibility beams' band crossings and, per
    beam, the range at which it meets the chair (a return that far is the chair)."""

    geometry: tuple
    bands: RayBands
    vis: np.ndarray  # the beams used for visibility (1 deg apart or closer)
    chair: np.ndarray  # (beams,) float32 range at which each beam meets the chair, inf: never
    housing: np.ndarray  # (beams,) float32 range at which it leaves the solid it starts in
    dirs: np.ndarray  # (3, beams) float32 body-frame unit direction of every beam


def _leave(solids: Sequence[Obstacle], origin: Sequence[float], dirs: np.ndarray) -> np.ndarray:
    """Per ray from `origin` (inside each of `solids`), how far it runs before it leaves
    them all (0 when there are none): the first crossing of an outline or a band edge."""
    o = np.asarray(origin, dtype=float)
    d = np.asarray(dirs, dtype=float).reshape(-1, 3)
    out = np.zeros(len(d))
    for sol in solids:
        with np.errstate(divide="ignore", invalid="ignore"):
            tz = np.where(
                d[:, 2] > 0.0,
                (sol.z_max - o[2]) / d[:, 2],
                np.where(d[:, 2] < 0.0, (sol.z_min - o[2]) / d[:, 2], np.inf),
            )
        p = np.asarray(sol.polygon, dtype=float)
        e = np.roll(p, -1, axis=0) - p
        w = p - o[:2]
        den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
            u = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / den
        ok = (t > 0.0) & (u >= 0.0) & (u <= 1.0)
        t_xy = np.where(ok, t, np.inf).min(axis=1)
        out = np.maximum(out, np.minimum(t_xy, tz))
    return out


class ScanSource:
    """The planar LIDAR: its scans as body-frame points and what its beams saw of each band."""

    def __init__(self, perception: Perception, name: str = "scan") -> None:
        self.name = name
        self._p = perception
        self.stamp_ns: int | None = None
        self._scan: ScanInput | None = None
        self._part: Part | None = None
        self._fan: _Fan | None = None

    def update(self, scan: ScanInput, stamp_ns: int) -> None:
        if scan is not self._scan:
            self._part = None
        self._scan, self.stamp_ns = scan, int(stamp_ns)

    def clear(self) -> None:
        """Forget the scan (one that could not be fused): no scan until the next."""
        self._scan, self._part, self.stamp_ns = None, None, None

    def _fan_of(self, scan: ScanInput) -> _Fan:
        n = int(np.asarray(scan.ranges).size)
        geom = (float(scan.angle_min), float(scan.angle_increment), n, float(scan.range_max))
        geom += (scan.mount,)
        if self._fan is None or self._fan.geometry != geom:
            a = scan.angle_min + np.arange(n) * scan.angle_increment
            sensor = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)])
            dirs = (mount_rotation(scan.mount) @ sensor).T
            chair = self._p.chair_hit(scan.mount.xyz, dirs)
            inc_bin = 2.0 * math.pi / self._p.bins
            step = max(1, int(inc_bin / 2.0 / max(abs(scan.angle_increment), 1e-9)))
            vis = np.unique(np.r_[np.arange(0, n, step), max(n - 1, 0)])[:n]  # both ends
            vis = np.ascontiguousarray(vis, dtype=np.intp)
            bands = RayBands(
                scan.mount.xyz,
                dirs[vis],
                scan.range_max,
                self._p.bands,
                self._p.outline,
                self._p.params.max_range,
                chair[vis],
            )
            # a return this close to where its beam meets the chair is the chair: the margin
            # and four of the LIDAR's noise sigmas (chair_hit is already one margin past)
            margin = 2.0 * self._p.self_filter.margin + SELF_NOISE_SIGMAS * self._p.lidar_sigma
            housing = [x for x in self._p.solids if contains(x, scan.mount.xyz)]
            leave = _leave(housing, scan.mount.xyz, dirs) + self._p.self_filter.margin
            self._fan = _Fan(
                geom,
                bands,
                vis,
                (chair - margin).astype(np.float32),
                leave.astype(np.float32),
                np.ascontiguousarray(dirs.T, dtype=np.float32),
            )
        return self._fan

    def part(self) -> Part | None:
        if self._scan is None:
            return None
        if self._part is None:
            self._part = self._p._fuse_scan(self._scan, self._fan_of(self._scan))
        return self._part


Source = DepthSource | ScanSource


class Perception:
    """Sensor frames -> `LayeredRanges`, for a given chair profile.

    Holds only what is derived from the profile (the chair's solids, their outline per
    band, the band rows) and, in its sources, each sensor's latest frame and what it gave.
    Rows: one per layer, then the scan slice (the 2D method's, the LIDAR alone).
    `seen_whole` False leaves the layers' `seen_whole` out (None): only the obstacle
    memory reads it, and a lockstep trial without the memory saves its time.
    """

    def __init__(
        self, profile: ChairProfile, self_margin: float = SELF_MARGIN, *, seen_whole: bool = True
    ) -> None:
        self.profile = profile
        self.seen_whole = seen_whole
        self.params = profile.perception
        self.layers: tuple[LayerProfile, ...] = profile.layers
        self.bins = int(self.params.bins)
        self.angle_min = -math.pi
        self.angle_increment = 2.0 * math.pi / self.bins
        lz = float(profile.lidar.mount.xyz[2])
        self.scan_band = (lz - SCAN_HALF_BAND, lz + SCAN_HALF_BAND)
        self.bands: tuple[tuple[float, float], ...] = tuple(
            (lp.z_min, lp.z_max) for lp in self.layers
        ) + (self.scan_band,)
        self.solids = chair_solids(profile)
        self.self_filter = SelfFilter(self.solids, self_margin)
        self.lidar_sigma = float(profile.lidar.noise_sigma)
        self.outline = np.stack(
            [chair_outline(self.solids, band, self.bins) for band in self.bands]
        )
        self._near_limit = self.outline + np.float32(NEAR_GAP)  # +inf needs seen_from within
        # float32 as the kernels compare them with float32 points (numpy's NEP 50 casting)
        self._band_lo = np.asarray([z0 for z0, _ in self.bands], np.float32)
        self._band_hi = np.asarray([z1 for _, z1 in self.bands], np.float32)
        self._band_lo64 = np.asarray([z0 for z0, _ in self.bands], np.float64)
        self._band_hi64 = np.asarray([z1 for _, z1 in self.bands], np.float64)
        self._outline_flat = np.ascontiguousarray(self.outline.reshape(-1), dtype=np.float32)
        self._pi = np.float32(math.pi)
        self._bin_scale = np.float32(self.bins / (2.0 * math.pi))
        p = self.params
        self._floor = np.float32(p.floor_clearance)
        self._lift = np.float32(p.floor_clearance - self.self_filter.margin)
        self._max_range = np.float32(p.max_range)
        self._drop_threshold = np.float32(p.drop_threshold)
        self._default: tuple[DepthSource, ScanSource] | None = None

    def chair_hit(self, origin: Sequence[float], dirs: np.ndarray) -> np.ndarray:
        """Ray parameter at which each ray from a sensor at `origin` meets the chair (inf:
        never), the solids the sensor sits inside left out; a little past the surface."""
        solids = Solids(seen_by(self.solids, origin))
        return solids.first_hit(origin, dirs) + self.self_filter.margin

    def depth_source(self, camera: CameraModel, name: str = "depth") -> DepthSource:
        return DepthSource(self, camera, name)

    def scan_source(self, name: str = "scan") -> ScanSource:
        return ScanSource(self, name)

    def process(
        self,
        depth: np.ndarray | None,
        cam: CameraModel | None,
        scan: ScanInput | None,
        stamp_ns: int,
    ) -> LayeredRanges:
        """One camera and the LIDAR (either may be None): `fuse` over two kept sources."""
        if self._default is None:
            first = cam or CameraModel.from_profile(self.profile.depth)
            self._default = (self.depth_source(first), self.scan_source())
        cam_src, scan_src = self._default
        sources: list[Source] = []
        if depth is not None and cam is not None:
            cam_src.update(depth, stamp_ns, cam)
            sources.append(cam_src)
        if scan is not None:
            scan_src.update(scan, stamp_ns)
            sources.append(scan_src)
        return self.fuse(sources, stamp_ns)

    def fuse(self, sources: Sequence[Source], stamp_ns: int | None = None) -> LayeredRanges:
        """Nearest obstacle per layer and bin over every source's latest frame.

        `stamp_ns` defaults to the oldest source's stamp (a source without a frame is
        left out). +inf observed and free from the chair out, NaN not (see the module).
        """
        acc, floor = kernels.fuse_start(len(self.bands), self.bins)
        whole: np.ndarray | None = None
        level: np.ndarray | None = None
        returns: list[np.ndarray] = []
        stamps = []
        newest = {"depth": -1, "scan": -1}  # each kind's newest frame (the memory's freshness)
        for src in sources:
            part = src.part()
            if part is None:
                continue
            stamps.append(src.stamp_ns)
            kind = "scan" if isinstance(src, ScanSource) else "depth"
            newest[kind] = max(newest[kind], int(src.stamp_ns or 0))
            kernels.fuse_part(
                acc,
                floor,
                part.nearest,
                part.seen_near,
                part.seen_far,
                _NONE if part.floor_drop is None else part.floor_drop,
                _NONE if part.drop_range is None else part.drop_range,
            )
            if part.whole is not None:
                whole = part.whole.copy() if whole is None else whole | part.whole
            if part.floor_level is not None:
                level = part.floor_level if level is None else level | part.floor_level
            if part.returns is not None:
                returns.append(part.returns)
        if stamp_ns is None:
            stamp_ns = min((s for s in stamps if s is not None), default=0)
        # an obstacle seen was seen: its own range is inside what its sensor saw
        ranges = kernels.fuse_rows(acc, self._near_limit)
        seen_from, seen_to = acc[1], acc[2]
        floor_drop, drop_range = floor[0], floor[1]
        nl = len(self.layers)
        out = [
            _layer_ranges(
                lp.name,
                lp.z_min,
                lp.z_max,
                ranges[i],
                floor_drop if i == 0 else None,
                seen_from[i],
                seen_to[i],
                drop_range if i == 0 else None,
                None if whole is None else whole[i],
                level if i == 0 else None,
                newest["depth"],
                None,
            )
            for i, lp in enumerate(self.layers)
        ]
        out.append(
            _layer_ranges(
                SCAN_LAYER,
                self.scan_band[0],
                self.scan_band[1],
                ranges[nl],
                None,
                seen_from[nl],
                seen_to[nl],
                None,
                None,
                None,
                newest["scan"],
                returns[0] if len(returns) == 1 else None,
            )
        )
        return LayeredRanges(int(stamp_ns), self.angle_min, self.angle_increment, tuple(out))

    def _fuse_depth(
        self, depth: np.ndarray, cam: CameraModel, bands: RayBands, vis: np.ndarray
    ) -> Part:
        """One depth frame: its points, the chair's own dropped (below the floor clearance a
        return is floor, whoever's it is), each visibility ray's band crossings up to its
        return, the nearest obstacle per layer and bin above the floor, the floor's drop
        and the drop's edge (where the ray to a deep floor point crosses z = 0)."""
        grid = _grid_args(depth, cam, self.params.despeckle, self.params.downsample)
        x, y, z, d, valid, angle, ask = kernels.depth_points_bearings(
            *grid, self._pi, self._bin_scale, self.bins, BEARING_SLACK
        )
        if ask.size:  # as `_bearings`: numpy's arctan2 near a bin's edge
            angle[ask] = np.arctan2(y[ask], x[ask])
        t = grid[-3:]
        nearest, seen_near, seen_far, floor_drop, ex, ey, level = kernels.depth_frame(
            x,
            y,
            z,
            d,
            valid,
            angle,
            vis,
            *self.self_filter.kernel_args(),
            *bands.kernel_args(),
            self._band_lo[:-1],
            self._band_hi[:-1],
            self._outline_flat[: -self.bins],
            self._pi,
            self._bin_scale,
            self._floor,
            self._lift,
            self._max_range,
            self._drop_threshold,
            *t,
            np.float32(CELL),
        )
        if ex.size:
            ex, ey = edge_nearer(ex, ey, tuple(cam.mount.xyz), self.params.downsample / cam.fy)
            angle = np.arctan2(ey, ex)
            drop_range = kernels.drop_edges(ex, ey, angle, self._pi, self._bin_scale, self.bins)
        else:
            drop_range = np.full(self.bins, np.nan, np.float32)
        return Part(nearest, seen_near, seen_far, floor_drop, drop_range, floor_level=level)

    def _fuse_scan(self, scan: ScanInput, fan: _Fan) -> Part:
        """One scan: how far each beam saw, its band crossings that far, and the nearest
        return per band row and bin, the chair's own left out (as far as the chair along
        the beam, or inside the LIDAR's housing)."""
        r_all = np.ascontiguousarray(scan.ranges, dtype=np.float32).ravel()
        o = [np.float32(v) for v in scan.mount.xyz]
        t_end, idx, rr, x, y, z = kernels.scan_returns(
            r_all, np.float32(scan.range_min), np.float32(scan.range_max), fan.dirs, *o
        )
        nearest, seen_near, seen_far, returns = kernels.scan_frame(
            t_end,
            fan.vis,
            *fan.bands.kernel_args(),
            idx,
            rr,
            x,
            y,
            z,
            np.arctan2(y, x),
            fan.chair,
            fan.housing,
            self._band_lo,
            self._band_hi,
            self._band_lo64,
            self._band_hi64,
            self._outline_flat,
            len(self.layers),
            self._pi,
            self._bin_scale,
            self._floor,
            self._max_range,
        )
        return Part(nearest, seen_near, seen_far, returns=returns)


__all__ = [
    "NEAR_GAP",
    "SCAN_LAYER",
    "CameraModel",
    "DepthSource",
    "Perception",
    "RayBands",
    "ScanInput",
    "ScanSource",
    "SelfFilter",
    "chair_outline",
    "depth_to_points",
    "mount_rotation",
    "scan_to_points",
]
