"""Perception core: a depth frame and a LIDAR scan to the nearest obstacle per layer and bin.

The paper (section on 3D collision avoidance) takes every depth point's position, sorts
it into a height layer by its z, and keeps the nearest obstacle per layer; the legs layer
is fused with a LIDAR slice. This module does that around f1 in polar bins over 360 deg,
so that the arbiter decides from `LayeredRanges` alone (`perception/layers`).

Two kinds of empty are kept apart: `+inf` = a sensor looked along that bearing in that
band and saw nothing; `NaN` = nothing looked. Pure: no I/O, no clock, no bus.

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

from shared.config import ChairProfile, DepthCameraProfile, LayerProfile, Mount
from shared.geometry import LINK_FROM_OPTICAL, mount_rotation
from shared.types import LayeredRanges, LayerRanges

SCAN_LAYER = "scan"
SCAN_HALF_BAND = 0.05  # m either side of the LIDAR's height: the 2D method's slice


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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every kept pixel as body-frame x, y, z (float32) and whether its depth is valid.

    Invalid pixels stay in the arrays (at the camera) so that the hot path never has to
    compress them out; callers mask them.
    """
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
    if despeckle in (3, 5):
        mm = depth if depth.dtype == np.uint16 else _to_millimetres(depth)
        # A median never invents a depth between foreground and background.
        mm = cv2.medianBlur(np.ascontiguousarray(mm), despeckle)[::n, ::n]
    else:
        kept = depth[::n, ::n]
        mm = kept if kept.dtype == np.uint16 else _to_millimetres(kept)
    mm = mm.ravel()
    lo = max(1, math.ceil(cam.range_min * 1000.0 - 1e-6))
    hi = math.floor(cam.range_max * 1000.0 + 1e-6)
    valid = (mm >= lo) & (mm <= hi)
    d = mm.astype(np.float32) * np.float32(0.001)
    dx, dy, dz = cam.rays(n)
    tx, ty, tz = (np.float32(c) for c in cam.mount.xyz)
    return tx + d * dx, ty + d * dy, tz + d * dz, valid


def depth_to_points(
    depth: np.ndarray, cam: CameraModel, despeckle: int = 3, downsample: int = 1
) -> np.ndarray:
    """Body-frame points (N, 3) float32 of the valid pixels of a 16UC1 or 32FC1 depth image.

    0, NaN, inf and depths outside [range_min, range_max] are invalid and dropped;
    `despeckle` 3 or 5 is the median aperture (0 or 1 = off), applied before keeping
    every `downsample`-th pixel in each direction.
    """
    x, y, z, valid = _depth_grid(depth, cam, despeckle, downsample)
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


