"""Compiled inner loops of the sensor renderer (services/sim/raycast.py).

A frame is a few hundred small faces and circles and a scan a few hundred beams: as numpy
calls on small arrays the interpreter's overhead per call dominated. These loops do the
same arithmetic, operation for operation, so the images and scans are bit-identical to
the vectorised numpy renderer they replace (tests/test_raycast_kernels.py keeps it as the
reference): float32 where numpy computed in float32 (and in the same association), the
same NaN rules for maxima and minima, numpy's pairwise summation where a sum decides a
sign. What goes through BLAS or SIMD transcendental functions (the faces' optical normals,
the beam directions) stays in numpy in the caller and is passed in; the view-frustum
culling's products are loops here (they only cull, with a pixel of margin); angles
computed here only pick candidate beams, with a beam of margin either side, and the
exact test decides.

The depth camera's noise is not numpy's: `standard_normal` (and `depth_mm`, in its pass)
draws N(0, 1) from a counter-based ziggurat on splitmix64, one seed a frame from the
trial's generator (tests/test_raycast_noise.py checks it is a standard normal).

Compiled once per machine and cached beside this file (`cache=True`); `warm_up` loads
every kernel (or compiles it) so that a Raycaster pays it at construction, not in its
first frame.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

NEAR = 0.02  # m, near clipping plane of the depth camera (far below any range_min)
GUARD = 1 << 20  # px; projected polygons reaching past this are clipped to the guard band
SMALL_BOX = 1500  # px; boxes smaller than this took the numpy renderer's batch path

_jit = numba.njit(cache=True, error_model="numpy")  # IEEE inf and NaN, not ZeroDivisionError


@_jit
def _max_nan(a: float, b: float) -> float:
    """np.maximum: a >= b or a is NaN ? a : b (NaN propagates)."""
    return a if (a >= b or a != a) else b


@_jit
def _min_nan(a: float, b: float) -> float:
    """np.minimum: a <= b or a is NaN ? a : b."""
    return a if (a <= b or a != a) else b


@_jit
def _fmax(a: float, b: float) -> float:
    """np.fmax: the larger, NaN only if both are."""
    if a != a:
        return b
    return a if (a >= b or b != b) else b


@_jit
def _fmin(a: float, b: float) -> float:
    """np.fmin: the smaller, NaN only if both are."""
    if a != a:
        return b
    return a if (a <= b or b != b) else b


@_jit
def _pairwise_block(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise summation of a[lo:lo + n], n <= 128: eight accumulators."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_jit
def _pairwise_sum(a: np.ndarray, n: int) -> float:
    """numpy's pairwise summation of a[:n] (add.reduce along a contiguous axis): blocks of
    at most 128, halves (multiples of 8) added. Its recursion on an explicit stack: numba
    cannot load a recursive function from its cache."""
    if n <= 128:
        return _pairwise_block(a, 0, n)
    s_lo = np.empty(64, np.int64)
    s_n = np.empty(64, np.int64)
    s_stage = np.zeros(64, np.int64)  # 0: call the left half, 1: the right, 2: add them
    s_left = np.empty(64)
    top = 0
    s_lo[0], s_n[0] = 0, n
    ret = 0.0
    while top >= 0:
        lo, m = s_lo[top], s_n[top]
        if m <= 128:
            ret = _pairwise_block(a, lo, m)
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        stage = s_stage[top]
        s_stage[top] = stage + 1
        if stage == 0:
            top += 1
            s_lo[top], s_n[top], s_stage[top] = lo, half, 0
        elif stage == 1:
            s_left[top] = ret
            top += 1
            s_lo[top], s_n[top], s_stage[top] = lo + half, m - half, 0
        else:
            ret = s_left[top] + ret
            top -= 1
    return ret


# ------------------------------------------------------------------------------ faces


@_jit
def _optical(v: np.ndarray, rot: np.ndarray, t: np.ndarray, out: np.ndarray) -> None:
    """World points (n, 3) in the optical frame, q = R^T (v - t), as raycast's numpy did it
    (element-wise, so a vertex shared by two faces maps to bitwise the same point)."""
    for k in range(v.shape[0]):
        d0 = v[k, 0] - t[0]
        d1 = v[k, 1] - t[1]
        d2 = v[k, 2] - t[2]
        for c in range(3):
            out[k, c] = d0 * rot[0, c] + d1 * rot[1, c] + d2 * rot[2, c]


@_jit
def _culled(q: np.ndarray, frustum: np.ndarray) -> bool:
    """A polygon wholly outside one side plane of the window, or behind the near plane.

    Conservative (the planes have a pixel of margin), so rounding here decides nothing seen.
    """
    n = q.shape[0]
    behind = True
    for k in range(n):
        if not q[k, 2] < NEAR:
            behind = False
    if behind:
        return True
    for p in range(frustum.shape[0]):
        out = True
        for k in range(n):
            d = q[k, 0] * frustum[p, 0] + q[k, 1] * frustum[p, 1] + q[k, 2] * frustum[p, 2]
            if not d < 0.0:
                out = False
                break
        if out:
            return True
    return False


@_jit
def _clip_near(q: np.ndarray, out: np.ndarray) -> int:
    """Sutherland-Hodgman clip of a ring (K, 3) to z >= NEAR into out (2K, 3); its length."""
    k = q.shape[0]
    n = 0
    for i in range(k):
        j = (i + 1) % k
        inside = q[i, 2] >= NEAR
        if inside:
            out[n, 0], out[n, 1], out[n, 2] = q[i, 0], q[i, 1], q[i, 2]
            n += 1
        if inside != (q[j, 2] >= NEAR):
            s = (NEAR - q[i, 2]) / (q[j, 2] - q[i, 2])
            for c in range(3):
                out[n, c] = q[i, c] + s * (q[j, c] - q[i, c])
            n += 1
    return n


@_jit
def _clip_guard(p: np.ndarray, n: int, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, int]:
    """Clip a projected polygon p[:n] to the guard square |x|, |y| <= GUARD, vertex by vertex
    as the numpy renderer did (its padding duplicates included); returns (buffer, length)."""
    src = a
    dst = b
    for i in range(n):
        src[i, 0], src[i, 1] = p[i, 0], p[i, 1]
    g = float(GUARD)
    for step in range(4):
        if n == 0:
            return src, 0
        axis = step // 2
        keep_below = step % 2 == 1
        bound = g if keep_below else -g
        all_in = True
        for i in range(n):
            c = src[i, axis]
            if not (c <= bound if keep_below else c >= bound):
                all_in = False
        if all_in:
            continue
        m = 0
        for i in range(n):
            j = (i + 1) % n
            ci, cj = src[i, axis], src[j, axis]
            in_i = ci <= bound if keep_below else ci >= bound
            in_j = cj <= bound if keep_below else cj >= bound
            if in_i:
                dst[m, 0], dst[m, 1] = src[i, 0], src[i, 1]
                m += 1
            if in_i != in_j:
                s = (bound - ci) / (cj - ci)
                dst[m, 0] = src[i, 0] + s * (src[j, 0] - src[i, 0])
                dst[m, 1] = src[i, 1] + s * (src[j, 1] - src[i, 1])
                m += 1
        src, dst = dst, src
        n = m
    return src, n


@_jit
def face_polygons(
    rings: np.ndarray,
    idx: np.ndarray,
    rot: np.ndarray,
    t: np.ndarray,
    frustum: np.ndarray,
    cam: tuple[float, float, float, float],
    live: tuple[float, float, float, float],
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Project the faces idx of `rings` (F, K, 3) into the image: optical frame, culled,
    clipped at the near plane (and the guard band), pixel boxes clipped to the live window
    live = (x0, y0, x1, y1); cam = (fx, fy, cx, cy).

    Returns (n, face, poly, length, box, sign): the n faces that cover any pixel, in the
    numpy renderer's order (whose BLAS product of their normals must see the same rows), their
    index into `rings`, image polygons poly[j, :length[j]], boxes [x0, y0, x1, y1] (pixel
    ranges [x0, x1) x [y0, y1)) and the sign of their projected area (+1: ccw).
    """
    fx, fy, cx, cy = cam
    lo_x, lo_y, hi_x, hi_y = live
    nf = idx.shape[0]
    kr = rings.shape[1]
    proj = np.empty((nf, 2 * kr, 2))
    plen = np.zeros(nf, np.int64)
    clipped = np.zeros(nf, np.bool_)
    far = np.zeros(nf, np.bool_)
    alive = np.zeros(nf, np.bool_)
    q = np.empty((kr, 3))
    qc = np.empty((2 * kr, 3))
    any_clip = False
    for j in range(nf):
        _optical(rings[idx[j]], rot, t, q)
        if _culled(q, frustum):
            continue
        clip = False
        for k in range(kr):
            if q[k, 2] < NEAR:
                clip = True
        src = q
        n = kr
        if clip:
            any_clip = True
            clipped[j] = True
            n = _clip_near(q, qc)
            src = qc
            if n < 3:
                continue
        for k in range(n):
            x = fx * src[k, 0] / src[k, 2] + cx
            y = fy * src[k, 1] / src[k, 2] + cy
            proj[j, k, 0] = x
            proj[j, k, 1] = y
            if abs(x) > GUARD or abs(y) > GUARD:
                far[j] = True
        plen[j] = n
        alive[j] = True
    # the numpy renderer padded every ring to one length by repeating its last vertex (K, or
    # 2K once any face was clipped); the guard clip works on that padded ring
    base = 2 * kr if any_clip else kr
    width = base
    nfar = 0
    for j in range(nf):
        if alive[j] and far[j]:
            nfar += 1
    cap = 16 * base  # each of the four clips at most doubles a polygon
    guarded = np.empty((max(nfar, 1), cap, 2))
    gslot = np.zeros(nf, np.int64)
    glen = np.zeros(nf, np.int64)
    pad = np.empty((base, 2))
    ga = np.empty((cap, 2))
    gb = np.empty((cap, 2))
    slot = 0
    for j in range(nf):
        if not (alive[j] and far[j]):
            continue
        n = plen[j]
        for k in range(base):
            kk = min(k, n - 1)
            pad[k, 0], pad[k, 1] = proj[j, kk, 0], proj[j, kk, 1]
        res, m = _clip_guard(pad, base, ga, gb)
        for k in range(m):
            guarded[slot, k, 0], guarded[slot, k, 1] = res[k, 0], res[k, 1]
        gslot[j], glen[j] = slot, m
        slot += 1
        width = max(width, m)
        if m < 3:
            alive[j] = False
    # all rings padded to `width`: the area's pairwise sum sees the same terms
    terms = np.empty(width)
    face = np.empty(nf, np.int64)
    poly = np.empty((nf, width, 2))
    length = np.empty(nf, np.int64)
    box = np.empty((nf, 4), np.int64)
    sign = np.empty(nf)
    count = 0
    for cat in range(4):  # unclipped, clipped; then the same beyond the guard band
        for j in range(nf):
            if not alive[j] or far[j] != (cat >= 2) or clipped[j] != (cat % 2 == 1):
                continue
            if far[j]:
                src2 = guarded[gslot[j]]
                n = glen[j]
            else:
                src2 = proj[j]
                n = plen[j]
            x_min, y_min = src2[0, 0], src2[0, 1]
            x_max, y_max = x_min, y_min
            for k in range(n):
                x, y = src2[k, 0], src2[k, 1]
                x_min = min(x_min, x)
                x_max = max(x_max, x)
                y_min = min(y_min, y)
                y_max = max(y_max, y)
            for k in range(width):
                a = min(k, n - 1)
                b = min(k + 1, n - 1) if k + 1 < width else 0
                terms[k] = src2[a, 0] * src2[b, 1] - src2[b, 0] * src2[a, 1]
            area = _pairwise_sum(terms, width)
            bx0 = min(max(np.ceil(x_min), lo_x), hi_x)
            by0 = min(max(np.ceil(y_min), lo_y), hi_y)
            bx1 = min(max(np.floor(x_max) + 1.0, lo_x), hi_x)
            by1 = min(max(np.floor(y_max) + 1.0, lo_y), hi_y)
            if not (bx1 > bx0 and by1 > by0 and area != 0.0):
                continue
            face[count] = idx[j]
            for k in range(n):
                poly[count, k, 0], poly[count, k, 1] = src2[k, 0], src2[k, 1]
            length[count] = n
            box[count, 0], box[count, 1] = int(bx0), int(by0)
            box[count, 2], box[count, 3] = int(bx1), int(by1)
            sign[count] = 1.0 if area > 0.0 else (-1.0 if area < 0.0 else np.nan)  # np.sign
            count += 1
    return count, face, poly, length, box, sign


