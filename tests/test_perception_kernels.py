"""Perception's compiled kernels against the numpy they replaced, bit for bit.

The reference below is the numpy form of each per-frame step as perception ran it before
the kernels (services/perception/kernels.py): the depth grid, the self filter, the band
crossings (`observe`), the returns' reach, the nearest per layer and bin, the floor and
its drop edges, the whole-band view and the fusion over sources; and the obstacle
memory's clearing, remembering, forgetting and binning. Both run on the same geometry
(RayBands, WholeView, the chair's solids: built once, not per frame) and on frames from
the sim's raycaster at poses along the routes of a few scenarios, with its sensor noise;
every published array (and the memory's state) must be equal byte for byte.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import cv2
import numpy as np
import pytest

from services.perception import kernels
from services.perception.core import (
    CameraModel,
    DepthSource,
    Part,
    Perception,
    RayBands,
    ScanInput,
    ScanSource,
    _Footprint,
    _to_millimetres,
    edge_nearer,
)
from services.perception.memory import (
    DROP,
    LayerObservation,
    MemoryParams,
    ObstacleMemory,
    _Layer,
    remember_frame,
)
from services.perception.wholeview import CELL, WholeView
from services.sim.raycast import sensor_rig
from shared.config import DEPLOY_DIR, load_chair
from shared.scenario import Obstacle, load_scenario
from shared.types import LayeredRanges, Pose2D

F32 = np.float32


# ------------------------------------------------------------------- the numpy reference
def ref_bins(x: np.ndarray, y: np.ndarray, bins: int) -> np.ndarray:
    b = ((np.arctan2(y, x) + F32(math.pi)) * F32(bins / (2.0 * math.pi))).astype(np.intp)
    b[b >= bins] = 0
    return b


def ref_depth_grid(depth: np.ndarray, cam: CameraModel, despeckle: int, downsample: int):
    n = max(1, int(downsample))
    if despeckle in (3, 5):
        mm = depth if depth.dtype == np.uint16 else _to_millimetres(depth)
        mm = cv2.medianBlur(np.ascontiguousarray(mm), despeckle)[::n, ::n]
    else:
        kept = depth[::n, ::n]
        mm = kept if kept.dtype == np.uint16 else _to_millimetres(kept)
    mm = mm.ravel()
    lo = max(1, math.ceil(cam.range_min * 1000.0 - 1e-6))
    hi = math.floor(cam.range_max * 1000.0 + 1e-6)
    valid = (mm >= lo) & (mm <= hi)
    d = mm.astype(np.float32) * F32(0.001)
    dx, dy, dz = cam.rays(n)
    tx, ty, tz = (F32(c) for c in cam.mount.xyz)
    return tx + d * dx, ty + d * dy, tz + d * dz, valid, d


def ref_contains(fp: _Footprint, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    xs, ys = np.asarray(x, dtype=np.float32)[:, None], np.asarray(y, dtype=np.float32)[:, None]
    x1, y1, x2, y2, slope, inv_len2 = fp.edges
    crosses = (y1 > ys) != (y2 > ys)
    out = np.logical_xor.reduce(crosses & (xs < x1 + (ys - y1) * slope), axis=1)
    m2 = F32(fp.margin**2)
    if m2 > 0.0:
        ex, ey = x2 - x1, y2 - y1
        t = np.clip(((xs - x1) * ex + (ys - y1) * ey) * inv_len2, 0.0, 1.0)
        dx, dy = xs - (x1 + t * ex), ys - (y1 + t * ey)
        out |= (dx * dx + dy * dy <= m2).any(axis=1)
    return out


def ref_self_mask(solids: Sequence[Obstacle], margin: float, x, y, z, r) -> np.ndarray:
    polys, circles, radius = [], [], 0.0
    for s in solids:
        z0, z1 = s.z_min - margin, s.z_max + margin
        if s.kind == "circle":
            cx, cy = s.center
            circles.append((cx, cy, s.radius + margin, z0, z1))
            radius = max(radius, math.hypot(cx, cy) + s.radius + margin)
        else:
            fp = _Footprint(s.polygon, margin)
            polys.append((fp, z0, z1))
            radius = max(radius, fp.radius)
    out = np.zeros(x.shape, dtype=bool)
    near = np.flatnonzero(r <= radius)
    if not near.size:
        return out
    xn, yn, zn = x[near], y[near], z[near]
    hit = np.zeros(near.size, dtype=bool)
    for fp, z0, z1 in polys:
        x0, x1, y0, y1 = fp.box
        sel = np.flatnonzero(
            ~hit & (zn >= z0) & (zn <= z1) & (xn >= x0) & (xn <= x1) & (yn >= y0) & (yn <= y1)
        )
        if sel.size:
            hit[sel] = ref_contains(fp, xn[sel], yn[sel])
    for cx, cy, rr, z0, z1 in circles:
        hit |= (zn >= z0) & (zn <= z1) & ((xn - cx) ** 2 + (yn - cy) ** 2 <= rr * rr)
    out[near] = hit
    return out


def ref_observe(bands: RayBands, t_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ray, key, pf = bands.pairs_of()
    near = np.full(bands.bands * bands.bins, np.inf, np.float32)
    far = np.full(bands.bands * bands.bins, -np.inf, np.float32)
    if bands.pairs:
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        te = np.asarray(t_end, np.float32)[ray]
        rf = np.where(te >= pf[0], pf[2], F32(np.inf))
        rt = np.where(te >= pf[1], pf[3], F32(-np.inf))
        near[key[starts]] = np.minimum.reduceat(rf, starts)
        far[key[starts]] = np.maximum.reduceat(rt, starts)
    return near.reshape(bands.bands, bands.bins), far.reshape(bands.bands, bands.bins)


def ref_rows_of(p: Perception, z: np.ndarray) -> list[int]:
    if not z.size:
        return []
    lo, hi = float(z.min()), float(z.max())
    return [k for k, (z0, z1) in enumerate(p.bands) if lo < z1 and hi >= z0]


def ref_returns_seen(p: Perception, far, rows, b, r, z) -> None:
    nb, nl = p.bins, len(p.layers)
    layer_lo = np.asarray([z0 for z0, _ in p.bands[:nl]], np.float32)
    layer_hi = np.asarray([z1 for _, z1 in p.bands[:nl]], np.float32)
    ok = b < nb
    found = []
    if any(k < nl for k in rows):
        k = np.searchsorted(layer_lo, z, side="right") - 1
        np.maximum(k, 0, out=k)
        inband = ok & (z >= layer_lo[k]) & (z < layer_hi[k])
        if len(rows) < nl:
            wanted = np.zeros(nl, bool)
            wanted[[k for k in rows if k < nl]] = True
            inband &= wanted[k]
        found.append(((k * nb + b)[inband], r[inband]))
    if nl in rows:
        z0, z1 = p.bands[nl]
        inband = ok & (z >= z0) & (z < z1)
        found.append((nl * nb + b[inband], r[inband]))
    if not found:
        return
    key = np.concatenate([k for k, _ in found])
    rk = np.concatenate([r for _, r in found])
    beyond = rk >= p.outline.reshape(-1)[key]
    np.maximum.at(far.reshape(-1), key[beyond], np.minimum(rk[beyond], p.params.max_range))


def ref_fuse_depth(p: Perception, depth, cam, bands: RayBands, vis) -> Part:
    prm, nb, nl = p.params, p.bins, len(p.layers)
    nearest = np.full((nl + 1, nb), np.inf, np.float32)
    floor_drop = np.full(nb, np.nan, np.float32)
    x, y, z, valid, d = ref_depth_grid(depth, cam, prm.despeckle, prm.downsample)
    r = np.sqrt(x * x + y * y)
    b = np.where(valid, ref_bins(x, y, nb), nb)
    lifted = valid & (z >= prm.floor_clearance - p.self_filter.margin)
    b[ref_self_mask(p.solids, p.self_filter.margin, x, y, z, np.where(lifted, r, np.inf))] = nb
    vv = valid[vis]
    near, far = ref_observe(bands, np.where(vv, d[vis], F32(-1.0)))
    seen_near = np.full((nl + 1, nb), np.inf, np.float32)
    seen_far = np.full((nl + 1, nb), -np.inf, np.float32)
    seen_near[:nl], seen_far[:nl] = near, far
    keep = vis[vv]
    ref_returns_seen(p, seen_far, range(nl), b[keep], r[keep], z[keep])
    counted = (b < nb) & (r <= prm.max_range)
    above_floor = counted & (z >= prm.floor_clearance)
    for li, lp in enumerate(p.layers):
        idx = np.flatnonzero(above_floor & (z >= lp.z_min) & (z < lp.z_max))
        np.minimum.at(nearest[li], b[idx], r[idx])
    floor = np.flatnonzero(counted & (z < prm.floor_clearance))
    fb, drop = b[floor], -z[floor]
    deep = drop > prm.drop_threshold
    fd = np.zeros(nb, dtype=np.float32)
    np.maximum.at(fd, fb[deep], drop[deep])
    np.copyto(floor_drop, fd, where=np.bincount(fb, minlength=nb) > 0)
    drop_range = np.full(nb, np.nan, np.float32)
    if deep.any():
        k = floor[deep]
        tx, ty, zc = (float(v) for v in cam.mount.xyz)
        f = F32(zc) / (F32(zc) - z[k])
        ex, ey = tx + f * (x[k] - tx), ty + f * (y[k] - ty)
        ex, ey = edge_nearer(ex, ey, (tx, ty, zc), prm.downsample / cam.fy)
        np.fmin.at(drop_range, ref_bins(ex, ey, nb), np.sqrt(ex * ex + ey * ey))
    return Part(nearest, seen_near, seen_far, floor_drop, drop_range)


def ref_whole_seen(view: WholeView, t_end: np.ndarray) -> np.ndarray:
    cells = view.bins * view.cells
    marks = np.zeros(view.bands * 2 * cells, dtype=np.uint8)
    order = np.argsort(view._slot, kind="stable")
    slot, ray, need = view._slot[order], view._ray[order], view._need[order]
    if slot.size:
        starts = np.flatnonzero(np.r_[True, slot[1:] != slot[:-1]])
        reached = (np.asarray(t_end, np.float32)[ray] >= need).view(np.uint8)
        marks[slot[starts]] = np.maximum.reduceat(reached, starts)
    m = marks.reshape(view.bands, 2, cells).astype(bool)
    return (m[:, 0] & m[:, 1]).reshape(view.bands, view.bins, view.cells)


def ref_depth_part(src: DepthSource, image: np.ndarray) -> Part:
    part = ref_fuse_depth(src._p, image, src.camera, *src._ray_bands())
    view, pixels = src._whole_view()
    raw = image.reshape(-1)[pixels]
    m = raw.astype(np.float32) * F32(0.001 if raw.dtype == np.uint16 else 1.0)
    cam = src.camera
    with np.errstate(invalid="ignore"):
        ok = (m >= cam.range_min) & (m <= cam.range_max)
    part.whole = ref_whole_seen(view, np.where(ok, m, -1.0))
    return part


def ref_fuse_scan(p: Perception, scan: ScanInput, src: ScanSource) -> Part:
    fan = src._fan_of(scan)
    prm, nb, nl = p.params, p.bins, len(p.layers)
    nearest = np.full((nl + 1, nb), np.inf, np.float32)
    r_all = np.asarray(scan.ranges, dtype=np.float32).ravel()
    with np.errstate(invalid="ignore"):
        ret = (r_all > 0.0) & (r_all >= scan.range_min) & (r_all < scan.range_max)
        free = r_all >= scan.range_max
    t_end = np.where(ret, r_all, np.where(free, F32(scan.range_max), F32(-1.0)))
    seen_near, seen_far = ref_observe(fan.bands, t_end[fan.vis])
    idx = np.flatnonzero(ret)
    rr = r_all[idx]
    ox, oy, oz = (F32(v) for v in scan.mount.xyz)
    x, y, z = ox + rr * fan.dirs[0, idx], oy + rr * fan.dirs[1, idx], oz + rr * fan.dirs[2, idx]
    r = np.sqrt(x * x + y * y)
    b = ref_bins(x, y, nb)
    ok = (rr < fan.chair[idx]) & (rr > fan.housing[idx])
    ok &= (z >= prm.floor_clearance) & (r <= prm.max_range)
    rows = ref_rows_of(p, z)
    for row in rows:
        z0, z1 = p.bands[row]
        hit = np.flatnonzero(ok & (z >= z0) & (z < z1))
        np.minimum.at(nearest[row], b[hit], r[hit])
    ref_returns_seen(p, seen_far, rows, b, r, z)
    z0, z1 = p.bands[nl]
    sl = ok & (z >= z0) & (z < z1) & (nl in rows)
    returns = np.stack([x[sl], y[sl]], axis=1).astype(np.float64)
    return Part(nearest, seen_near, seen_far, returns=returns)


def ref_fuse(p: Perception, parts: Sequence[Part]):
    nr, nb = len(p.bands), p.bins
    nearest = np.full((nr, nb), np.inf, np.float32)
    near = np.full((nr, nb), np.inf, np.float32)
    far = np.full((nr, nb), -np.inf, np.float32)
    floor_drop = np.full(nb, np.nan, np.float32)
    drop_range = np.full(nb, np.nan, np.float32)
    whole = None
    for part in parts:
        np.minimum(nearest, part.nearest, out=nearest)
        np.minimum(near, part.seen_near, out=near)
        np.maximum(far, part.seen_far, out=far)
        if part.floor_drop is not None:
            np.fmax(floor_drop, part.floor_drop, out=floor_drop)
        if part.drop_range is not None:
            np.fmin(drop_range, part.drop_range, out=drop_range)
        if part.whole is not None:
            whole = part.whole.copy() if whole is None else whole | part.whole
    hit = nearest < np.inf
    np.minimum(near, nearest, out=near)
    np.maximum(far, np.where(hit, nearest, F32(-np.inf)), out=far)
    np.maximum(far, near, out=far)
    unseen = near == np.inf
    ranges = np.where(hit | (near <= p._near_limit), nearest, F32(np.nan))
    near[unseen] = np.nan
    far[unseen] = np.nan
    return ranges, near, far, floor_drop, drop_range, whole


class RefMemory(ObstacleMemory):
    """The obstacle memory with its per-frame steps in the numpy of before."""

    def _bearings(self, obs):  # noqa: ANN001, ANN202
        return obs.bearings()

    def _clear_seen_free(self, mem: _Layer, pose, c, s, angle_min, inc, lo: LayerObservation):  # noqa: ANN001
        dx, dy = mem.x - pose.x, mem.y - pose.y
        bx, by = c * dx + s * dy, c * dy - s * dx
        r = np.hypot(bx, by)
        n = len(lo.ranges)
        b = ((np.arctan2(by, bx) - angle_min) / inc).astype(np.intp) % n
        tol = self.params.free_tolerance
        lo_r = np.asarray(lo.free_from, np.float64)[b] + tol
        hi_r = np.asarray(lo.free_to, np.float64)[b] - tol
        with np.errstate(invalid="ignore"):
            seen_through = (r >= lo_r) & (r < hi_r)
        if lo.whole is not None:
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

    def _remember(self, mem: _Layer, pose, c, s, ranges, bearings, stamp_ns):  # noqa: ANN001, ANN202
        ranges = np.asarray(ranges, np.float64)
        hit = np.isfinite(ranges) & (ranges > 0.0)
        r, t = ranges[hit], bearings[hit]
        bx, by = r * np.cos(t), r * np.sin(t)
        x, y = pose.x + c * bx - s * by, pose.y + s * bx + c * by
        if hit.any():
            self._insert(mem, x, y, stamp_ns)
        return x, y

    def _insert(self, mem: _Layer, x: np.ndarray, y: np.ndarray, stamp_ns: int) -> None:
        cell, off = self.params.cell, 1 << 31
        ix = np.floor(x / cell).astype(np.int64) + off
        iy = np.floor(y / cell).astype(np.int64) + off
        keys, first = np.unique((ix << 32) | iy, return_index=True)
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

    def _forget(self, pose, now_ns: int) -> None:  # noqa: ANN001
        p = self.params
        oldest = now_ns - int(p.horizon * 1e9)
        for mem in self._layers.values():
            if not len(mem.keys):
                continue
            dx, dy = mem.x - pose.x, mem.y - pose.y
            keep = (mem.t >= oldest) & (dx**2 + dy**2 <= p.radius * p.radius)
            keep &= mem.m >= self.odometer - p.travel
            if not keep.all():
                self.expired += int(len(keep) - np.count_nonzero(keep))
                mem.keep(keep)
        self._keep_to_cap()  # numpy, as it was

    def nearest(self, pose, angle_min, angle_increment, bins):  # noqa: ANN001, ANN201
        out = {}
        for name, pts in self.points(pose).items():
            ranges = np.full(bins, np.inf)
            if len(pts):
                at = np.floor((np.arctan2(pts[:, 1], pts[:, 0]) - angle_min) / angle_increment)
                np.minimum.at(ranges, at.astype(np.intp) % bins, np.hypot(pts[:, 0], pts[:, 1]))
            ranges[np.isinf(ranges)] = np.nan
            out[name] = ranges.astype(np.float32)
        return out


# ------------------------------------------------------------------------------ checks
def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Equal dtype, shape and bytes (so NaN where NaN, -0 where -0)."""
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_same_layers(p: Perception, out: LayeredRanges, parts: Sequence[Part], where: str):
    ranges, seen_from, seen_to, floor_drop, drop_range, whole = ref_fuse(p, parts)
    for i, lr in enumerate(out.layers):
        first = i == 0
        chair_layer = i < len(p.layers)
        expected = {
            "ranges": ranges[i],
            "seen_from": seen_from[i],
            "seen_to": seen_to[i],
            "floor_drop": floor_drop if first else None,
            "drop_range": drop_range if first else None,
            "seen_whole": whole[i] if (whole is not None and chair_layer) else None,
        }
        if not chair_layer:  # the LIDAR's slice: its returns, when one scan gave them
            given = [q.returns for q in parts if q.returns is not None]
            expected["returns"] = given[0] if len(given) == 1 else None
        for name, want in expected.items():
            assert same(getattr(lr, name), want), f"{where}: {lr.name}.{name} differs"


