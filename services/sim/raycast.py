"""The simulator's sensor renderer: the depth camera and the planar LIDAR over the 2.5D world.

Depth is rendered by per-face rasterisation into an inverse-depth buffer. For a plane,
1/Z is affine in the pixel coordinates (u, v), so a visible face costs one affine
evaluation and one maximum over the pixels whose centre lies inside its projected
(convex) polygon; the nearest hit is the largest inverse depth. Faces are culled against
the view frustum, range_max and their back side, clipped at a near plane and filled row
span by row span. Coverage is exact (pixel centre inside; an edge shared by two faces is
evaluated identically for both, so no cracks). Circles (cylinders) are intersected exactly
per pixel inside their projected bounding box. The floor z = 0 is one affine plane over
the image; inside the opening of a lower FloorRegion it is cleared, and the region's floor
and inner step walls (all below z = 0, so they lose to the nominal floor everywhere else)
take over. The LIDAR is an exact 2D raycast against the edges facing it and the circles
whose z band contains its height. The loops over faces, pixels and beams are compiled
(services/sim/kernels.py, numba); what stays here is the culling and the few numpy
products over the whole scene between them.

The chair itself (shared/body.py: each layer's footprint over its band, the camera masts)
is in every frame too. It is fixed in the body frame, and so are the sensors, so its
image in each sensor never changes: it is rendered once, at construction (a self
inverse-depth image per camera, a self scan for the LIDAR), and each frame takes the
nearer of it and the world (one cv2.max / np.minimum), not a second render. A sensor
inside one of the chair's solids (the LIDAR between the footrests) looks out of it.

Depth values are Z along the optical axis (what a Kinect reports), 0 = no return.
A Raycaster keeps scratch buffers: one instance is not safe to share between threads.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from services.sim import kernels
from services.sim.kernels import NEAR
from shared.body import chair_solids, seen_by
from shared.config import ChairProfile, DepthCameraProfile, Mount
from shared.geometry import LINK_FROM_OPTICAL, mount_rotation, rotation_rpy, triangulate
from shared.scenario import FloorRegion, Obstacle, Scenario
from shared.types import Pose2D

_NO_DROP = np.zeros(0, np.int64)
_NO_NOISE64 = np.zeros(0, np.float64)
_NO_SIDE = np.zeros(0)
_NO_SELF = np.zeros((0, 0), np.float32)
CIRCLE_HULL = 16  # sides of the polygon circumscribing a circle, only for its bounding box
LIDAR_TOO_CLOSE = -np.inf  # REP 117: a return nearer than range_min


def _yaw_rotation(yaw: float) -> np.ndarray:
    """rotation_rpy(0, 0, yaw), bit for bit, without its two products: with no roll and
    no pitch they multiply Rz by identities, exact but for the sign of a zero (each
    entry is Rz's plus exact zeros, and every row has a +0 among them: -0 becomes +0,
    as + 0.0 does). tests/test_raycast.py holds it to rotation_rpy."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) + 0.0