@_jit
def fill_faces(
    inv: np.ndarray,
    n: int,
    poly: np.ndarray,
    length: np.ndarray,
    box: np.ndarray,
    sign: np.ndarray,
    face: np.ndarray,
    m_opt: np.ndarray,
    face_side: np.ndarray,
    opening: np.ndarray,
    uc: np.ndarray,
    vc: np.ndarray,
) -> None:
    """Maximum of each plane's inverse depth 1/Z = A*uc + B*vc + C into `inv` over the
    pixels whose centre lies inside its polygon (from `face_polygons`, `face` their index
    into the face set). (A, B, C) = m / -face_side[face] with m (n, 3) the optical normals
    (BLAS, the caller's) and face_side (F,) n . t - d, divided here as numpy's broadcast did.

    Faces flagged in `opening` (F,) (the openings of lower floor regions) first set their pixels to 0,
    before any plane is drawn: there the nominal floor is absent and the region's own floor
    and inner step walls, all below z = 0, win. In row v each non-horizontal edge bounds u
    from one side at its line's x(v), evaluated from its lower end, so two faces sharing an
    edge split the pixels identically (no crack).
    """
    kmax = poly.shape[1]
    lox = np.empty(kmax)
    loy = np.empty(kmax)
    slope = np.empty(kmax)
    side = np.empty(kmax)
    for clearing in (True, False):
        for j in range(n):
            if opening[face[j]] != clearing:
                continue
            m = length[j]
            s = sign[j]
            for e in range(m):
                px, py = poly[j, e, 0], poly[j, e, 1]
                e1 = e + 1 if e + 1 < m else 0
                qx, qy = poly[j, e1, 0], poly[j, e1, 1]
                dy = qy - py
                if dy > 0.0:  # the edge's start is its lower end
                    lox[e], loy[e] = px, py
                    slope[e] = (qx - px) / abs(dy)
                else:
                    lox[e], loy[e] = qx, qy
                    slope[e] = (px - qx) / abs(dy)
                side[e] = s * dy  # > 0: bounds u from the right
            x0, y0, x1, y1 = box[j, 0], box[j, 1], box[j, 2], box[j, 3]
            small = (x1 - x0) * (y1 - y0) < SMALL_BOX
            den = -face_side[face[j]]
            a, b, c = m_opt[j, 0] / den, m_opt[j, 1] / den, m_opt[j, 2] / den
            a32 = np.float32(a)
            for v in range(y0, y1):
                xl = -np.inf
                xr = np.inf
                fv = float(v)
                for e in range(m):
                    if side[e] < 0.0:
                        xl = _max_nan(xl, lox[e] + (fv - loy[e]) * slope[e])
                    elif side[e] > 0.0:
                        xr = _min_nan(xr, lox[e] + (fv - loy[e]) * slope[e])
                xl32, xr32 = np.float32(xl), np.float32(xr)
                row = np.float32(b * np.float64(vc[v]) + c)
                if small:  # the batch path: pixel runs [ceil(xl), floor(xr)], NaN unbounded
                    u_lo = np.ceil(_fmax(np.float64(xl32), float(x0)))
                    u_hi = np.floor(_fmin(np.float64(xr32), float(x1 - 1)))
                    if not (u_hi - u_lo + 1.0 > 0.0):
                        continue
                    for u in range(int(u_lo), int(u_hi) + 1):
                        if clearing:
                            inv[v, u] = 0.0
                        else:
                            val = np.float32(a * np.float64(uc[u])) + row
                            inv[v, u] = _max_nan(inv[v, u], val)
                else:  # the box path: a mask of float32 comparisons, NaN covers nothing
                    for u in range(x0, x1):
                        col = np.float32(u)
                        if col >= xl32 and col <= xr32:
                            if clearing:
                                inv[v, u] = 0.0
                            else:
                                val = row + a32 * uc[u]
                                inv[v, u] = _max_nan(inv[v, u], val)