def poses_along(scenario_name: str, count: int, rng: np.random.Generator) -> list[Pose2D]:
    """Poses spread along the route, jittered, headed roughly along it."""
    route = np.asarray(load_scenario(scenario_name).route, dtype=float)
    out = []
    for k in range(count):
        s = (k + 0.5) / count * (len(route) - 1)
        i = min(int(s), len(route) - 2)
        a, b = route[i], route[i + 1]
        p = a + (s - i) * (b - a)
        yaw = math.atan2(b[1] - a[1], b[0] - a[0]) + rng.normal(0.0, 0.5)
        out.append(Pose2D(p[0] + rng.normal(0.0, 0.1), p[1] + rng.normal(0.0, 0.1), yaw))
    return out


def check_frames(chair, scenario_name: str, scale: float, count: int, seed: int, metres=False):
    """Frames of the sim at `count` poses through both paths; how many bins had an
    obstacle and how many drop edges there were (so that a run checks something)."""
    rng = np.random.default_rng(seed)
    rig = sensor_rig(load_scenario(scenario_name), chair, scale=scale)
    p = Perception(chair)
    cams = [(r, p.depth_source(CameraModel.from_profile(r.camera), r.camera.name)) for r in rig]
    scan_src = p.scan_source()
    a_min, a_inc, _ = rig[0].scan_angles()
    lidar = chair.lidar
    hits = drops = 0
    for k, pose in enumerate(poses_along(scenario_name, count, rng)):
        parts = []
        for r, src in cams:
            image = r.depth_mm(pose, rng)
            if metres:  # 32FC1, out of range as NaN, as a driver sends it
                image = np.where(image > 0, image * F32(0.001), F32(np.nan)).astype(np.float32)
            src.update(image, k)
            parts.append(ref_depth_part(src, image))
        ranges = rig[0].scan(pose, rng)
        scan = ScanInput(ranges, a_min, a_inc, lidar.range_min, lidar.range_max, lidar.mount)
        scan_src.update(scan, k)
        parts.append(ref_fuse_scan(p, scan, scan_src))
        out = p.fuse([src for _, src in cams] + [scan_src])
        assert_same_layers(p, out, parts, f"{scenario_name} pose {k} {pose}")
        hits += sum(int(np.isfinite(lr.ranges).sum()) for lr in out.layers)
        drops += int(np.isfinite(out.layers[0].drop_range).sum())
    return hits, drops


