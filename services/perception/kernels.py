"""Perception's per-frame loops, compiled (numba): one pass over a frame's pixels or beams.

A frame is a few thousand pixels and a few hundred beams, so the numpy expressions these
replace spent their time in the calls, not in the arithmetic. Each kernel computes what
they did, bit for bit (tests/test_perception_kernels.py holds the numpy reference):

- float32 arithmetic in the same order, each step rounded to float32 (numba fuses no
  multiply-add unless asked to);
- a threshold compared with float32 values is float32, as numpy 2 does with a Python
  float (NEP 50): the callers pass `np.float32` scalars;
- every reduction is a min, a max or an or, whose result does not depend on the order;
- the bearing atan2 stays numpy's: `np.arctan2` on float32 may run SIMD code that
  differs from libm's atan2f in the last bit, and a bin edge is that sharp. The caller
  computes it between the kernels and hands it in; for a depth frame's points only
  near a bin's edge (`bearings`: elsewhere a float64 series puts the point in the bin
  numpy's would, with a margin far past either's error).

Compiled with explicit signatures when this module is imported, and cached on disk by
numba (`__pycache__`): nothing is compiled on a frame. `compile_seconds` says how long
the import took to compile or load them.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from numba import types as nt

_t0 = time.perf_counter()

f4, i8, u2, b1 = nt.float32, nt.intp, nt.uint16, nt.boolean
F1, F2, F3 = (nt.Array(f4, n, "C") for n in (1, 2, 3))
I1, I2 = nt.Array(i8, 1, "C"), nt.Array(i8, 2, "C")
B1 = nt.Array(b1, 1, "C")
U1, U2 = nt.Array(u2, 1, "C"), nt.Array(u2, 2, "C")
F8 = nt.Array(nt.float64, 1, "C")
U4 = nt.Array(nt.uint32, 1, "C")  # pair indices: unsigned, so no wraparound test per read
i64, f8 = nt.int64, nt.float64
L1, B2 = nt.Array(i64, 1, "C"), nt.Array(b1, 2, "C")
# what comes off the bus is read-only (a buffer): the kernels that read frames take both
F1r, U1r, U2r = (nt.Array(t, n, "C", readonly=True) for t, n in ((f4, 1), (u2, 1), (u2, 2)))

_INF = np.float32(np.inf)
_NAN = np.float32(np.nan)
_ZERO, _ONE, _NEG1 = np.float32(0.0), np.float32(1.0), np.float32(-1.0)
_MM = np.float32(0.001)


@numba.njit(cache=True)
def _min(a, b):  # np.minimum: NaN wins
    return a if (a < b or a != a) else b


@numba.njit(cache=True)
def _max(a, b):  # np.maximum: NaN wins
    return a if (a > b or a != a) else b


@numba.njit(cache=True)
def _bin(angle, pi, scale, bins):
    """The bin of a bearing (numpy's arctan2): bin i covers [-pi + i inc, -pi + (i+1) inc),
    scale = 1/inc, and +pi is -pi."""
    b = int((angle + pi) * scale)
    return 0 if b >= bins else b


@numba.njit(cache=True)
def _band_of(z, lo, hi):
    """The layer whose band [lo, hi) holds z, of ordered disjoint bands; -1 none: the
    last band starting at or below z, as np.searchsorted finds it. Without branches on z
    (they would be mispredicted half the time: points' heights are all over the bands)."""
    k = -1
    for j in range(lo.size):
        k += lo[j] <= z
    k = max(k, 0)
    return k if (z >= lo[k]) & (z < hi[k]) else -1


@numba.njit(cache=True)
def _in_footprint(x, y, edges, e0, e1, m2):
    """Whether a point is inside a `core._Footprint` (crossing number) or within its margin
    (m2: margin squared) of the outline; the margin only looked at outside."""
    inside = False
    for e in range(e0, e1):
        y1, y2 = edges[1, e], edges[3, e]
        if (y1 > y) != (y2 > y) and x < edges[0, e] + (y - y1) * edges[4, e]:
            inside = not inside
    if inside or not m2 > _ZERO:
        return inside
    for e in range(e0, e1):
        x1, y1 = edges[0, e], edges[1, e]
        ex, ey = edges[2, e] - x1, edges[3, e] - y1
        t = ((x - x1) * ex + (y - y1) * ey) * edges[5, e]
        if t < _ZERO:
            t = _ZERO
        elif t > _ONE:
            t = _ONE
        dx, dy = x - (x1 + t * ex), y - (y1 + t * ey)
        if dx * dx + dy * dy <= m2:
            return True
    return False


@numba.njit(cache=True)
def _is_chair(x, y, z, solid_f, solid_i, edges, m2):
    """`core.SelfFilter.mask` of one point already within the filter's radius."""
    for s in range(solid_f.shape[0]):
        if not (z >= solid_f[s, 0] and z <= solid_f[s, 1]):
            continue
        if solid_i[s, 0] == 1:  # a circle: centre, radius squared
            dx, dy = x - solid_f[s, 2], y - solid_f[s, 3]
            if dx * dx + dy * dy <= solid_f[s, 4]:
                return True
        elif (
            x >= solid_f[s, 2]
            and x <= solid_f[s, 3]
            and y >= solid_f[s, 4]
            and y <= solid_f[s, 5]
            and _in_footprint(x, y, edges, solid_i[s, 1], solid_i[s, 2], m2)
        ):
            return True
    return False


@numba.njit((F1, F1, F1, F1, F2, I2, F2, f4, f4), cache=True)
def chair_mask(x, y, z, r, solid_f, solid_i, edges, m2, radius):
    """Which points are the chair (`core.SelfFilter.mask`)."""
    out = np.zeros(x.size, dtype=np.bool_)
    for i in range(x.size):
        if r[i] <= radius:
            out[i] = _is_chair(x[i], y[i], z[i], solid_f, solid_i, edges, m2)
    return out


@numba.njit(cache=True)
def _observe(t_ray, ray, start, pf, nan_pairs, cells):
    """`core.RayBands.observe` on flat (band, bin) cells: per pair, seen near when its ray
    went as far as t_need (pf[0]), whole when as far as t1 (pf[1]). Cell k's pairs are
    start[k]:start[k + 1] (sorted by cell), reduced in registers with a plain min and
    max, which LLVM keeps branch-free (the pairs fire at random: branches mispredict),
    in the same order as the NaN-aware np.minimum / np.maximum of one pair at a time.
    That differs only when a pair's near or far is NaN: such a pair (`nan_pairs`: pair,
    cell; none from finite geometry) that fires makes its cell NaN, as np.minimum did."""
    near = np.empty(cells, dtype=np.float32)
    far = np.empty(cells, dtype=np.float32)
    t_need, t1, p_near, p_far = pf[0], pf[1], pf[2], pf[3]
    ninf = -_INF
    for k in range(cells):
        a, c = _INF, ninf
        for p in range(start[k], start[k + 1]):
            te = t_ray[ray[p]]
            v = p_near[p] if te >= t_need[p] else _INF
            w = p_far[p] if te >= t1[p] else ninf
            a = v if v < a else a
            c = w if w > c else c
        near[k], far[k] = a, c
    for j in range(nan_pairs.shape[1]):
        p, k = nan_pairs[0, j], nan_pairs[1, j]
        te = t_ray[ray[p]]
        if te >= t_need[p] and p_near[p] != p_near[p]:
            near[k] = p_near[p]
        if te >= t1[p] and p_far[p] != p_far[p]:
            far[k] = p_far[p]
    return near, far


@numba.njit((F1, U4, U4, F2, I2, i8), cache=True)
def observe(t_ray, ray, start, pf, nan_pairs, cells):
    return _observe(t_ray, ray, start, pf, nan_pairs, cells)


@numba.njit(cache=True)
def _depth_points(mm, step, lo, hi, dx, dy, dz, tx, ty, tz):
    """`depth_points`' loop (shared with `depth_points_bearings`)."""
    h, w = mm.shape
    hk, wk = (h + step - 1) // step, (w + step - 1) // step
    n = hk * wk
    if n != dx.size:
        raise ValueError("depth_points: the rays do not match the image")
    x = np.empty(n, dtype=np.float32)
    y = np.empty(n, dtype=np.float32)
    z = np.empty(n, dtype=np.float32)
    d = np.empty(n, dtype=np.float32)
    valid = np.empty(n, dtype=np.bool_)
    for row in range(hk):
        line = mm[row * step]
        for col in range(wk):
            i = row * wk + col
            m = np.int64(line[col * step])
            di = np.float32(m) * _MM
            valid[i] = (m >= lo) & (m <= hi)
            d[i] = di
            x[i] = tx + di * dx[i]
            y[i] = ty + di * dy[i]
            z[i] = tz + di * dz[i]
    return x, y, z, d, valid


@numba.njit(
    (F1, F1, F1, F1, B1, F1, I1)  # x y z d valid angle vis
    + (F2, I2, F2, f4, f4)  # solid_f solid_i edges m2 radius
    + (U4, U4, F2, I2)  # pairs: ray start pf nan_pairs
    + (F1, F1, F1)  # layer_lo layer_hi outline (flat)
    + (f4, f4, f4, f4, f4, f4, f4, f4, f4, f4),  # pi scale floor lift max_range drop tx ty tz cell
    cache=True,
)
def depth_frame(
    x,
    y,
    z,
    d,
    valid,
    angle,
    vis,
    solid_f,
    solid_i,
    edges,
    m2,
    radius,
    ray,
    start,
    pf,
    nan_pairs,
    layer_lo,
    layer_hi,
    outline,
    pi,
    scale,
    floor,
    lift,
    max_range,
    drop_threshold,
    tx,
    ty,
    tz,
    cell,
):
    """One depth frame's part (`core.Perception._fuse_depth`): per layer and bin the
    nearest obstacle, the band seen near and far, the floor's drop; the rays' crossing
    of z = 0 (ex, ey) for each deep floor point, whose bins need numpy's arctan2; and
    per bin and `cell` of range the floor seen level there with nothing deep beside it
    (bins, cells), what may forget a remembered drop edge."""
    n = x.size
    nl = layer_lo.size
    nb = outline.size // nl
    r = np.empty(n, dtype=np.float32)
    b = np.empty(n, dtype=np.intp)
    for i in range(n):
        xi, yi, zi = x[i], y[i], z[i]
        ri = np.sqrt(xi * xi + yi * yi)
        r[i] = ri
        if not valid[i]:
            b[i] = nb  # the sentinel: not counted
            continue
        # below the floor clearance a return is floor, whoever's it is: not looked at
        if zi >= lift and ri <= radius and _is_chair(xi, yi, zi, solid_f, solid_i, edges, m2):
            b[i] = nb
        else:
            b[i] = _bin(angle[i], pi, scale, nb)
    # what the camera saw: each visibility ray up to its return; no return, nothing
    t_ray = np.empty(vis.size, dtype=np.float32)
    for j in range(vis.size):
        t_ray[j] = d[vis[j]] if valid[vis[j]] else _NEG1
    near, far = _observe(t_ray, ray, start, pf, nan_pairs, nl * nb)
    seen_near = np.full((nl + 1) * nb, _INF, dtype=np.float32)
    seen_far = np.full((nl + 1) * nb, -_INF, dtype=np.float32)
    seen_near[: nl * nb] = near
    seen_far[: nl * nb] = far
    # a ray saw the band its return lies in up to the return (beyond the chair)
    for j in range(vis.size):
        i = vis[j]
        if valid[i] and b[i] < nb:
            k = _band_of(z[i], layer_lo, layer_hi)
            if k >= 0:
                c = k * nb + b[i]
                if r[i] >= outline[c]:
                    seen_far[c] = _max(seen_far[c], _min(r[i], max_range))
    # obstacles: in a band, above the floor, within reach; the floor below the clearance
    nearest = np.full((nl + 1) * nb, _INF, dtype=np.float32)
    fd = np.zeros(nb, dtype=np.float32)
    floor_seen = np.zeros(nb, dtype=np.bool_)
    deep = np.empty(n, dtype=np.intp)
    nd = 0
    cells = int(max_range / cell) + 1
    floor_at = np.zeros(nb * cells, dtype=np.uint8)  # 1: level floor seen there, 2: deep
    for i in range(n):
        bi = b[i]
        if bi >= nb or not (r[i] <= max_range):
            continue
        zi = z[i]
        if zi >= floor:
            for k in range(nl):
                if zi >= layer_lo[k] and zi < layer_hi[k]:
                    c = k * nb + bi
                    nearest[c] = _min(nearest[c], r[i])
        elif zi < floor:
            floor_seen[bi] = True
            drop = -zi
            at = bi * cells + int(r[i] / cell)
            if drop > drop_threshold:
                fd[bi] = _max(fd[bi], drop)
                deep[nd] = i
                nd += 1
                floor_at[at] |= 2
            else:
                floor_at[at] |= 1
    level = (floor_at == 1).reshape(nb, cells)
    floor_drop = np.full(nb, _NAN, dtype=np.float32)
    for bi in range(nb):
        if floor_seen[bi]:
            floor_drop[bi] = fd[bi]
    # the edge of a drop: where the ray to a deep point crosses z = 0
    ex = np.empty(nd, dtype=np.float32)
    ey = np.empty(nd, dtype=np.float32)
    for j in range(nd):
        i = deep[j]
        f = tz / (tz - z[i])
        ex[j] = tx + f * (x[i] - tx)
        ey[j] = ty + f * (y[i] - ty)
    return (
        nearest.reshape(nl + 1, nb),
        seen_near.reshape(nl + 1, nb),
        seen_far.reshape(nl + 1, nb),
        floor_drop,
        ex,
        ey,
        level,
    )


@numba.njit(cache=True)
def _atan2_series(y, x):
    """atan2 in float64 within 3e-9 rad (an odd series to z^17 on |z| <= tan(pi/8), after
    the octant reduction); NaN where numpy's own must decide (both 0, not finite)."""
    ax, ay = abs(x), abs(y)
    big, small = max(ax, ay), min(ax, ay)
    if not (big > 0.0 and big < math.inf):
        return math.nan
    t = small / big  # [0, 1]
    base = 0.0
    if t > 0.41421356237309503:  # tan(pi/8): atan t = pi/4 + atan((t - 1)/(t + 1))
        base = math.pi / 4.0
        t = (t - 1.0) / (t + 1.0)
    s = t * t
    p = 1.0 / 15.0 - s * (1.0 / 17.0)
    p = 1.0 / 13.0 - s * p
    p = 1.0 / 11.0 - s * p
    p = 1.0 / 9.0 - s * p
    p = 1.0 / 7.0 - s * p
    p = 1.0 / 5.0 - s * p
    p = 1.0 / 3.0 - s * p
    a = base + t * (1.0 - s * p)
    if ay > ax:
        a = math.pi / 2.0 - a
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


@numba.njit(cache=True)
def _bearings(x, y, valid, pi, scale, bins, slack):
    """Bearings of the valid points (0 elsewhere, never read) that fall in the same bin as
    numpy's arctan2 (`_bin`), and the points whose numpy's arctan2 must decide: a bearing
    within `slack` rad of a bin's edge (or of the wrap at pi), or none here. Each kept
    bearing b has its whole interval [b - slack, b + slack] in one bin, and numpy's float32
    arctan2 lies within it (its error and this series' are far below slack)."""
    n = x.size
    out = np.zeros(n, dtype=np.float32)
    ask = np.empty(n, dtype=np.intp)
    k = 0
    for i in range(n):
        if not valid[i]:
            continue
        a = _atan2_series(np.float64(y[i]), np.float64(x[i]))
        lo, hi = np.float32(a - slack), np.float32(a + slack)
        b_lo, b_hi = int((lo + pi) * scale), int((hi + pi) * scale)
        if a == a and b_lo == b_hi and b_hi < bins:
            out[i] = np.float32(a)
        else:
            ask[k] = i
            k += 1
    return out, ask[:k]


@numba.njit((F1, F1, B1, f4, f4, i8, f8), cache=True)
def bearings(x, y, valid, pi, scale, bins, slack):
    """`_bearings` (core._bearings)."""
    return _bearings(x, y, valid, pi, scale, bins, slack)


@numba.njit([(mm, i8, i8, i8, F1, F1, F1, f4, f4, f4) for mm in (U2, U2r)], cache=True)
def depth_points(mm, step, lo, hi, dx, dy, dz, tx, ty, tz):
    """Every `step`-th pixel of a 16UC1 image (mm) as body-frame x, y, z, its depth d (m),
    and whether it is valid (lo <= mm <= hi): `core._depth_grid`."""
    return _depth_points(mm, step, lo, hi, dx, dy, dz, tx, ty, tz)


@numba.njit(
    [(mm, i8, i8, i8, F1, F1, F1, f4, f4, f4, f4, f4, i8, f8) for mm in (U2, U2r)], cache=True
)
def depth_points_bearings(mm, step, lo, hi, dx, dy, dz, tx, ty, tz, pi, scale, bins, slack):
    """`depth_points` then `bearings` of its points, in one call (a depth frame's, in
    `core.Perception._fuse_depth`): x, y, z, d, valid, the bearings and the points whose
    numpy's arctan2 must decide."""
    x, y, z, d, valid = _depth_points(mm, step, lo, hi, dx, dy, dz, tx, ty, tz)
    angle, ask = _bearings(x, y, valid, pi, scale, bins, slack)
    return x, y, z, d, valid, angle, ask


@numba.njit((F1, F1, F1, f4, f4, i8), cache=True)
def drop_edges(ex, ey, angle, pi, scale, bins):
    """The nearest drop edge per bin (NaN: none), from the edge points and their bearings."""
    out = np.full(bins, _NAN, dtype=np.float32)
    for j in range(ex.size):
        b = _bin(angle[j], pi, scale, bins)
        v = np.sqrt(ex[j] * ex[j] + ey[j] * ey[j])
        if v < out[b] or out[b] != out[b]:  # np.fmin: NaN loses
            out[b] = v
    return out


@numba.njit([(r, f4, f4, F2, f4, f4, f4) for r in (F1, F1r)], cache=True)
def scan_returns(ranges, range_min, range_max, dirs, ox, oy, oz):
    """How far each beam saw (its return; range_max when free; -1 nothing), and its
    returns: beam index, range, body-frame x, y, z (`core.Perception._fuse_scan`)."""
    m = ranges.size
    t_end = np.empty(m, dtype=np.float32)
    idx = np.empty(m, dtype=np.intp)
    k = 0
    for i in range(m):
        v = ranges[i]
        if v > _ZERO and v >= range_min and v < range_max:
            t_end[i] = v
            idx[k] = i
            k += 1
        elif v >= range_max:
            t_end[i] = range_max
        else:
            t_end[i] = _NEG1
    idx = idx[:k].copy()
    rr = np.empty(k, dtype=np.float32)
    x = np.empty(k, dtype=np.float32)
    y = np.empty(k, dtype=np.float32)
    z = np.empty(k, dtype=np.float32)
    for j in range(k):
        v = ranges[idx[j]]
        rr[j] = v
        x[j] = ox + v * dirs[0, idx[j]]
        y[j] = oy + v * dirs[1, idx[j]]
        z[j] = oz + v * dirs[2, idx[j]]
    return t_end, idx, rr, x, y, z


@numba.njit(
    (F1, I1, U4, U4, F2, I2)  # t_end vis ray start pf nan_pairs
    + (I1, F1, F1, F1, F1, F1, F1, F1)  # idx rr x y z angle chair housing
    + (F1, F1, F8, F8, F1)  # band_lo band_hi band_lo64 band_hi64 outline
    + (i8, f4, f4, f4, f4),  # layers pi scale floor max_range
    cache=True,
)
def scan_frame(
    t_end,
    vis,
    ray,
    start,
    pf,
    nan_pairs,
    idx,
    rr,
    x,
    y,
    z,
    angle,
    chair,
    housing,
    band_lo,
    band_hi,
    band_lo64,
    band_hi64,
    outline,
    nl,
    pi,
    scale,
    floor,
    max_range,
):
    """One scan's part: per band row (the layers, then the scan slice) and bin the nearest
    return, the band seen near and far (`core.Perception._fuse_scan`); and the returns
    that are obstacles in the scan slice, (K, 2) float64 body-frame x, y in beam order
    (the memory's alignment takes them as they are)."""
    rows = band_lo.size
    nb = outline.size // rows
    t_ray = np.empty(vis.size, dtype=np.float32)
    for j in range(vis.size):
        t_ray[j] = t_end[vis[j]]
    seen_near, seen_far = _observe(t_ray, ray, start, pf, nan_pairs, rows * nb)
    nearest = np.full(rows * nb, _INF, dtype=np.float32)
    # the band rows the returns reach at all (float64, as `_rows_of` takes them)
    zlo, zhi = math.inf, -math.inf
    for j in range(z.size):
        zlo = min(zlo, np.float64(z[j]))
        zhi = max(zhi, np.float64(z[j]))
    wanted = np.zeros(rows, dtype=np.bool_)
    for k in range(rows):
        wanted[k] = zlo < band_hi64[k] and zhi >= band_lo64[k]
    # `_returns_seen` keeps to the wanted layers only when fewer rows than layers are
    wanted_layers = wanted[:nl].copy()
    if wanted.sum() >= nl:
        wanted_layers[:] = wanted[:nl].any()
    layer_lo, layer_hi = band_lo[:nl], band_hi[:nl]
    in_slice = np.zeros(z.size, dtype=np.bool_)
    ns = 0
    for j in range(z.size):
        zj, i = z[j], idx[j]
        rj = np.sqrt(x[j] * x[j] + y[j] * y[j])
        b = _bin(angle[j], pi, scale, nb)
        # the chair: as far as the chair along its beam, or inside the LIDAR's housing
        ok = rr[j] < chair[i] and rr[j] > housing[i] and zj >= floor and rj <= max_range
        in_slice[j] = ok and wanted[nl] and zj >= band_lo[nl] and zj < band_hi[nl]
        ns += in_slice[j]
        for k in range(rows):
            if ok and wanted[k] and zj >= band_lo[k] and zj < band_hi[k]:
                c = k * nb + b
                nearest[c] = _min(nearest[c], rj)
        # every return: its ray saw its band up to it (beyond the chair)
        k = _band_of(zj, layer_lo, layer_hi)
        if k >= 0 and wanted_layers[k]:
            c = k * nb + b
            if rj >= outline[c]:
                seen_far[c] = _max(seen_far[c], _min(rj, max_range))
        if wanted[nl] and zj >= band_lo[nl] and zj < band_hi[nl]:
            c = nl * nb + b
            if rj >= outline[c]:
                seen_far[c] = _max(seen_far[c], _min(rj, max_range))
    returns = np.empty((ns, 2), dtype=np.float64)
    m = 0
    for j in range(z.size):
        if in_slice[j]:
            returns[m, 0], returns[m, 1] = x[j], y[j]
            m += 1
    return (
        nearest.reshape(rows, nb),
        seen_near.reshape(rows, nb),
        seen_far.reshape(rows, nb),
        returns,
    )


@numba.njit([(im, I1, f4, f4) for im in (U1, U1r)], cache=True)
def pixel_reach(image, pixels, range_min, range_max):
    """How far each of the whole-band view's rays went: its 16UC1 pixel in metres, -1 out
    of range (`core.DepthSource.part`)."""
    out = np.empty(pixels.size, dtype=np.float32)
    for j in range(pixels.size):
        m = np.float32(image[pixels[j]]) * _MM
        out[j] = m if (m >= range_min and m <= range_max) else _NEG1
    return out


@numba.njit((F1, I1, I1, F1, i8, i8), cache=True)
def whole_seen(t_end, starts, slot, need, bands, cells):
    """`wholeview.WholeView.seen`: a (band, side, cell) slot is reached when one of its
    samples' rays went as far as the sample (`need`); a cell is seen whole when both
    sides of its band were reached. Ray r's samples are starts[r]:starts[r + 1], nearest
    first, so the ray reaches those before the first it does not."""
    marks = np.zeros(bands * 2 * cells, dtype=np.bool_)
    for r in range(t_end.size):
        t = t_end[r]
        for s in range(starts[r], starts[r + 1]):
            if not (t >= need[s]):
                break
            marks[slot[s]] = True
    out = np.empty(bands * cells, dtype=np.bool_)
    for k in range(bands):
        for c in range(cells):
            out[k * cells + c] = marks[(2 * k) * cells + c] & marks[(2 * k + 1) * cells + c]
    return out.reshape(bands, cells)


@numba.njit((i8, i8), cache=True)
def fuse_start(rows, bins):
    """The fusion's accumulators: (nearest, near, far) per band row and bin (inf, inf,
    -inf), and (floor_drop, drop_range) per bin (NaN)."""
    acc = np.empty((3, rows, bins), dtype=np.float32)
    acc[0] = _INF
    acc[1] = _INF
    acc[2] = -_INF
    return acc, np.full((2, bins), _NAN, dtype=np.float32)


@numba.njit((F3, F2, F2, F2, F2, F1, F1), cache=True)
def fuse_part(acc, floor, nearest, near, far, floor_drop, drop_range):
    """One source's part into the accumulators: min, min, max per row and bin; fmax of
    the floor's drop and fmin of the drop edges (size 0: the part has none)."""
    rows, bins = nearest.shape
    for k in range(rows):
        for b in range(bins):
            acc[0, k, b] = _min(acc[0, k, b], nearest[k, b])
            acc[1, k, b] = _min(acc[1, k, b], near[k, b])
            acc[2, k, b] = _max(acc[2, k, b], far[k, b])
    for b in range(floor_drop.size):
        v = floor_drop[b]
        if v > floor[0, b] or floor[0, b] != floor[0, b]:  # np.fmax: NaN loses
            floor[0, b] = v
    for b in range(drop_range.size):
        v = drop_range[b]
        if v < floor[1, b] or floor[1, b] != floor[1, b]:  # np.fmin
            floor[1, b] = v


@numba.njit((F3, F2), cache=True)
def fuse_rows(acc, near_limit):
    """The fused rows, in place: an obstacle seen was seen (its range inside what was
    seen); ranges NaN where nothing was seen and the band next to the chair was not
    either; seen_from and seen_to NaN where the band was not seen at all."""
    rows, bins = near_limit.shape
    ranges = np.empty((rows, bins), dtype=np.float32)
    for k in range(rows):
        for b in range(bins):
            nearest, near, far = acc[0, k, b], acc[1, k, b], acc[2, k, b]
            hit = nearest < _INF
            near = _min(near, nearest)
            far = _max(far, nearest if hit else -_INF)
            far = _max(far, near)
            ranges[k, b] = nearest if (hit or near <= near_limit[k, b]) else _NAN
            if near == _INF:
                near, far = _NAN, _NAN
            acc[1, k, b], acc[2, k, b] = near, far
    return ranges


# --- the obstacle memory (memory.py): its points per layer, sorted by cell key -----------


@numba.njit((F8, F8, f8, f8, f8, f8), cache=True)
def memory_body(x, y, px, py, c, s):
    """Odometry-frame points in the body frame at a pose (x, y, cos yaw, sin yaw), and
    their range from f1: `ObstacleMemory._clear_seen_free` and `points`."""
    bx = np.empty(x.size)
    by = np.empty(x.size)
    r = np.empty(x.size)
    for i in range(x.size):
        dx, dy = x[i] - px, y[i] - py
        bx[i] = c * dx + s * dy
        by[i] = c * dy - s * dx
        r[i] = math.hypot(bx[i], by[i])
    return bx, by, r


@numba.njit((F8, F8, F8, F8, f8), cache=True)
def nearest_pairs(lx, ly, mx, my, gate):
    """`ObstacleMemory._align`: for each live point the nearest remembered one within
    `gate` (index, squared distance; -1 and inf when there is none), the remembered
    points bucketed on `gate` squares so that each live point looks in its 3 x 3."""
    idx = np.full(lx.size, -1, dtype=np.int64)
    d2 = np.full(lx.size, np.inf)
    n = mx.size
    if n == 0 or lx.size == 0:
        return idx, d2
    x0, y0 = mx.min(), my.min()
    nx = int((mx.max() - x0) / gate) + 1
    ny = int((my.max() - y0) / gate) + 1
    head = np.full(nx * ny, -1, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    for j in range(n):
        c = int((mx[j] - x0) / gate) * ny + int((my[j] - y0) / gate)
        nxt[j] = head[c]
        head[c] = j
    g2 = gate * gate
    for i in range(lx.size):
        cx = int(math.floor((lx[i] - x0) / gate))
        cy = int(math.floor((ly[i] - y0) / gate))
        for ax in range(cx - 1, cx + 2):
            if ax < 0 or ax >= nx:
                continue
            for ay in range(cy - 1, cy + 2):
                if ay < 0 or ay >= ny:
                    continue
                j = head[ax * ny + ay]
                while j >= 0:
                    dx, dy = mx[j] - lx[i], my[j] - ly[i]
                    d = dx * dx + dy * dy
                    if d <= g2 and d < d2[i]:
                        d2[i] = d
                        idx[i] = j
                    j = nxt[j]
    return idx, d2


@numba.njit(cache=True)
def _compact(keep, keys, x, y, t, m):
    n = 0
    for i in range(keep.size):
        n += keep[i]
    k2, t2 = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    x2, y2, m2 = np.empty(n), np.empty(n), np.empty(n)
    j = 0
    for i in range(keep.size):
        if keep[i]:
            k2[j], x2[j], y2[j], t2[j], m2[j] = keys[i], x[i], y[i], t[i], m[i]
            j += 1
    return k2, x2, y2, t2, m2


@numba.njit((L1, F8, F8, L1, F8, F8, F8, f8, f8, F8, F8, f8, B2, i8, f8), cache=True)
def memory_clear(keys, x, y, t, m, r, angle, angle_min, inc, lo, hi, tol, whole, k, cell):
    """`ObstacleMemory._clear_seen_free`: forget the points (range r, bearing `angle` from
    numpy's arctan2) that lie in the interval their bin was seen free over, tol inside
    it, or where the band was seen whole (`whole`, (bins, cells); 0 x 0: none) in every
    cell within k of theirs. The points kept, and how many were forgotten."""
    n = lo.size
    cells = whole.shape[1]
    keep = np.empty(keys.size, dtype=np.bool_)
    for i in range(keys.size):
        b = int((angle[i] - angle_min) / inc) % n
        seen = (r[i] >= lo[b] + tol) & (r[i] < hi[b] - tol)  # NaN: no
        if whole.shape[0]:
            at = int(r[i] / cell)
            around = True
            for j in range(-k, k + 1):
                cj = at + j
                around &= (cj >= 0) and (cj < cells) and whole[b, cj]
            seen |= around
        keep[i] = not seen
    out = _compact(keep, keys, x, y, t, m)
    return out, keys.size - out[0].size


@numba.njit((F8, F8, F8, f8, f8, f8, f8), cache=True)
def memory_sightings(ranges, cos_b, sin_b, px, py, c, s):
    """`ObstacleMemory._remember`: each bin's obstacle (a finite range > 0, at the bin's
    bearing) in the odometry frame at the pose (x, y, cos yaw, sin yaw)."""
    x, y = np.empty(ranges.size), np.empty(ranges.size)
    n = 0
    for i in range(ranges.size):
        v = ranges[i]
        if np.isfinite(v) and v > 0.0:
            bx, by = v * cos_b[i], v * sin_b[i]
            x[n] = px + c * bx - s * by
            y[n] = py + s * bx + c * by
            n += 1
    return x[:n], y[:n]


@numba.njit((L1, F8, F8, L1, F8, F8, F8, i8, f8, f8), cache=True)
def memory_insert(keys, x, y, t, m, nx, ny, stamp, odo, cell):
    """`ObstacleMemory._insert`: new points, one per cell (the first of a cell), into a
    layer's points sorted by cell key; a cell already held is moved to the new point and
    stamped (`stamp`, the odometer `odo`). The merged points."""
    n = nx.size
    nk = np.empty(n, dtype=np.int64)
    for i in range(n):
        ix = np.int64(np.floor(nx[i] / cell)) + (1 << 31)
        iy = np.int64(np.floor(ny[i] / cell)) + (1 << 31)
        nk[i] = (ix << 32) | iy
    order = np.argsort(nk, kind="mergesort")  # stable: the first of a cell leads
    size = keys.size
    out_k, out_t = np.empty(size + n, dtype=np.int64), np.empty(size + n, dtype=np.int64)
    out_x, out_y, out_m = np.empty(size + n), np.empty(size + n), np.empty(size + n)
    i = 0  # into the old points
    o = 0  # into the merged
    for q in range(n):
        j = order[q]
        key = nk[j]
        if q and key == nk[order[q - 1]]:
            continue
        while i < size and keys[i] < key:
            out_k[o], out_x[o], out_y[o], out_t[o], out_m[o] = keys[i], x[i], y[i], t[i], m[i]
            i += 1
            o += 1
        if i < size and keys[i] == key:
            i += 1  # held: the new sighting takes its place
        out_k[o], out_x[o], out_y[o], out_t[o], out_m[o] = key, nx[j], ny[j], stamp, odo
        o += 1
    while i < size:
        out_k[o], out_x[o], out_y[o], out_t[o], out_m[o] = keys[i], x[i], y[i], t[i], m[i]
        i += 1
        o += 1
    return out_k[:o], out_x[:o], out_y[:o], out_t[:o], out_m[:o]


@numba.njit((L1, F8, F8, L1, F8, i8, f8, f8, f8, f8), cache=True)
def memory_forget(keys, x, y, t, m, oldest, px, py, r2, m_min):
    """`ObstacleMemory._forget` of one layer: the points seen since `oldest`, within
    sqrt(r2) of the pose and since the odometer read m_min; and how many went."""
    keep = np.empty(keys.size, dtype=np.bool_)
    for i in range(keys.size):
        dx, dy = x[i] - px, y[i] - py
        keep[i] = (t[i] >= oldest) & (dx * dx + dy * dy <= r2) & (m[i] >= m_min)
    out = _compact(keep, keys, x, y, t, m)
    return out, keys.size - out[0].size


@numba.njit((F8, F8, f8, f8, i8), cache=True)
def memory_nearest(r, angle, angle_min, inc, bins):
    """`ObstacleMemory.nearest` of one layer: the nearest point's range per bin (bearing
    `angle` from numpy's arctan2), float32, NaN none."""
    out = np.full(bins, np.inf)
    for i in range(r.size):
        b = int(np.floor((angle[i] - angle_min) / inc)) % bins
        out[b] = _min(out[b], r[i])
    res = np.empty(bins, dtype=np.float32)
    for b in range(bins):
        res[b] = _NAN if np.isinf(out[b]) else np.float32(out[b])
    return res


compile_seconds = time.perf_counter() - _t0

__all__ = [
    "chair_mask",
    "compile_seconds",
    "depth_frame",
    "depth_points",
    "depth_points_bearings",
    "drop_edges",
    "fuse_part",
    "fuse_rows",
    "fuse_start",
    "memory_body",
    "nearest_pairs",
    "memory_clear",
    "memory_forget",
    "memory_nearest",
    "memory_insert",
    "memory_sightings",
    "observe",
    "pixel_reach",
    "scan_frame",
    "scan_returns",
    "whole_seen",
]