@_jit
def floor_fill(
    inv: np.ndarray,
    roll: bool,
    a: np.float32,
    b: np.float32,
    c: np.float32,
    uc: np.ndarray,
    vc: np.ndarray,
) -> None:
    """The floor's inverse depth into every pixel, as raycast's numpy did it in float32
    (a Python float times a float32 array is float32, NEP 50): b * vc[v] + c, plus
    a * uc[u] when `roll` (else constant along a row)."""
    h, w = inv.shape
    for v in range(h):
        row = b * vc[v] + c
        if roll:
            for u in range(w):
                inv[v, u] = row + a * uc[u]
        else:
            for u in range(w):
                inv[v, u] = row


# ---------------------------------------------------------------------------- circles


@_jit
def _cylinder_inv(
    b: np.float32,
    cr: np.float32,
    dz: np.float32,
    c: np.float32,
    k: np.float32,
    o2: np.float32,
    s0: np.float32,
    s1: np.float32,
) -> np.float32:
    """1/Z (float32) of the entry into a finite vertical cylinder, 0 where the ray misses.

    b = o . d, cr = o x d, dz = d_z of the ray; c = |o|^2 - r^2, k = r^2/|o|^2, o2 = |o|^2,
    s0, s1 = z_min - t_z, z_max - t_z.
    """
    cr2 = cr * cr
    a = b * b + cr2  # a |o|^2
    disc = a * k - cr2  # b^2 - a c = a r^2 - (o x d)^2
    disc = np.sqrt(disc) - b  # q = -b + sqrt(b^2 - a c); NaN where the ray misses
    t_in = c / disc  # near root c / q (stable); <= 0 from inside the footprint
    t_out = disc / a * o2  # far root q / a
    inv_dz = np.float32(1.0) / dz
    lo = s0 * inv_dz
    hi = s1 * inv_dz
    t_in = _max_nan(t_in, _min_nan(lo, hi))
    t_out = _min_nan(t_out, _max_nan(lo, hi))
    if t_in <= t_out and t_in > 0.0:
        return np.float32(1.0) / t_in
    return np.float32(0.0)