CHAIR = load_chair()
WIDE = load_chair(DEPLOY_DIR / "chairs" / "wide-view.yaml")  # two cameras, one each side


@pytest.mark.parametrize(
    "scenario_name", ["paper-course", "desk-approach", "pavement-kerb", "shelf-turn"]
)
def test_kernels_give_what_the_numpy_gave_on_sim_frames(scenario_name):
    hits, _ = check_frames(CHAIR, scenario_name, 0.25, 10, seed=len(scenario_name))
    assert hits > 100  # obstacles were in view: the comparison compared something


def test_kernels_give_what_the_numpy_gave_with_two_cameras_and_a_kerb():
    # the wide-view chair's side cameras see the kerb's lower floor: the drop path runs
    hits, drops = check_frames(WIDE, "pavement-kerb", 0.25, 8, seed=2)
    assert hits > 100 and drops > 0


def test_kernels_give_what_the_numpy_gave_full_size():
    check_frames(CHAIR, "desk-approach", 1.0, 2, seed=1)  # 640x480, as on the bus
    check_frames(WIDE, "pavement-kerb", 1.0, 1, seed=7)


def test_kernels_give_what_the_numpy_gave_without_despeckle_and_in_metres():
    raw = load_chair(overrides={"perception.despeckle": 0, "perception.downsample": 3})
    check_frames(raw, "pavement-kerb", 0.25, 4, seed=3)
    check_frames(CHAIR, "shelf-turn", 0.25, 3, seed=4, metres=True)
    check_frames(WIDE, "pavement-kerb", 0.25, 3, seed=5, metres=True)