def mount_in_world(
    pose: Pose2D, mount: Mount, r_mount: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(R_world_link, t_world) of a sensor mount with the body at `pose` (body z = world z);
    `r_mount`: its `mount_rotation`, if the caller keeps it."""
    r_body = _yaw_rotation(pose.yaw)
    r_mount = mount_rotation(mount) if r_mount is None else r_mount
    t = np.array([pose.x, pose.y, 0.0]) + r_body @ np.asarray(mount.xyz, dtype=float)
    return r_body @ r_mount, t


@dataclasses.dataclass(frozen=True)
class _Faces:
    """Convex planar faces n . p = d in the world, padded to the same vertex count K.

    `opening` marks the convex pieces of the lower floor regions' outlines at z = 0:
    not surfaces, but where the nominal floor is cleared.
    """

    rings: np.ndarray  # (F, K, 3) world vertices, short rings padded by repeating the last
    normal: np.ndarray  # (F, 3), the side a face is seen from
    d: np.ndarray  # (F,)
    center: np.ndarray  # (F, 3) bounding sphere
    radius: np.ndarray  # (F,)
    opening: np.ndarray  # (F,) bool


def _pad(rings: list[np.ndarray], k: int) -> np.ndarray:
    return np.array([np.concatenate([r, np.repeat(r[-1:], k - len(r), axis=0)]) for r in rings])


def _face_set(rings: list[np.ndarray], normals: list[np.ndarray], opening: list[bool]) -> _Faces:
    k = max(len(r) for r in rings)
    n = np.array(normals, dtype=float).reshape(-1, 3)
    lo = np.array([r.min(axis=0) for r in rings])
    hi = np.array([r.max(axis=0) for r in rings])
    return _Faces(
        rings=_pad(rings, k),
        normal=n,
        d=np.array([float(nn @ r[0]) for nn, r in zip(n, rings, strict=True)]),
        center=(lo + hi) / 2.0,
        radius=np.linalg.norm(hi - lo, axis=1) / 2.0,
        opening=np.array(opening, bool),
    )


def _side_quads(
    poly: np.ndarray, z0: float, z1: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The vertical faces over the edges of a ccw polygon, with outward normals."""
    rings, normals = [], []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        e = b - a
        length = math.hypot(e[0], e[1])
        if length < 1e-12:
            continue
        rings.append(
            np.array([[a[0], a[1], z0], [b[0], b[1], z0], [b[0], b[1], z1], [a[0], a[1], z1]])
        )
        normals.append(np.array([e[1] / length, -e[0] / length, 0.0]))
    return rings, normals


def _prism_faces(obstacles: list[Obstacle]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Side quads, top and bottom (bottom only when above the floor) of polygon prisms."""
    rings, normals = [], []
    for ob in obstacles:
        poly = np.asarray(ob.polygon, dtype=float)  # ccw
        r, n = _side_quads(poly, ob.z_min, ob.z_max)
        rings += r
        normals += n
        caps = [(ob.z_max, 1.0)] + ([(ob.z_min, -1.0)] if ob.z_min > 0.0 else [])
        for piece in triangulate(poly):
            for z, up in caps:
                rings.append(np.column_stack([piece, np.full(len(piece), z)]))
                normals.append(np.array([0.0, 0.0, up]))
    return rings, normals


def _region_faces(fr: FloorRegion) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """A lower floor region as faces: its floor at `height` (facing up) and its step walls
    facing inwards (a ray only meets them from inside, having passed the opening), plus
    the opening at z = 0 as convex pieces."""
    poly = np.asarray(fr.polygon, dtype=float)
    pieces = triangulate(poly)
    rings, normals = _side_quads(poly, fr.height, 0.0)
    normals = [-n for n in normals]
    for p in pieces:
        rings.append(np.column_stack([p, np.full(len(p), fr.height)]))
        normals.append(np.array([0.0, 0.0, 1.0]))
    return rings, normals, [np.column_stack([p, np.zeros(len(p))]) for p in pieces]


def _circle_hulls(circ: np.ndarray) -> np.ndarray:
    """(C, 2n, 3) vertices of the prisms circumscribing the cylinders (x, y, r, z0, z1)."""
    ang = 2.0 * np.pi * np.arange(CIRCLE_HULL) / CIRCLE_HULL
    grow = 1.0 / math.cos(math.pi / CIRCLE_HULL)
    ring = np.column_stack([np.cos(ang), np.sin(ang)]) * grow  # (n, 2), unit radius
    xy = circ[:, None, :2] + circ[:, None, 2:3] * ring  # (C, n, 2)
    z0 = np.broadcast_to(circ[:, None, 3:4], xy.shape[:2] + (1,))
    z1 = np.broadcast_to(circ[:, None, 4:5], xy.shape[:2] + (1,))
    return np.concatenate(
        [np.concatenate([xy, z0], axis=2), np.concatenate([xy, z1], axis=2)], axis=1
    )


def _hull_edges(n: int) -> np.ndarray:
    """Edges of a prism whose vertices are a bottom ring 0..n-1 and a top ring n..2n-1."""
    i = np.arange(n)
    return np.concatenate(
        [
            np.column_stack([i, (i + 1) % n]),
            np.column_stack([i + n, (i + 1) % n + n]),
            np.column_stack([i, i + n]),
        ]
    )


@dataclasses.dataclass(frozen=True)
class _Circles:
    """Vertical cylinders (x, y, r, z0, z1) with their circumscribed prisms and bounding spheres."""

    circ: np.ndarray  # (C, 5)
    hull: np.ndarray  # (C, 2n, 3)
    center: np.ndarray  # (C, 3)
    radius: np.ndarray  # (C,)

    @classmethod
    def of(cls, obstacles: list[Obstacle]) -> _Circles:
        circ = np.array(
            [[o.center[0], o.center[1], o.radius, o.z_min, o.z_max] for o in obstacles], dtype=float
        ).reshape(-1, 5)
        return cls(
            circ,
            _circle_hulls(circ),
            np.column_stack([circ[:, 0], circ[:, 1], (circ[:, 3] + circ[:, 4]) / 2]),
            np.hypot(circ[:, 2], (circ[:, 4] - circ[:, 3]) / 2),
        )


def _scene_faces(obstacles: list[Obstacle], floor: tuple[FloorRegion, ...] = ()) -> _Faces | None:
    """One face set of the polygon obstacles and the lower floor regions (with their openings)."""
    rings, normals = _prism_faces([o for o in obstacles if o.kind != "circle"])
    openings = []
    for fr in floor:
        r, n, o = _region_faces(fr)
        rings += r
        normals += n
        openings += o
    flags = [False] * len(rings) + [True] * len(openings)
    normals += [np.array([0.0, 0.0, 1.0])] * len(openings)
    rings += openings
    return _face_set(rings, normals, flags) if rings else None


def _lidar_edges(obstacles: list[Obstacle], lz: float) -> tuple[np.ndarray, np.ndarray]:
    """Edge starts and vectors (E, 2) of the polygon outlines whose band contains height lz."""
    seg_a, seg_e = [], []
    for o in obstacles:
        if o.kind != "circle" and o.z_min <= lz <= o.z_max:
            p = np.asarray(o.polygon, dtype=float)
            seg_a.append(p)
            seg_e.append(np.roll(p, -1, axis=0) - p)
    if not seg_a:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(seg_a), np.concatenate(seg_e)


def _lidar_circles(obstacles: list[Obstacle], lz: float) -> np.ndarray:
    """(x, y, r) of the circles whose band contains height lz."""
    return np.array(
        [
            [o.center[0], o.center[1], o.radius]
            for o in obstacles
            if o.kind == "circle" and o.z_min <= lz <= o.z_max
        ],
        dtype=float,
    ).reshape(-1, 3)


class Raycaster:
    """Depth camera and LIDAR renderer for one scenario and chair; precomputes the world.

    `camera` picks one of the chair's depth cameras (default: the first, `chair.depth`);
    `scale` (or `width`/`height`) sets its resolution at the same field of view, e.g.
    scale=0.25 renders 160x120 for lockstep trials; `self.camera` is the effective profile
    (fx, fy, cx, cy follow from it), which is what camera_info should report.
    `self_render=False` leaves the chair out of its own sensors (tests of the world alone).
    """

    def __init__(
        self,
        scenario: Scenario,
        chair: ChairProfile,
        *,
        scale: float = 1.0,
        width: int | None = None,
        height: int | None = None,
        camera: DepthCameraProfile | None = None,
        self_render: bool = True,
    ) -> None:
        cam = camera if camera is not None else chair.depth
        w = width if width is not None else max(1, int(round(cam.width * scale)))
        h = height if height is not None else max(1, int(round(cam.height * scale)))
        self.camera: DepthCameraProfile = dataclasses.replace(cam, width=w, height=h)
        self.lidar = chair.lidar
        self.scenario = scenario
        self._w, self._h = w, h
        fx, fy, cx, cy = self.camera.fx, self.camera.fy, self.camera.cx, self.camera.cy
        self._k = (fx, fy, cx, cy)
        self._cam = (float(fx), float(fy), float(cx), float(cy))  # as the kernels take it
        self._range_max = float(self.camera.range_max)
        kernels.warm_up()  # loaded (or compiled) now, not in the first frame
        self._r_mount = mount_rotation(self.camera.mount)
        # Normalised image coordinates of the pixel centres: ray r(u, v) = (uc[u], vc[v], 1).
        self._uc = ((np.arange(w) - cx) / fx).astype(np.float32)
        self._vc = ((np.arange(h) - cy) / fy).astype(np.float32)
        self._frustum = self._window_frustum(np.zeros(2), np.array([w, h], dtype=float))

        # One face set, all culled by the same rule (camera on the side the normal points to).
        obstacles = list(scenario.obstacles)
        self._faces = _scene_faces(obstacles, scenario.floor)
        # Circles: exact cylinders; a circumscribed prism only bounds their projection.
        self._circles = _Circles.of([o for o in obstacles if o.kind == "circle"])
        self._hull_edges = _hull_edges(CIRCLE_HULL)

        # Scratch buffers (reused every frame).
        self._inv = np.empty((h, w), np.float32)

        # LIDAR: the edges and circles whose z band contains the mount height.
        lz = self.lidar.mount.xyz[2]
        self._seg_a, self._seg_e = _lidar_edges(obstacles, lz)
        self._lidar_circ = _lidar_circles(obstacles, lz)
        n = self.lidar.beams
        self._beam_rel = math.radians(-self.lidar.fov_deg / 2.0) + np.arange(n) * math.radians(
            self.lidar.step_deg
        )
        self._beam_steps = math.radians(self.lidar.step_deg) * np.arange(n)  # from the first

        # The chair in its own sensors, rendered once in the body frame.
        self._live = (0.0, 0.0, float(w), float(h))  # the live window (x0, y0, x1, y1)
        solids = list(chair_solids(chair)) if self_render else []
        self.self_inverse_depth: np.ndarray | None = None  # (h, w) float32, 0 = no chair
        cam_solids = list(seen_by(solids, self.camera.mount.xyz))
        if cam_solids:
            inv = np.zeros((h, w), np.float32)
            rot, t = self.camera_pose(Pose2D(0.0, 0.0, 0.0))
            faces = _scene_faces(cam_solids)
            if faces is not None:
                self._render_faces(inv, faces, rot, t)
            circles = _Circles.of([o for o in cam_solids if o.kind == "circle"])
            if len(circles.circ):
                self._render_circles(inv, circles, rot, t)
            if (inv > 0.0).any():
                self.self_inverse_depth = inv
        # Where the chair is nearer than range_min the camera returns nothing whatever lies
        # beyond (anything in front would be nearer still): rows and columns that are all
        # such pixels need no world render. The live window [lo, hi) (x, y) holds the rest.
        if self.self_inverse_depth is not None:
            live = self.self_inverse_depth <= 1.0 / self.camera.range_min
            rows, cols = np.flatnonzero(live.any(axis=1)), np.flatnonzero(live.any(axis=0))
            if rows.size:
                lo = np.array([cols[0], rows[0]], dtype=float)
                hi = np.array([cols[-1] + 1, rows[-1] + 1], dtype=float)
                self._live = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
                # what only shows outside the window is culled before it is projected
                self._frustum = self._window_frustum(lo, hi)
        self._live_rows = (int(self._live[1]), int(self._live[3]))
        self.self_scan: np.ndarray | None = None  # (beams,) float64, inf = no chair
        lidar_solids = list(seen_by(solids, self.lidar.mount.xyz))
        if lidar_solids:
            a, e = _lidar_edges(lidar_solids, lz)
            best = self._cast(Pose2D(0.0, 0.0, 0.0), a, e, _lidar_circles(lidar_solids, lz))
            if np.isfinite(best).any():
                self.self_scan = best

    # ----------------------------------------------------------------------------- camera

    def _window_frustum(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Side planes (4, 3) in the optical frame (unit normals pointing inside) of the
        pixels [lo, hi) (x, y), with a margin of 1 px."""
        fx, fy, cx, cy = self._k
        tl, tr = (cx + 1.5 - lo[0]) / fx, (hi[0] + 0.5 - cx) / fx
        tt, tb = (cy + 1.5 - lo[1]) / fy, (hi[1] + 0.5 - cy) / fy
        planes = np.array([[1.0, 0.0, tl], [-1.0, 0.0, tr], [0.0, 1.0, tt], [0.0, -1.0, tb]])
        return planes / np.linalg.norm(planes, axis=1, keepdims=True)

    def camera_pose(self, pose: Pose2D) -> tuple[np.ndarray, np.ndarray]:
        """(R_world_optical, t_world) of the depth camera with the body at `pose`."""
        r, t = mount_in_world(pose, self.camera.mount, self._r_mount)
        return r @ LINK_FROM_OPTICAL, t

    def inverse_depth(self, pose: Pose2D) -> np.ndarray:
        """1/Z of the nearest surface per pixel (<= 0 where no surface is in front).

        Exact inside the live window; outside it the chair is nearer than range_min (and
        the world is not rendered there), so `depth` reads 0 there either way. The returned
        array is a scratch buffer, overwritten by the next call.
        """
        inv = self._world_inverse_depth(pose)
        if self.self_inverse_depth is not None:
            cv2.max(inv, self.self_inverse_depth, dst=inv)
        return inv

    def _world_inverse_depth(self, pose: Pose2D) -> np.ndarray:
        """`inverse_depth` without the chair (the scratch buffer): `depth_mm` takes the
        chair in its kernel's pass."""
        rot, t = self.camera_pose(pose)
        inv = self._inv
        # Floor z = 0: Z = -t_z / dz with dz the world z of R r(u, v), so 1/Z = -dz / t_z.
        s = -1.0 / float(t[2]) if t[2] > 1e-9 else 0.0
        a, b, c = (float(x) * s for x in rot[2])
        # no roll (a == 0): the floor's inverse depth is constant along each row
        kernels.floor_fill(
            inv, a != 0.0, np.float32(a), np.float32(b), np.float32(c), self._uc, self._vc
        )
        if self._faces is not None:
            self._render_faces(inv, self._faces, rot, t)
        if len(self._circles.circ):
            self._render_circles(inv, self._circles, rot, t)
        return inv

    def depth(self, pose: Pose2D, rng: np.random.Generator | None = None) -> np.ndarray:
        """Depth image float32 (H, W): Z in metres, 0 = no return or outside the range.

        Only the live window's rows are worked out: outside it the chair is nearer than
        range_min, so the image is 0 there, noise or not (the noise draws the same stream).
        """
        inv = self.inverse_depth(pose)
        y0, y1 = self._live_rows
        z = np.zeros_like(inv)
        zw = z[y0:y1]
        cv2.divide(1.0, inv[y0:y1], dst=zw)  # no surface: 1/0 = inf or negative, both cut below
        cam = self.camera
        cv2.threshold(zw, cam.range_min, 0.0, cv2.THRESH_TOZERO, dst=zw)
        cv2.threshold(zw, cam.range_max, 0.0, cv2.THRESH_TOZERO_INV, dst=zw)
        if rng is not None:
            if cam.noise_sigma_at_1m > 0.0:
                # sigma = sigma_at_1m * Z^2 (axial noise of a structured-light camera)
                w = self._w
                seed = _noise_seed(rng)
                noise = kernels.standard_normal(seed, y0 * w, y1 * w, kernels.ZIGGURAT)
                noise = noise.reshape(zw.shape)
                cv2.multiply(noise, zw, dst=noise, scale=cam.noise_sigma_at_1m)
                cv2.multiply(noise, zw, dst=noise)
                cv2.add(zw, noise, dst=zw)
            if cam.dropout > 0.0:
                z.reshape(-1)[_dropout_index(rng, z.size, cam.dropout)] = 0.0
        return z

    def depth_mm(self, pose: Pose2D, rng: np.random.Generator | None = None) -> np.ndarray:
        """The same image as 16UC1 millimetres (0 = no return), the same noise drawn.

        One kernel pass instead of `depth`'s OpenCV calls and the conversion, which
        rounded to nearest and saturated to [0, 65535] (tests/test_raycast_kernels.py
        keeps that path as the reference).
        """
        inv = self._world_inverse_depth(pose)
        y0, y1 = self._live_rows
        cam = self.camera
        noisy, seed, drop = False, np.uint64(0), _NO_DROP
        if rng is not None:
            if cam.noise_sigma_at_1m > 0.0:
                noisy, seed = True, _noise_seed(rng)
            if cam.dropout > 0.0:
                drop = _dropout_index(rng, inv.size, cam.dropout)
        return kernels.depth_mm(
            inv,
            _NO_SELF if self.self_inverse_depth is None else self.self_inverse_depth,
            y0,
            y1,
            np.float32(cam.range_min),
            np.float32(cam.range_max),
            noisy,
            seed,
            kernels.ZIGGURAT,
            np.float32(cam.noise_sigma_at_1m),
            drop,
        )

    def _visible(
        self, center: np.ndarray, radius: np.ndarray, rot: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """Bounding spheres that may show in the image and within range_max."""
        qc = (center - t) @ rot  # optical frame
        keep = (qc[:, 2] + radius > NEAR) & (qc[:, 2] - radius < self.camera.range_max)
        keep &= ((qc @ self._frustum.T) > -radius[:, None]).all(axis=1)
        return keep

    def _visible_index(
        self,
        center: np.ndarray,
        radius: np.ndarray,
        rot: np.ndarray,
        t: np.ndarray,
        side: np.ndarray = _NO_SIDE,
    ) -> np.ndarray:
        """np.flatnonzero of `_visible` (and of side > 1e-9, if given), in one kernel."""
        return kernels.visible_index(
            center, radius, rot, t, self._frustum, NEAR, self._range_max, side
        )

    def _render_faces(self, inv: np.ndarray, g: _Faces, rot: np.ndarray, t: np.ndarray) -> None:
        # Openings face up at z = 0, so this keeps them whenever the camera is above the floor.
        side = g.normal @ t - g.d  # > 0: camera on the side the face is seen from
        idx = self._visible_index(g.center, g.radius, rot, t, side)
        if not len(idx):
            return
        n, face, poly, length, box, sign = kernels.face_polygons(
            g.rings, idx, rot, t, self._frustum, self._cam, self._live
        )
        if not n:
            return
        # 1/Z = (m . r) / D with m = R^T n (optical normal) and D = d - n . t.
        m = g.normal[face[:n]] @ rot
        kernels.fill_faces(
            inv, n, poly, length, box, sign, face, m, side, g.opening, self._uc, self._vc
        )

    def _render_circles(
        self, inv: np.ndarray, cs: _Circles, rot: np.ndarray, t: np.ndarray
    ) -> None:
        """Exact ray / finite vertical cylinder per pixel of each circle's box (kernels)."""
        idx = self._visible_index(cs.center, cs.radius, rot, t)
        if len(idx):
            kernels.render_circles(
                inv, cs.circ, cs.hull, self._hull_edges, idx, rot, t, self._cam, self._live,
                self._uc, self._vc,
            )  # fmt: skip

    # ------------------------------------------------------------------------------ LIDAR

    def scan_angles(self) -> tuple[float, float, int]:
        """(angle_min, angle_increment, count) of the scan, relative to the LIDAR's forward axis."""
        return (
            math.radians(-self.lidar.fov_deg / 2.0),
            math.radians(self.lidar.step_deg),
            self.lidar.beams,
        )

    def scan(self, pose: Pose2D, rng: np.random.Generator | None = None) -> np.ndarray:
        """Ranges float32 (beams,) from the LIDAR; inf = no return within range_max.

        A return nearer than range_min is -inf (REP 117); a dropped beam is inf.
        """
        best = self._cast(pose, self._seg_a, self._seg_e, self._lidar_circ)
        if self.self_scan is not None:
            np.minimum(best, self.self_scan, out=best)
        return self._finish_scan(best, rng)

    def _cast(
        self, pose: Pose2D, seg_a: np.ndarray, seg_e: np.ndarray, circ: np.ndarray
    ) -> np.ndarray:
        """Exact range (float64, inf = none) of every beam to the edges and circles given."""
        lid = self.lidar
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        mx, my = lid.mount.xyz[0], lid.mount.xyz[1]
        th0 = pose.yaw + math.radians(lid.mount.rpy_deg[2]) + self._beam_rel[0]
        theta = th0 + self._beam_steps
        return kernels.cast(
            float(pose.x + c * mx - s * my),
            float(pose.y + s * mx + c * my),
            float(th0),
            math.radians(lid.step_deg),
            np.cos(theta),
            np.sin(theta),
            seg_a,
            seg_e,
            circ,
            float(lid.range_max),
        )

    def _finish_scan(self, best: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """float32 ranges from the cast's: beyond range_max none (inf), the noise and
        dropout drawn from `rng` (numpy's draws, the arithmetic in `kernels.finish_scan`),
        nearer than range_min too close (-inf)."""
        lid = self.lidar
        noise, drop = _NO_NOISE64, _NO_DROP
        if rng is not None:
            if lid.noise_sigma > 0.0:
                noise = rng.standard_normal(len(best))
            if lid.dropout > 0.0:
                drop = _dropout_index(rng, len(best), lid.dropout)
        return kernels.finish_scan(
            np.ascontiguousarray(best, dtype=np.float64),
            np.float32(lid.range_min),
            np.float32(lid.range_max),
            noise,
            np.float32(lid.noise_sigma),
            drop,
        )


def sensor_rig(
    scenario: Scenario, chair: ChairProfile, *, scale: float = 1.0, self_render: bool = True
) -> list[Raycaster]:
    """One Raycaster per depth camera of the chair, in the profile's order; the first one's
    LIDAR is the chair's LIDAR (the others could render it too)."""
    return [
        Raycaster(scenario, chair, scale=scale, camera=cam, self_render=self_render)
        for cam in chair.cameras
    ]


def _noise_seed(rng: np.random.Generator) -> np.uint64:
    """A frame's depth noise: one 64-bit word of `rng`, the seed of the frame's N(0, 1)
    stream (`kernels.standard_normal`, pixel v * W + u its item), so that `depth` and
    `depth_mm` draw the same noise and the generator advances one word a frame."""
    return np.uint64(rng.bit_generator.random_raw())


def _dropout_index(rng: np.random.Generator, n: int, p: float) -> np.ndarray:
    """Indices of a Bernoulli(p) process over n items, drawn as geometric gaps (cheap, small p)."""
    if p >= 1.0:
        return np.arange(n)
    k = int(n * p + 6.0 * math.sqrt(n * p) + 16)
    idx = -1 + np.cumsum(rng.geometric(p, size=k))
    if idx[-1] >= n - 1:  # nearly always: one draw of k gaps covers the n items
        return idx[idx < n]
    chunks, last = [idx], int(idx[-1])
    while last < n - 1:
        idx = last + np.cumsum(rng.geometric(p, size=k))
        chunks.append(idx)
        last = int(idx[-1])
    idx = np.concatenate(chunks)
    return idx[idx < n]


__all__ = ["Raycaster", "mount_in_world", "rotation_rpy", "sensor_rig"]