@_jit
def render_circles(
    inv: np.ndarray,
    circ: np.ndarray,
    hull: np.ndarray,
    hull_edges: np.ndarray,
    idx: np.ndarray,
    rot: np.ndarray,
    t: np.ndarray,
    cam: tuple[float, float, float, float],
    live: tuple[float, float, float, float],
    uc: np.ndarray,
    vc: np.ndarray,
) -> None:
    """Maximum of the exact inverse depth of the cylinders idx of circ (x, y, r, z0, z1)
    into `inv`, per pixel of the box bounding each circumscribed prism `hull` (C, 2n, 3).

    For the ray t + Z d(u, v) and a circle (centre k, radius r), with o = t_xy - k:
    a Z^2 + 2 b Z + c = 0, b = o . d, c = |o|^2 - r^2, and b^2 - a c = a r^2 - (o x d)^2.
    b, o x d and d_z are affine in (uc, vc) like d itself, and a = (b^2 + (o x d)^2)/|o|^2.
    """
    fx, fy, cx, cy = cam
    lo_x, lo_y, hi_x, hi_y = live
    nv = hull.shape[1]
    q = np.empty((nv, 3))
    for j in idx:
        _optical(hull[j], rot, t, q)
        front = True
        for k in range(nv):
            if not q[k, 2] >= NEAR:
                front = False
        u_min, v_min, u_max, v_max = np.inf, np.inf, -np.inf, -np.inf
        seen = False
        for k in range(nv):
            if q[k, 2] >= NEAR:
                u = fx * q[k, 0] / q[k, 2] + cx
                w = fy * q[k, 1] / q[k, 2] + cy
                u_min, u_max = min(u_min, u), max(u_max, u)
                v_min, v_max = min(v_min, w), max(v_max, w)
                seen = True
        if not front:  # clip the prism: its edges' crossings of the near plane bound it too
            for e in range(hull_edges.shape[0]):
                ia, ib = hull_edges[e, 0], hull_edges[e, 1]
                za, zb = q[ia, 2], q[ib, 2]
                if (za - NEAR) * (zb - NEAR) < 0.0:
                    s = (NEAR - za) / (zb - za)
                    x = q[ia, 0] + s * (q[ib, 0] - q[ia, 0])
                    y = q[ia, 1] + s * (q[ib, 1] - q[ia, 1])
                    z = q[ia, 2] + s * (q[ib, 2] - q[ia, 2])
                    u = fx * x / z + cx
                    w = fy * y / z + cy
                    u_min, u_max = min(u_min, u), max(u_max, u)
                    v_min, v_max = min(v_min, w), max(v_max, w)
                    seen = True
            if not seen:
                u_min, v_min, u_max, v_max = 1.0, 1.0, 0.0, 0.0  # empty
        x0 = int(min(max(np.ceil(u_min), lo_x), hi_x))
        y0 = int(min(max(np.ceil(v_min), lo_y), hi_y))
        x1 = int(min(max(np.floor(u_max) + 1.0, lo_x), hi_x))
        y1 = int(min(max(np.floor(v_max) + 1.0, lo_y), hi_y))
        if not (x1 > x0 and y1 > y0):
            continue
        ox, oy = t[0] - circ[j, 0], t[1] - circ[j, 1]
        r = circ[j, 2]
        o2 = ox * ox + oy * oy
        # per circle, the coefficients of b, o x d and d_z on (uc, vc, 1), in float32
        b0 = np.float32(ox * rot[0, 0] + oy * rot[1, 0])
        b1 = np.float32(ox * rot[0, 1] + oy * rot[1, 1])
        b2 = np.float32(ox * rot[0, 2] + oy * rot[1, 2])
        r0 = np.float32(ox * rot[1, 0] - oy * rot[0, 0])
        r1 = np.float32(ox * rot[1, 1] - oy * rot[0, 1])
        r2 = np.float32(ox * rot[1, 2] - oy * rot[0, 2])
        z0, z1, z2 = np.float32(rot[2, 0]), np.float32(rot[2, 1]), np.float32(rot[2, 2])
        pc = np.float32(o2 - r * r)
        pk = np.float32(r * r / _max_nan(o2, 1e-12))
        po2 = np.float32(o2)
        s0 = np.float32(circ[j, 3] - t[2])
        s1 = np.float32(circ[j, 4] - t[2])
        small = (x1 - x0) * (y1 - y0) < SMALL_BOX
        for v in range(y0, y1):
            vv = vc[v]
            # the box path: c0 * u + (c1 * v + c2); the batch path: (c0 * u + c1 * v) + c2
            rb, rr, rz = b1 * vv + b2, r1 * vv + r2, z1 * vv + z2
            for u in range(x0, x1):
                uu = uc[u]
                if small:
                    bb = b0 * uu + b1 * vv + b2
                    cr = r0 * uu + r1 * vv + r2
                    dz = z0 * uu + z1 * vv + z2
                else:
                    bb = b0 * uu + rb
                    cr = r0 * uu + rr
                    dz = z0 * uu + rz
                res = _cylinder_inv(bb, cr, dz, pc, pk, po2, s0, s1)
                inv[v, u] = _max_nan(inv[v, u], res)