def test_self_filter_kernel_on_points_at_the_chairs_edges():
    # points all around and on the chair's solids, many within float32 rounding of a
    # margin or an edge: the crossing-number and margin tests must agree everywhere
    p = Perception(CHAIR)
    rng = np.random.default_rng(11)
    n = 40000
    x = rng.uniform(-0.5, 1.1, n).astype(np.float32)
    y = rng.uniform(-0.6, 0.6, n).astype(np.float32)
    z = rng.uniform(-0.1, 1.8, n).astype(np.float32)
    edges = np.concatenate([[0.55 + 0.02, 0.84 + 0.02, -0.20 - 0.02], [0.31 + 0.02, -0.33]])
    x[: n // 4] = rng.choice(edges[:3], n // 4).astype(np.float32)  # on the grown outlines
    y[n // 4 : n // 2] = rng.choice(edges[3:], n // 4).astype(np.float32)
    r = np.sqrt(x * x + y * y)
    r[::7] = np.inf  # not lifted
    got = p.self_filter.mask(x, y, z, r)
    want = ref_self_mask(p.solids, p.self_filter.margin, x, y, z, r)
    assert got.any() and not got.all()
    assert np.array_equal(got, want)


def test_observe_and_whole_view_kernels_on_any_reach():
    # every ray's reach random, including none (-1), NaN, 0 and beyond the far end
    p = Perception(CHAIR)
    src = p.depth_source(CameraModel.from_profile(CHAIR.depth))
    bands, vis = src._ray_bands()
    view, _ = src._whole_view()
    rng = np.random.default_rng(5)
    for _ in range(5):
        t = rng.uniform(-1.0, 6.0, bands.rays).astype(np.float32)
        t[rng.random(t.size) < 0.1] = np.nan
        t[rng.random(t.size) < 0.1] = -1.0
        for got, want in zip(bands.observe(t), ref_observe(bands, t), strict=True):
            assert same(got, want)
        tw = t[: view.rays]
        assert same(view.seen(tw), ref_whole_seen(view, tw))
    with pytest.raises(ValueError, match="rays"):
        bands.observe(np.zeros(bands.rays + 1, np.float32))
    # a NaN near or far (none from finite geometry) wins its cell once its pair fires, as
    # np.minimum / np.maximum let it, though the kernel's own reduction is a plain min / max
    odd = copy.copy(bands)
    odd._pf = bands._pf.copy()
    for row in (2, 3):
        odd._pf[row, rng.choice(odd.pairs, 40, replace=False)] = np.nan
    odd._set_kernel_args()
    assert odd._nan_pairs.shape[1] > 40
    for _ in range(5):
        t = rng.uniform(-1.0, 6.0, odd.rays).astype(np.float32)
        t[rng.random(t.size) < 0.1] = np.nan
        for got, want in zip(odd.observe(t), ref_observe(odd, t), strict=True):
            assert same(got, want)
            assert np.isnan(want).any()


def test_no_kernel_compiles_on_a_frame():
    # explicit signatures: compiled (or loaded from numba's cache) when the module is
    # imported; a frame adds none, and an input of another type fails instead of compiling
    names = [n for n in kernels.__all__ if n != "compile_seconds"]
    before = {n: list(getattr(kernels, n).signatures) for n in names}
    assert all(before.values()), [n for n, s in before.items() if not s]
    check_frames(CHAIR, "paper-course", 0.25, 1, seed=6)
    p = Perception(CHAIR)
    cam = CameraModel.from_profile(CHAIR.depth)
    image = np.full((cam.height, cam.width), 2000, np.uint16)
    image.setflags(write=False)  # as a frame off the bus
    p.process(image, cam, None, 1)
    assert {n: list(getattr(kernels, n).signatures) for n in names} == before
    with pytest.raises(TypeError, match="No matching definition"):
        kernels.observe(
            np.zeros(3),
            np.zeros(0, np.uint32),
            np.zeros(2, np.uint32),
            np.zeros((4, 0), F32),
            np.zeros((2, 0), np.intp),
            1,
        )


def memory_state(mem: ObstacleMemory) -> list:
    layers = [(n, *m.arrays()) for n, m in mem._layers.items()]
    return [layers, mem.cleared, mem.expired, mem.dropped, mem.odometer]


def assert_same_memory(a: ObstacleMemory, b: ObstacleMemory, where: str) -> None:
    (la, *ca), (lb, *cb) = memory_state(a), memory_state(b)
    assert ca == cb, f"{where}: counters {ca} != {cb}"
    for (name, *xa), (_, *xb) in zip(la, lb, strict=True):
        assert all(same(u, v) for u, v in zip(xa, xb, strict=True)), f"{where}: {name} differs"


@pytest.mark.parametrize(
    ("chair", "scenario_name", "params"),
    [
        (CHAIR, "shelf-turn", MemoryParams(horizon=0.5, travel=2.0)),
        (WIDE, "pavement-kerb", MemoryParams(cap=300)),
    ],
)
def test_memory_kernels_keep_what_the_numpy_kept(chair, scenario_name, params):
    # the chair driven along the route (20 poses a leg, headed along it): every frame's
    # layers through both memories, the remembered ranges published and the points held
    # (keys, places, stamps, odometer) equal after each. Frames 50 ms apart and a 0.5 s
    # horizon: points stamped exactly at its edge; the cap bites in the other.
    names = [lp.name for lp in chair.layers]
    new, ref = ObstacleMemory(names, params), RefMemory(names, params)
    rig = sensor_rig(load_scenario(scenario_name), chair, scale=0.25)
    p = Perception(chair)
    cams = [(r, p.depth_source(CameraModel.from_profile(r.camera), r.camera.name)) for r in rig]
    scan_src = p.scan_source()
    a_min, a_inc, _ = rig[0].scan_angles()
    lidar = chair.lidar
    rng = np.random.default_rng(9)
    route = np.asarray(load_scenario(scenario_name).route, dtype=float)
    pts = np.concatenate(
        [np.linspace(a, b, 20, endpoint=False) for a, b in zip(route[:-1], route[1:], strict=True)]
    )
    for k in range(0, min(len(pts) - 1, 80)):
        d = pts[k + 1] - pts[k]
        pose = Pose2D(pts[k][0], pts[k][1], math.atan2(d[1], d[0]))
        for r, src in cams:
            src.update(r.depth_mm(pose, rng), k)
        scan = ScanInput(
            rig[0].scan(pose, rng), a_min, a_inc, lidar.range_min, lidar.range_max, lidar.mount
        )
        scan_src.update(scan, k)
        layers = p.fuse([src for _, src in cams] + [scan_src], stamp_ns=k * 50_000_000)
        got, want = remember_frame(new, pose, layers), remember_frame(ref, pose, layers)
        for lg, lw in zip(got.layers, want.layers, strict=True):
            for f in ("remembered", "remembered_drop"):
                assert same(getattr(lg, f), getattr(lw, f)), f"frame {k}: {lg.name}.{f}"
        assert_same_memory(new, ref, f"frame {k}")
    assert new.cleared > 0 and new.expired > 0 and len(new) > 0
    if params.cap < MemoryParams().cap:
        assert new.dropped > 0 and len(new._layers[DROP].keys) > 0
    known = np.array([[1.0, 0.2], [1.01, 0.21], [np.nan, 1.0], [-3.0, 2.5]])
    new.add("legs", known, 1)
    ref.add("legs", known, 1)
    assert_same_memory(new, ref, "add")


def test_bearings_fall_in_numpy_arctan2s_bins() -> None:
    """core._bearings (kernels.bearings, numpy's arctan2 near the edges) against numpy's
    arctan2: the same bin for every valid point, those a hair from a bin's edge, on the
    axes, at the wrap and at the origin included (issue 16)."""
    from services.perception.core import _bearings

    rng = np.random.default_rng(8)
    bins = 180
    pi, scale = F32(math.pi), F32(bins / (2.0 * math.pi))
    n = 400_000
    x = rng.uniform(-4.0, 4.0, n).astype(np.float32)
    y = rng.uniform(-4.0, 4.0, n).astype(np.float32)
    edge = rng.integers(0, bins + 1, n // 2) * (2.0 * math.pi / bins) - math.pi
    edge += rng.normal(0.0, 3e-7, n // 2) * rng.integers(0, 2, n // 2)
    r = rng.uniform(0.05, 4.0, n // 2)
    x[: n // 2], y[: n // 2] = (
        (r * np.cos(edge)).astype(np.float32),
        (r * np.sin(edge)).astype(np.float32),
    )
    x[-300:-100], y[-200:] = 0.0, 0.0
    x[-50:] = -0.0
    valid = rng.uniform(0.0, 1.0, n) < 0.9

    def bin_of(a: np.ndarray) -> np.ndarray:
        b = ((a + pi) * scale).astype(np.intp)
        return np.where(b >= bins, 0, b)

    got = bin_of(_bearings(x, y, valid, pi, scale, bins))
    want = bin_of(np.arctan2(y, x))
    np.testing.assert_array_equal(got[valid], want[valid])


def test_depth_points_bearings_is_depth_points_then_bearings() -> None:
    """kernels.depth_points_bearings (a depth frame's one call) against depth_points and
    then bearings: the same arrays, bit for bit, on rendered frames and on noise."""
    from services.perception.core import BEARING_SLACK, _grid_args

    p = Perception(CHAIR)
    r = sensor_rig(load_scenario("clutter"), CHAIR, scale=0.25)[0]
    cam = CameraModel.from_profile(r.camera)
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 6000, (cam.height, cam.width)).astype(np.uint16)]
    frames += [r.depth_mm(pose, rng) for pose in poses_along("clutter", 6, rng)]
    for image in frames:
        args = _grid_args(image, cam, p.params.despeckle, p.params.downsample)
        x, y, z, d, valid = kernels.depth_points(*args)
        angle, ask = kernels.bearings(x, y, valid, p._pi, p._bin_scale, p.bins, BEARING_SLACK)
        got = kernels.depth_points_bearings(*args, p._pi, p._bin_scale, p.bins, BEARING_SLACK)
        for a, b in zip(got, (x, y, z, d, valid, angle, ask), strict=True):
            assert same(a, b)