class _Footprint:
    """The chair's own outline in one band, grown by a margin: points inside are the chair."""

    def __init__(self, polygons: Sequence[Sequence[tuple[float, float]]], margin: float) -> None:
        self.margin = float(margin)
        # per polygon, its edges as float32 columns (x1, y1, x2, y2, dx/dy, 1/|e|^2), (6, E)
        self.polygons: list[np.ndarray] = []
        radius = 0.0
        for poly in polygons:
            pts = [(float(px), float(py)) for px, py in poly]
            edges = []
            for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
                dx, dy = x2 - x1, y2 - y1
                slope = dx / dy if dy != 0.0 else 0.0
                inv_len2 = 1.0 / (dx * dx + dy * dy) if (dx or dy) else 0.0
                edges.append((x1, y1, x2, y2, slope, inv_len2))
            self.polygons.append(np.array(edges, dtype=np.float32).T.copy())
            radius = max([radius, *(math.hypot(px, py) for px, py in pts)])
        self.radius = radius + self.margin if self.polygons else 0.0

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Inside a polygon (crossing number) or within `margin` of its outline."""
        out = np.zeros(x.shape, dtype=bool)
        m2 = np.float32(self.margin**2)
        xs = np.asarray(x, dtype=np.float32)[:, None]
        ys = np.asarray(y, dtype=np.float32)[:, None]
        for x1, y1, x2, y2, slope, inv_len2 in self.polygons:  # points x edges at once
            crosses = (y1 > ys) != (y2 > ys)
            out |= np.logical_xor.reduce(crosses & (xs < x1 + (ys - y1) * slope), axis=1)
            if m2 > 0.0:
                ex, ey = x2 - x1, y2 - y1
                t = np.clip(((xs - x1) * ex + (ys - y1) * ey) * inv_len2, 0.0, 1.0)
                dx, dy = xs - (x1 + t * ex), ys - (y1 + t * ey)
                out |= (dx * dx + dy * dy <= m2).any(axis=1)
        return out

    def mask(self, x: np.ndarray, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """`contains`, evaluated only on points near enough to f1 to be the chair."""
        out = np.zeros(x.shape, dtype=bool)
        if not self.polygons:
            return out
        near = np.flatnonzero(r <= self.radius)
        if near.size:
            out[near] = self.contains(x[near], y[near])
        return out


def _bins_of(x: np.ndarray, y: np.ndarray, bins: int) -> np.ndarray:
    """Bin index of each bearing atan2(y, x); bin i covers [-pi + i*inc, -pi + (i+1)*inc)."""
    b = ((np.arctan2(y, x) + np.float32(math.pi)) * np.float32(bins / (2.0 * math.pi))).astype(
        np.intp
    )
    b[b >= bins] = 0  # the bearing +pi is -pi
    return b


class Perception:
    """Depth frame + LIDAR scan -> `LayeredRanges`, for a given chair profile.

    Holds only what is derived from the profile and the last camera model's ray cache;
    every call is a pure function of its arguments.
    """

    def __init__(self, profile: ChairProfile, self_margin: float = 0.02) -> None:
        self.profile = profile
        self.params = profile.perception
        self.layers: tuple[LayerProfile, ...] = profile.layers
        self.bins = int(self.params.bins)
        self.angle_min = -math.pi
        self.angle_increment = 2.0 * math.pi / self.bins
        self._footprints = [_Footprint(lp.footprint, self_margin) for lp in self.layers]
        lz = float(profile.lidar.mount.xyz[2])
        self.scan_band = (lz - SCAN_HALF_BAND, lz + SCAN_HALF_BAND)
        scan_polys = [
            p
            for lp in self.layers
            if lp.z_min < self.scan_band[1] and lp.z_max > self.scan_band[0]
            for p in lp.footprint
        ] or list(self.layers[0].footprint)
        self._scan_footprint = _Footprint(scan_polys, self_margin)
        self._cam: CameraModel | None = None
        # The last input of each sensor and what it gave: a depth frame (30 Hz) and a scan
        # (20 Hz) arrive apart, so each output re-fuses only the one that is new. Inputs
        # are matched by identity; callers must not modify an array after passing it in.
        self._depth_memo: tuple[object, object, tuple[np.ndarray, ...]] | None = None
        self._scan_memo: tuple[object, tuple[np.ndarray, ...]] | None = None

    def _camera(self, cam: CameraModel) -> CameraModel:
        """The same camera as last time keeps its ray cache even if rebuilt per message."""
        if self._cam is None or self._cam != cam:
            self._cam = cam
        return self._cam

    def process(
        self,
        depth: np.ndarray | None,
        cam: CameraModel | None,
        scan: ScanInput | None,
        stamp_ns: int,
    ) -> LayeredRanges:
        """Nearest obstacle range per layer and bin; +inf observed and free, NaN unseen."""
        nl, nb = len(self.layers), self.bins
        ranges = np.full((nl + 1, nb), np.inf, dtype=np.float32)  # last row: the scan layer
        observed = np.zeros((nl + 1, nb), dtype=bool)
        floor_drop = np.full(nb, np.nan, dtype=np.float32)
        if depth is not None and cam is not None:
            m = self._depth_memo
            if m is None or m[0] is not depth or m[1] != cam:
                part = (
                    np.full((nl + 1, nb), np.inf, dtype=np.float32),
                    np.zeros((nl + 1, nb), dtype=bool),
                    np.full(nb, np.nan, np.float32),
                )
                self._fuse_depth(depth, self._camera(cam), *part)
                self._depth_memo = m = (depth, cam, part)
            np.minimum(ranges, m[2][0], out=ranges)
            observed |= m[2][1]
            floor_drop[:] = m[2][2]
        if scan is not None:
            sm = self._scan_memo
            if sm is None or sm[0] is not scan:
                part = (
                    np.full((nl + 1, nb), np.inf, dtype=np.float32),
                    np.zeros((nl + 1, nb), dtype=bool),
                )
                self._fuse_scan(scan, *part)
                self._scan_memo = sm = (scan, part)
            np.minimum(ranges, sm[1][0], out=ranges)
            observed |= sm[1][1]
        ranges[~observed] = np.nan
        out = [
            LayerRanges(lp.name, lp.z_min, lp.z_max, ranges[i], floor_drop if i == 0 else None)
            for i, lp in enumerate(self.layers)
        ]
        out.append(LayerRanges(SCAN_LAYER, self.scan_band[0], self.scan_band[1], ranges[nl]))
        return LayeredRanges(int(stamp_ns), self.angle_min, self.angle_increment, tuple(out))

    def _fuse_depth(
        self,
        depth: np.ndarray,
        cam: CameraModel,
        ranges: np.ndarray,
        observed: np.ndarray,
        floor_drop: np.ndarray,
    ) -> None:
        p, nb = self.params, self.bins
        x, y, z, valid = _depth_grid(depth, cam, p.despeckle, p.downsample)
        r = np.sqrt(x * x + y * y)
        # Bin nb is a sentinel that collects what must not count: invalid pixels and the
        # chair itself; it saves compressing every array on the hot path.
        b = np.where(valid, _bins_of(x, y, nb), nb)
        # The chair itself (footrests, knees, the user's head) is not an obstacle, and a
        # ray it stopped observed nothing beyond it.
        for lp, fp in zip(self.layers, self._footprints, strict=True):
            if fp.polygons:
                sel = np.flatnonzero(valid & (r <= fp.radius) & (z >= lp.z_min) & (z < lp.z_max))
                if sel.size:
                    b[sel[fp.contains(x[sel], y[sel])]] = nb

        # Observation: a ray from the camera's height to its return crossed a band at
        # that bearing iff min(zc, z) < z_max and max(zc, z) >= z_min.
        zc = float(cam.mount.xyz[2])
        zlo = np.full(nb + 1, np.inf, dtype=np.float32)
        zhi = np.full(nb + 1, -np.inf, dtype=np.float32)
        np.minimum.at(zlo, b, z)
        np.maximum.at(zhi, b, z)
        zlo, zhi = zlo[:nb], zhi[:nb]
        for li, lp in enumerate(self.layers):
            if lp.z_min <= zc < lp.z_max:
                observed[li] |= np.isfinite(zlo)
            elif zc >= lp.z_max:
                observed[li] |= zlo < lp.z_max
            else:
                observed[li] |= zhi >= lp.z_min

        # Obstacles: in a band, above the floor, within reach; nearest per layer and bin.
        counted = (b < nb) & (r <= p.max_range)
        above_floor = counted & (z >= p.floor_clearance)
        for li, lp in enumerate(self.layers):
            idx = np.flatnonzero(above_floor & (z >= lp.z_min) & (z < lp.z_max))
            np.minimum.at(ranges[li], b[idx], r[idx])

        # Floor: below the clearance it is floor; below -drop_threshold a drop (kerb).
        floor = np.flatnonzero(counted & (z < p.floor_clearance))
        fb = b[floor]
        drop = -z[floor]
        deep = drop > p.drop_threshold
        fd = np.zeros(nb, dtype=np.float32)
        np.maximum.at(fd, fb[deep], drop[deep])
        floor_seen = np.bincount(fb, minlength=nb) > 0
        np.copyto(floor_drop, fd, where=floor_seen)

    def _fuse_scan(self, scan: ScanInput, ranges: np.ndarray, observed: np.ndarray) -> None:
        p, nb, nl = self.params, self.bins, len(self.layers)
        pts, free = scan_to_points(
            scan.ranges,
            scan.angle_min,
            scan.angle_increment,
            scan.range_min,
            scan.range_max,
            scan.mount,
        )
        x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
        r = np.sqrt(x * x + y * y)
        b = _bins_of(x, y, nb)
        obstacle_ok = ~free & (z >= p.floor_clearance) & (r <= p.max_range)
        for row, fp in ((0, self._footprints[0]), (nl, self._scan_footprint)):
            is_self = ~free & fp.mask(x, y, r)
            observed[row, b[~is_self]] = True
            hit = np.flatnonzero(obstacle_ok & ~is_self)
            np.minimum.at(ranges[row], b[hit], r[hit])


__all__ = [
    "SCAN_LAYER",
    "CameraModel",
    "Perception",
    "ScanInput",
    "depth_to_points",
    "mount_rotation",
    "scan_to_points",
]