# ------------------------------------------------------------------------------ LIDAR


@_jit
def _beam_run(n: int, start: float, span: float, inc: float, i0: np.ndarray) -> None:
    """The beams within [start, start + span] (one of margin each side; the exact test
    decides), also one turn down (spans past 2 pi) and up (a 360 deg scan's last beams):
    three index ranges [lo, hi] of the n beams into i0 (3, 2); angles from the first beam."""
    full = 2.0 * math.pi / inc
    a = float(math.floor(start / inc) - 1)
    b = float(math.ceil((start + span) / inc) + 1)
    for w in range(3):
        shift = 0.0 if w == 0 else (-full if w == 1 else full)
        i0[w, 0] = int(max(math.ceil(a + shift), 0.0))
        i0[w, 1] = int(min(math.floor(b + shift), float(n - 1)))


@_jit
def cast(
    ox: float,
    oy: float,
    th0: float,
    inc: float,
    dx: np.ndarray,
    dy: np.ndarray,
    seg_a: np.ndarray,
    seg_e: np.ndarray,
    circ: np.ndarray,
    range_max: float,
) -> np.ndarray:
    """Exact range (float64, inf = none) of every beam from (ox, oy), directions (dx, dy)
    (beam i at th0 + i inc), to the edges a -> a + e and the circles (x, y, r) given.

    Only edges facing the LIDAR and within range, and only the beams between their ends: a
    front edge a -> b of a ccw outline is seen clockwise, from b to a.
    """
    nb = dx.shape[0]
    best = np.full(nb, np.inf)
    two_pi = 2.0 * math.pi
    runs = np.empty((3, 2), np.int64)
    for k in range(seg_a.shape[0]):
        wx, wy = seg_a[k, 0] - ox, seg_a[k, 1] - oy
        ex, ey = seg_e[k, 0], seg_e[k, 1]
        if not (wx * ey - wy * ex < 0.0):  # outward normal . w < 0
            continue
        ee = _max_nan(ex * ex + ey * ey, 1e-18)
        f = _min_nan(_max_nan(-(wx * ex + wy * ey) / ee, 0.0), 1.0)
        if not (math.hypot(wx + f * ex, wy + f * ey) <= range_max):
            continue
        ang_a = math.atan2(wy, wx)
        ang_b = math.atan2(wy + ey, wx + ex)
        _beam_run(nb, (ang_b - th0) % two_pi, (ang_a - ang_b) % two_pi, inc, runs)
        for w in range(3):
            for i in range(runs[w, 0], runs[w, 1] + 1):
                bx, by = dx[i], dy[i]
                # o + t d = a + s e: t = (w x e) / (d x e), s = (w x d) / (d x e)
                den = bx * ey - by * ex
                tt = (wx * ey - wy * ex) / den
                ss = (wx * by - wy * bx) / den
                if ss >= 0.0 and ss <= 1.0 and tt > 0.0 and tt < best[i]:
                    best[i] = tt
    for k in range(circ.shape[0]):
        ccx, ccy, r = circ[k, 0] - ox, circ[k, 1] - oy, circ[k, 2]
        dist = math.hypot(ccx, ccy)
        if not (dist - r <= range_max and dist > r):
            continue
        half = math.asin(r / dist)
        start = (math.atan2(ccy, ccx) - half - th0) % two_pi  # as np.mod
        _beam_run(nb, start, 2.0 * half, inc, runs)
        for w in range(3):
            for i in range(runs[w, 0], runs[w, 1] + 1):
                bx, by = dx[i], dy[i]
                along = bx * ccx + by * ccy
                across = bx * ccy - by * ccx
                tt = along - np.sqrt(r * r - across * across)  # near root; NaN: a miss
                if tt > 0.0 and tt < best[i]:
                    best[i] = tt
    return best


@_jit
def visible_index(
    center: np.ndarray,
    radius: np.ndarray,
    rot: np.ndarray,
    t: np.ndarray,
    frustum: np.ndarray,
    near: float,
    range_max: float,
    side: np.ndarray,
) -> np.ndarray:
    """The bounding spheres (world centres, radii) that may show in the image within
    range_max, and whose `side` > 1e-9 if it is given: `Raycaster._visible`'s mask, as
    indices. Its products (the centres in the optical frame, their distances to the side
    planes) are loops here, not BLAS: they may round differently in the last bit, which
    only culls, and the frustum's pixel of margin leaves nothing seen at stake."""
    n = center.shape[0]
    out = np.empty(n, np.int64)
    q = np.empty(3)
    k = 0
    for i in range(n):
        if side.size and not side[i] > 1e-9:
            continue
        r = radius[i]
        d0, d1, d2 = center[i, 0] - t[0], center[i, 1] - t[1], center[i, 2] - t[2]
        for c in range(3):
            q[c] = d0 * rot[0, c] + d1 * rot[1, c] + d2 * rot[2, c]
        if not (q[2] + r > near and q[2] - r < range_max):
            continue
        ok = True
        for j in range(frustum.shape[0]):
            f = q[0] * frustum[j, 0] + q[1] * frustum[j, 1] + q[2] * frustum[j, 2]
            if not f > -r:
                ok = False
                break
        if ok:
            out[k] = i
            k += 1
    return out[:k]


