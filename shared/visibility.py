"""Which points the chair's sensors can see: field of view, range and line of sight.

A depth camera sees a point in its frustum (both fields of view) at an optical depth
within [range_min, range_max] (nearer, a real camera returns nothing); the LIDAR one in
its plane, within its field of view and range. Either sees it only if the straight line
from the sensor to it crosses none of the chair's own solids (shared/body.py; those the
sensor sits inside excepted, as the renderer does) and, given a pose in a world, none of
the world's obstacles. The floor never hides a point above it. `in_view` on a collision
(services/sim/events.py) and `forcefield coverage` (tools/coverage.py) ask this.

Points are body-frame (x forward, y left, z up, origin f1), as (N, 3) arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared.body import chair_solids, seen_by
from shared.config import ChairProfile
from shared.geometry import mount_rotation, triangulate
from shared.scenario import Obstacle
from shared.types import Pose2D

END_MARGIN = 0.03  # m: the last stretch before a point does not hide it (it may lie on a surface)

OUTSIDE, OCCLUDED, SEEN = 0, 1, 2  # what `classify` says of a point


class Solids:
    """Obstacles as convex prisms and cylinders, for segment tests (vectorised over segments)."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.pieces: list[tuple[np.ndarray, np.ndarray, float, float]] = []
        self.circles: list[tuple[float, float, float, float, float]] = []
        for o in obstacles:
            if o.kind == "circle":
                self.circles.append((o.center[0], o.center[1], o.radius, o.z_min, o.z_max))
                continue
            for piece in triangulate(np.asarray(o.polygon, dtype=float)):
                e = np.roll(piece, -1, axis=0) - piece
                normal = np.column_stack([e[:, 1], -e[:, 0]])  # outward for ccw
                self.pieces.append((piece, normal, o.z_min, o.z_max))

    def __len__(self) -> int:
        return len(self.pieces) + len(self.circles)

    def blocked(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether each segment a -> b[i] ((3,) or (N, 3) to (N, 3)) passes through a solid
        before the last END_MARGIN of its length."""
        b = np.asarray(b, dtype=float).reshape(-1, 3)
        a = np.broadcast_to(np.asarray(a, dtype=float), b.shape)
        out = np.zeros(len(b), dtype=bool)
        if not len(self) or not len(b):
            return out
        d = b - a
        length = np.linalg.norm(d, axis=1)
        s_end = np.clip(1.0 - END_MARGIN / np.maximum(length, 1e-9), 0.0, 1.0)
        for piece, normal, z0, z1 in self.pieces:
            num = ((piece[None, :, :] - a[:, None, :2]) * normal[None]).sum(axis=2)  # (N, K)
            den = d[:, None, 0] * normal[None, :, 0] + d[:, None, 1] * normal[None, :, 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                q = num / den
            s_in = np.where(den < 0.0, q, -np.inf).max(axis=1)
            s_out = np.where(den > 0.0, q, np.inf).min(axis=1)
            miss = ((den == 0.0) & (num < 0.0)).any(axis=1)
            out |= ~miss & self._z_overlap(
                a, d, np.maximum(s_in, 0.0), np.minimum(s_out, s_end), z0, z1
            )
        for cx, cy, r, z0, z1 in self.circles:
            ox, oy = a[:, 0] - cx, a[:, 1] - cy
            qa = d[:, 0] ** 2 + d[:, 1] ** 2
            qb = ox * d[:, 0] + oy * d[:, 1]
            qc = ox * ox + oy * oy - r * r
            disc = qb * qb - qa * qc
            with np.errstate(divide="ignore", invalid="ignore"):
                root = np.sqrt(np.maximum(disc, 0.0))
                s_in = np.where(qa > 0.0, (-qb - root) / qa, np.where(qc <= 0.0, -np.inf, np.inf))
                s_out = np.where(qa > 0.0, (-qb + root) / qa, np.where(qc <= 0.0, np.inf, -np.inf))
            ok = (disc >= 0.0) | (qa == 0.0)
            out |= ok & self._z_overlap(
                a, d, np.maximum(s_in, 0.0), np.minimum(s_out, s_end), z0, z1
            )
        return out

    def first_hit(self, a: Sequence[float], d: np.ndarray) -> np.ndarray:
        """Ray parameter t >= 0 where each ray a + t d[i] first enters a solid (inf: never).

        A ray starting inside a solid enters it at t = 0.
        """
        a = np.asarray(a, dtype=float)
        d = np.asarray(d, dtype=float).reshape(-1, 3)
        best = np.full(len(d), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            tz0, tz1 = None, None
            for piece, normal, z0, z1 in self.pieces:
                num = ((piece - a[:2]) * normal).sum(axis=1)  # (K,)
                den = d[:, :2] @ normal.T  # (N, K)
                q = num[None, :] / den
                s_in = np.where(den < 0.0, q, -np.inf).max(axis=1)
                s_out = np.where(den > 0.0, q, np.inf).min(axis=1)
                miss = ((den == 0.0) & (num[None, :] < 0.0)).any(axis=1)
                tz0, tz1 = self._z_slab(a, d, z0, z1)
                t_in = np.maximum(np.maximum(s_in, tz0), 0.0)
                t_out = np.minimum(s_out, tz1)
                hit = ~miss & (t_in <= t_out)
                best = np.where(hit & (t_in < best), t_in, best)
            for cx, cy, r, z0, z1 in self.circles:
                ox, oy = a[0] - cx, a[1] - cy
                qa = d[:, 0] ** 2 + d[:, 1] ** 2
                qb = ox * d[:, 0] + oy * d[:, 1]
                qc = ox * ox + oy * oy - r * r
                disc = qb * qb - qa * qc
                root = np.sqrt(np.maximum(disc, 0.0))
                inside = qc <= 0.0
                s_in = np.where(qa > 0.0, (-qb - root) / qa, np.where(inside, -np.inf, np.inf))
                s_out = np.where(qa > 0.0, (-qb + root) / qa, np.where(inside, np.inf, -np.inf))
                tz0, tz1 = self._z_slab(a, d, z0, z1)
                t_in = np.maximum(np.maximum(s_in, tz0), 0.0)
                t_out = np.minimum(s_out, tz1)
                hit = ((disc >= 0.0) | (qa == 0.0)) & (t_in <= t_out)
                best = np.where(hit & (t_in < best), t_in, best)
        return best

    @staticmethod
    def _z_slab(
        a: np.ndarray, d: np.ndarray, z0: float, z1: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The t interval in which each ray's height is within [z0, z1]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (z0 - a[2]) / d[:, 2], (z1 - a[2]) / d[:, 2]
        flat = d[:, 2] == 0.0
        inside = z0 <= a[2] <= z1
        lo = np.where(flat, -np.inf if inside else np.inf, np.minimum(ta, tb))
        hi = np.where(flat, np.inf if inside else -np.inf, np.maximum(ta, tb))
        return lo, hi

    @staticmethod
    def _z_overlap(
        a: np.ndarray, d: np.ndarray, s0: np.ndarray, s1: np.ndarray, z0: float, z1: float
    ) -> np.ndarray:
        """The segment's part s in [s0, s1] (if any) reaches heights within [z0, z1]."""
        za = a[:, 2] + s0 * d[:, 2]
        zb = a[:, 2] + s1 * d[:, 2]
        lo, hi = np.minimum(za, zb), np.maximum(za, zb)
        return (s1 > s0 + 1e-9) & (np.maximum(lo, z0) <= np.minimum(hi, z1))


@dataclass(frozen=True)
class SensorView:
    """One sensor's field of view in the body frame and the chair's solids it sees."""

    name: str
    kind: str  # "depth" or "lidar"
    origin: np.ndarray  # (3,) body frame
    rot: np.ndarray  # (3, 3) body <- sensor link (x forward, y left, z up)
    half_h: float  # rad: half the horizontal field of view
    half_v: float  # rad: half the vertical one (0 for the LIDAR's plane)
    range_min: float  # m: optical depth (camera) or range (LIDAR)
    range_max: float
    solids: Solids

    def in_view(self, pts: np.ndarray) -> np.ndarray:
        """Inside the field of view and range (occlusion aside)."""
        q = (np.asarray(pts, dtype=float).reshape(-1, 3) - self.origin) @ self.rot
        x, y, z = q[:, 0], q[:, 1], q[:, 2]
        if self.kind == "lidar":
            rng = np.hypot(x, y)
            bearing = np.abs(np.arctan2(y, x))
            return (
                (np.abs(z) <= 1e-6 + 1e-6 * rng)
                & (bearing <= self.half_h + 1e-9)
                & (rng >= self.range_min)
                & (rng <= self.range_max)
            )
        return (
            (np.abs(y) <= x * math.tan(self.half_h))
            & (np.abs(z) <= x * math.tan(self.half_v))
            & (x >= self.range_min)
            & (x <= self.range_max)
        )


class Sight:
    """The chair's sensors: which body-frame points they see, with or without a world."""

    def __init__(
        self, chair: ChairProfile, obstacles: Sequence[Obstacle] = (), chair_occludes: bool = True
    ) -> None:
        """`chair_occludes=False`: as if the chair were transparent (what it costs to see)."""
        self.chair = chair
        solids = chair_solids(chair) if chair_occludes else ()
        self.sensors: list[SensorView] = []
        for cam in chair.cameras:
            o = np.asarray(cam.mount.xyz, dtype=float)
            self.sensors.append(
                SensorView(
                    cam.name,
                    "depth",
                    o,
                    mount_rotation(cam.mount),
                    math.radians(cam.hfov_deg) / 2.0,
                    math.radians(cam.vfov_deg) / 2.0,
                    cam.range_min,
                    cam.range_max,
                    Solids(seen_by(solids, o)),
                )
            )
        lid = chair.lidar
        o = np.asarray(lid.mount.xyz, dtype=float)
        self.sensors.append(
            SensorView(
                "lidar",
                "lidar",
                o,
                mount_rotation(lid.mount),
                math.radians(lid.fov_deg) / 2.0,
                0.0,
                lid.range_min,
                lid.range_max,
                Solids(seen_by(solids, o)),
            )
        )
        self.world = Solids(obstacles)

    def views(self, pts: np.ndarray, pose: Pose2D | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(in view, seen) per point and sensor, (N, S) bool: seen = in view and nothing of
        the chair (nor of the world, given the chair's pose in it) on the line of sight."""
        p = np.asarray(pts, dtype=float).reshape(-1, 3)
        inv = np.zeros((len(p), len(self.sensors)), dtype=bool)
        seen = np.zeros_like(inv)
        for j, s in enumerate(self.sensors):
            iv = s.in_view(p)
            idx = np.flatnonzero(iv)
            inv[:, j] = iv
            if not idx.size:
                continue
            ok = ~s.solids.blocked(s.origin, p[idx])
            if pose is not None and len(self.world):
                k = idx[ok]
                a = _to_world(pose, s.origin[None, :])[0]
                ok[ok] = ~self.world.blocked(a, _to_world(pose, p[k]))
            seen[idx, j] = ok
        return inv, seen

    def sees(self, pts: np.ndarray, pose: Pose2D | None = None) -> np.ndarray:
        """Per point: seen by some sensor."""
        return self.views(pts, pose)[1].any(axis=1)

    def classify(self, pts: np.ndarray) -> np.ndarray:
        """Per point: SEEN by some sensor, else OCCLUDED (in a sensor's field of view and
        range, hidden by the chair), else OUTSIDE every sensor's view."""
        inv, seen = self.views(pts)
        return np.where(seen.any(axis=1), SEEN, np.where(inv.any(axis=1), OCCLUDED, OUTSIDE))

    def contact_in_view(
        self,
        pose: Pose2D,
        point_body: tuple[float, float],
        band: tuple[float, float],
        lidar_band: tuple[float, float],
        samples: int = 5,
    ) -> bool:
        """A contact point (body x, y) seen at some height: by a camera anywhere in `band`,
        by the LIDAR at its own height when `lidar_band` holds it; the world may hide it."""
        x, y = point_body
        zs = np.linspace(band[0], band[1], samples)
        pts = [np.column_stack([np.full(samples, x), np.full(samples, y), zs])]
        lz = float(self.chair.lidar.mount.xyz[2])
        if lidar_band[0] <= lz <= lidar_band[1]:
            pts.append(np.array([[x, y, lz]]))
        return bool(self.sees(np.concatenate(pts), pose).any())


def _to_world(pose: Pose2D, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    out = np.empty_like(p)
    out[:, 0] = pose.x + c * p[:, 0] - s * p[:, 1]
    out[:, 1] = pose.y + s * p[:, 0] + c * p[:, 1]
    out[:, 2] = p[:, 2]
    return out


__all__ = ["OCCLUDED", "OUTSIDE", "SEEN", "SensorView", "Sight", "Solids"]