# ------------------------------------------------------------------------ depth image


@_jit
def _clip_range(inv: np.float32, range_min: np.float32, range_max: np.float32) -> np.float32:
    """1 / inv, then cv2.threshold TOZERO at range_min and TOZERO_INV at range_max."""
    z = np.float32(1.0) / inv
    z = np.float32(0.0) if z <= range_min else z
    return np.float32(0.0) if z > range_max else z


@_jit
def _mm(z: np.float32) -> np.uint16:
    """float32 metres to uint16 millimetres as OpenCV converts: half to even, saturated,
    NaN 65535."""
    m = np.rint(z * np.float32(1000.0))
    m = m if m > np.float32(0.0) else np.float32(0.0)
    m = m if m < np.float32(65535.0) else np.float32(65535.0)
    return np.uint16(65535) if z != z else np.uint16(m)


# ------------------------------------------------------------------------ depth noise

ZIGGURAT_R = 3.6541528853610088  # where the ziggurat's tail starts (sigmas)


def ziggurat_tables(layers: int = 256, bits: int = 23) -> np.ndarray:
    """(3, layers + 1) float64 for Marsaglia and Tsang's ziggurat of the half normal
    (2000; 256 layers and R as numpy's), on `bits`-bit magnitudes: per layer i the accept
    bound x[i + 1] / x[i] as a `bits`-bit integer (in a float), the width x[i] / 2^bits,
    and f(x[i]), f = exp(-x^2 / 2) (the layer spans f(x[i]) to f(x[i + 1]); the last
    column: f(x[layers]) = 1).

    Layer 0 is the base strip and the tail beyond R (its width V / f(R), V the area of
    every layer); x[i + 1] = f^-1(f(x[i]) + V / x[i]) up to x[layers] = 0."""
    r, v = ZIGGURAT_R, 0.00492867323399
    x = np.zeros(layers + 1)
    x[0], x[1] = v / math.exp(-0.5 * r * r), r
    for i in range(1, layers - 1):
        x[i + 1] = math.sqrt(-2.0 * math.log(v / x[i] + math.exp(-0.5 * x[i] * x[i])))
    out = np.zeros((3, layers + 1))
    out[0, :layers] = np.floor(x[1:] / x[:-1] * 2.0**bits)
    out[1, :layers] = x[:-1] / 2.0**bits
    out[2] = np.exp(-0.5 * x * x)
    out.setflags(write=False)
    return out


ZIGGURAT = ziggurat_tables()
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S8, _S9, _S11 = np.uint64(8), np.uint64(9), np.uint64(11)
_LOW8, _LOW32 = np.uint64(0xFF), np.uint64(0xFFFFFFFF)
_ONE_U = np.uint64(1)


@_jit
def _mix(z: np.uint64) -> np.uint64:
    """splitmix64's output function (Steele, Lea and Flood 2014): a bijection of 64 bits."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@_jit
def _word(seed: np.uint64, i: int) -> np.uint64:
    """Item i's 32 bits of the stream of `seed`: half i % 2 of splitmix64's word i // 2."""
    word = _mix(seed + np.uint64((i >> 1) + 1) * _GOLDEN)
    return (word >> np.uint64(32 * (i & 1))) & _LOW32


@_jit
def _uniform(state: np.uint64) -> tuple[np.uint64, float]:
    """The next splitmix64 word of `state` as a double in [0, 1) (53 bits)."""
    state = state + _GOLDEN
    return state, float(_mix(state) >> _S11) * (1.0 / 9007199254740992.0)


@_jit
def _fill_normals(seed: np.uint64, lo: int, out: np.ndarray, zig: np.ndarray) -> None:
    """`out` = items [lo, lo + len(out)) of the N(0, 1) stream of `seed`, float32.

    Item i is the 256-layer ziggurat (numpy's float32 one: layer from 8 bits, sign from 1,
    a 23-bit magnitude) on item i's 32 bits (`_word`); counter-based, each item depends
    on (seed, i) alone, whichever range asks for it. The fast path, branch-free, marks
    the items it rejects (about 1 %) NaN; `_normal_rest` finishes those."""
    n = out.size
    if n == 0:
        return
    head = lo & 1  # an odd first item alone, then whole words (two items each)
    if head:
        out[0] = _fast_normal(_word(seed, lo), zig)
    pairs = (n - head) // 2
    m0 = (lo + head) >> 1
    for j in range(pairs):
        word = _mix(seed + np.uint64(m0 + j + 1) * _GOLDEN)
        k = head + 2 * j
        out[k] = _fast_normal(word & _LOW32, zig)
        out[k + 1] = _fast_normal(word >> np.uint64(32), zig)
    if head + 2 * pairs < n:
        out[n - 1] = _fast_normal(_word(seed, lo + n - 1), zig)
    for k in range(n):
        if out[k] != out[k]:
            out[k] = np.float32(_normal_rest(seed, lo + k, zig))


@_jit
def _fast_normal(b: np.uint64, zig: np.ndarray) -> np.float32:
    """The ziggurat's fast path on 32 bits `b`: the normal, or NaN where it rejects."""
    idx = np.intp(b & _LOW8)
    sign = 1.0 - 2.0 * float(np.int64((b >> _S8) & _ONE_U))
    rabs = float(np.int64(b >> _S9))
    x = sign * (rabs * zig[1, idx])
    return np.float32(x) if rabs < zig[0, idx] else np.float32(np.nan)


@_jit
def _normal_rest(seed: np.uint64, i: int, zig: np.ndarray) -> float:
    """Item i after the fast path rejected its bits: the wedge test, the tail beyond R
    sampled exactly (Marsaglia's method: nothing is truncated short of what 53-bit
    uniforms reach, about 13.7 sigma), and each retry, from a splitmix64 stream of its
    own seeded by (seed, i)."""
    b = _word(seed, i)
    state = _mix(seed ^ _mix(np.uint64(i) + _ONE_U))
    while True:
        idx = np.intp(b & _LOW8)
        sign = 1.0 - 2.0 * float(np.int64((b >> _S8) & _ONE_U))
        rabs = float(np.int64(b >> _S9))
        x = rabs * zig[1, idx]
        if rabs < zig[0, idx]:
            return sign * x
        if idx == 0:  # the tail beyond R
            while True:
                state, u1 = _uniform(state)
                state, u2 = _uniform(state)
                xx = -math.log1p(-u1) / ZIGGURAT_R
                yy = -math.log1p(-u2)
                if yy + yy > xx * xx:
                    return sign * (ZIGGURAT_R + xx)
        state, u = _uniform(state)
        if zig[2, idx] + u * (zig[2, idx + 1] - zig[2, idx]) < math.exp(-0.5 * x * x):
            return sign * x
        state = state + _GOLDEN
        b = _mix(state) & _LOW32


_ZIG = nt.Array(nt.float64, 2, "C", readonly=True)


@numba.njit(nt.Array(nt.float32, 1, "C")(nt.uint64, nt.intp, nt.intp, _ZIG), cache=True)
def standard_normal(seed: np.uint64, lo: int, hi: int, zig: np.ndarray) -> np.ndarray:
    """Items [lo, hi) of the N(0, 1) stream of `seed` (`_fill_normals`): the noise of
    `Raycaster.depth`, the same as `depth_mm` draws in its pass."""
    out = np.empty(hi - lo, np.float32)
    _fill_normals(seed, lo, out, zig)
    return out


@numba.njit(
    nt.Array(nt.uint16, 2, "C")(
        nt.Array(nt.float32, 2, "C"), nt.Array(nt.float32, 2, "C"), nt.intp, nt.intp,
        nt.float32, nt.float32, nt.boolean, nt.uint64, _ZIG, nt.float32,
        nt.Array(nt.int64, 1, "C"),
    ),
    cache=True,
    error_model="numpy",
)  # fmt: skip
def depth_mm(
    inv: np.ndarray,
    self_inv: np.ndarray,
    y0: int,
    y1: int,
    range_min: np.float32,
    range_max: np.float32,
    noisy: bool,
    seed: np.uint64,
    zig: np.ndarray,
    sigma: np.float32,
    drop: np.ndarray,
) -> np.ndarray:
    """`Raycaster.depth` then OpenCV's float32 -> 16UC1 millimetres, in one pass over the
    live rows [y0, y1), as the cv2 calls computed it: Z = 1 / inv (float32); cv2.threshold
    TOZERO then TOZERO_INV at the float32 range (a NaN passes both); when `noisy`,
    Z + ((sigma n) Z) Z with n pixel v * W + u's item of the N(0, 1) stream of `seed`
    (`standard_normal`'s, a row at a time); `drop` the pixels (flat) that return
    nothing; Z * 1000 rounded half to even and saturated, NaN 65535. `self_inv` (h, w),
    or (0, 0) for none: the chair's own inverse depth, taken first as cv2.max(inv,
    self_inv) took it (SIMD maxps: inv where inv > self_inv, else self_inv), in place
    over the live rows, so the frame needs no pass of its own for it."""
    h, w = inv.shape
    out = np.zeros((h, w), np.uint16)
    noise = np.empty(w, np.float32)
    if self_inv.size:
        for v in range(y0, y1):
            for u in range(w):
                a, b = inv[v, u], self_inv[v, u]
                inv[v, u] = a if a > b else b
    for v in range(y0, y1):
        if noisy:
            _fill_normals(seed, v * w, noise, zig)
            for u in range(w):
                z = _clip_range(inv[v, u], range_min, range_max)
                n = (sigma * noise[u]) * z
                out[v, u] = _mm(z + n * z)
        else:
            for u in range(w):
                out[v, u] = _mm(_clip_range(inv[v, u], range_min, range_max))
    flat = out.reshape(-1)
    for i in range(drop.size):
        flat[drop[i]] = 0
    return out


@_jit
def finish_scan(
    best: np.ndarray,
    range_min: np.float32,
    range_max: np.float32,
    noise: np.ndarray,
    sigma: np.float32,
    drop: np.ndarray,
) -> np.ndarray:
    """`Raycaster._finish_scan`'s numpy in one pass, element by element: the ranges to
    float32, past range_max inf; with `noise` (float64 normals, size 0: none) each finite
    range plus sigma * float32(n); the `drop` beams inf; below range_min -inf (the
    thresholds float32, as numpy compares a float32 array with a Python float)."""
    n = best.size
    out = np.empty(n, np.float32)
    for i in range(n):
        r = np.float32(best[i])
        out[i] = np.float32(np.inf) if r > range_max else r
    if noise.size:
        for i in range(n):
            r = out[i]
            if np.isfinite(r):
                out[i] = r + sigma * np.float32(noise[i])
    for j in range(drop.size):
        out[drop[j]] = np.float32(np.inf)
    for i in range(n):
        if out[i] < range_min:
            out[i] = np.float32(-np.inf)
    return out


# ------------------------------------------------------------------------ clearance


@_jit
def _segment_distance(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """shared.geometry.segment_distance for one pair, operation for operation."""
    abx = bx - ax
    aby = by - ay
    apx = px - ax
    apy = py - ay
    len2 = abx * abx + aby * aby
    t = (apx * abx + aby * apy) / (len2 if len2 > 1e-12 else 1.0)
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    dx = apx - t * abx
    dy = apy - t * aby
    return math.sqrt(dx * dx + dy * dy)


GAUGE_SLACK = 1e-9  # m: a culled pair's bound exceeds the best by this, far past rounding


@_jit
def gauge_nearest(
    n_layers: int,
    pt_x: np.ndarray,
    pt_y: np.ndarray,
    edge: np.ndarray,
    point_rows: np.ndarray,
    radii: np.ndarray,
    layer_of_point: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    vert: np.ndarray,
    ab: np.ndarray,
    vert_rows: np.ndarray,
    layer_of_vert: np.ndarray,
    verts: np.ndarray,
    cx: float,
    cy: float,
    reach: np.ndarray,
) -> np.ndarray:
    """The clearance gauge's least distance per layer (services/sim/events._GaugePairs):
    per obstacle point the nearest footprint edge less its radius, per footprint vertex the
    nearest obstacle edge, as segment_distance, np.minimum.reduceat and np.minimum.at
    give them. `starts`, `ends`, `verts`: the placed footprints, flattened (x, y).

    Layer i's footprint lies within reach[i] of (cx, cy) (f1; inf: no bound), so a point
    is at least its distance from f1 less reach[i] from it, and a vertex at least an
    obstacle edge's distance from f1 less reach[i] from that edge (the triangle
    inequality): a pair whose bound exceeds the layer's best so far (by GAUGE_SLACK)
    cannot lower it and is not measured. The minimum of the rest is the same number."""
    best = np.full(n_layers, np.inf)
    n = pt_x.shape[0]
    for k in range(radii.shape[0]):
        lo = point_rows[k]
        hi = point_rows[k + 1] if k + 1 < radii.shape[0] else n
        i = layer_of_point[k]
        if lo < hi:
            dx, dy = pt_x[lo] - cx, pt_y[lo] - cy
            if math.sqrt(dx * dx + dy * dy) - reach[i] - radii[k] > best[i] + GAUGE_SLACK:
                continue
        m = 0.0
        for j in range(lo, hi):
            e = 2 * edge[j]
            d = _segment_distance(pt_x[j], pt_y[j], starts[e], starts[e + 1], ends[e], ends[e + 1])
            m = d if j == lo else _min_nan(m, d)
        best[i] = _min_nan(best[i], m - radii[k])
    n = vert.shape[0]
    bound = np.empty(0)
    last = -1
    for k in range(vert_rows.shape[0]):
        lo = vert_rows[k]
        hi = vert_rows[k + 1] if k + 1 < vert_rows.shape[0] else n
        i = layer_of_vert[k]
        if i != last or bound.size != hi - lo:  # a layer's vertices all take its edges
            last = i
            bound = np.empty(hi - lo)
            for j in range(lo, hi):
                d = _segment_distance(cx, cy, ab[0, j], ab[1, j], ab[2, j], ab[3, j])
                bound[j - lo] = d - reach[i]
        m = np.inf
        for j in range(lo, hi):
            if bound[j - lo] > best[i] + GAUGE_SLACK:
                continue
            v = 2 * vert[j]
            d = _segment_distance(verts[v], verts[v + 1], ab[0, j], ab[1, j], ab[2, j], ab[3, j])
            m = _min_nan(m, d)
        best[i] = _min_nan(best[i], m)
    return best


def warm_up() -> None:
    """Load every kernel from the cache (compiling it the first time) with the argument
    types the Raycaster passes, so that no frame waits for the compiler."""
    rot, t = np.eye(3), np.array([0.0, 0.0, 1.0])
    cam, live = (100.0, 100.0, 2.0, 2.0), (0.0, 0.0, 4.0, 4.0)
    rings = np.array([[[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [1.0, 1.0, 2.0], [-1.0, 1.0, 2.0]]])
    frustum = np.zeros((4, 3))
    uc = vc = np.zeros(4, np.float32)
    inv = np.zeros((4, 4), np.float32)
    n, _, poly, length, box, sign = face_polygons(
        rings, np.zeros(1, np.int64), rot, t, frustum, cam, live
    )
    one = np.ones(1)
    fill_faces(inv, n, poly, length, box, sign, np.zeros(1, np.int64), np.zeros((1, 3)), one,
               np.zeros(1, bool), uc, vc)  # fmt: skip
    f1 = np.float32(1.0)
    floor_fill(inv, True, f1, f1, f1, uc, vc)
    circ = np.array([[0.0, 0.0, 0.5, 0.0, 1.0]])
    hull = np.zeros((1, 4, 3))
    render_circles(
        inv,
        circ,
        hull,
        np.zeros((1, 2), np.int64),
        np.zeros(1, np.int64),
        rot,
        t,
        cam,
        live,
        uc,
        vc,
    )
    cast(0.0, 0.0, 0.0, 0.1, np.ones(4), np.zeros(4), np.zeros((0, 2)), np.zeros((0, 2)),
         np.zeros((0, 3)), 10.0)  # fmt: skip
    q = np.zeros((1, 3))
    visible_index(q, np.ones(1), rot, t, frustum, NEAR, 1.0, np.zeros(0))
    visible_index(q, np.ones(1), rot, t, frustum, NEAR, 1.0, np.ones(1))
    f32 = np.float32(1.0)
    depth_mm(inv, inv, 0, 4, f32, f32, True, np.uint64(1), ZIGGURAT, f32, np.zeros(1, np.int64))
    standard_normal(np.uint64(1), 0, 4, ZIGGURAT)
    finish_scan(np.zeros(2), f32, f32, np.zeros(2), f32, np.zeros(1, np.int64))
    ix, xy = np.zeros(1, np.intp), np.zeros(2)
    gauge_nearest(1, np.zeros(1), np.zeros(1), ix, ix, np.zeros(1), ix, xy, xy, ix,
                  np.zeros((4, 1)), ix, ix, xy, 0.0, 0.0, np.zeros(1))  # fmt: skip
