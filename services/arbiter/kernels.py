"""Compiled inner loops of the predictive step (services/arbiter/predictive.py).

The step was a few hundred numpy calls on arrays of a few hundred elements, so its time
went to the calls, not the arithmetic. Each kernel does, element by element and in the
same order, the arithmetic of the numpy code it replaced (predictive.py before these
kernels), so that the step's decisions and figures are the same to the last bit: no
fastmath, sums in np.cumsum's order, float32 where numpy computed in float32 (the
distance grid). The transcendental functions (cos, sin, powers) stay in numpy, whose
SIMD loops may round differently from libm, and so does the distance transform (cv2).

Compiled on first use and cached on disk (`cache=True`), so that a process on a machine
that has compiled them once only loads them; `predictive.warm_up` makes that first use
before a service's loop. `quadrant_force` (dlaff.py's field step) has an explicit
signature and compiles, or loads, when this module is imported. Pure: no I/O (numba's
cache aside), no clock, no state.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt


@numba.njit(cache=True)
def _toward(s0: float, g: float, tau: float, accel: float, decel: float) -> float:
    """A wheel's speed after `tau` s ramping from s0 toward g: `accel` while the speed
    grows, `decel` while it falls; a reversal first falls to zero at `decel` (the motor
    core's `ramp`, in closed form)."""
    if s0 * g < 0.0:
        t0 = abs(s0) / decel
        if tau < t0:
            return s0 - np.sign(s0) * min(decel * tau, abs(s0))
        return np.sign(g) * min(accel * max(tau - t0, 0.0), abs(g))
    d = g - s0
    rate = accel if abs(g) >= abs(s0) else decel
    return s0 + np.sign(d) * min(rate * tau, abs(d))


@numba.njit(cache=True)
def hold_ends(
    s0: np.ndarray, targets: np.ndarray, hold: np.ndarray, accel: float, decel: float, settle: float
) -> tuple[np.ndarray, float]:
    """(C, 2) wheel speeds at the end of each target's hold (eq P1), and the latest time
    a trajectory comes to rest: its hold, the stop from there at `decel`, and `settle`."""
    out = np.empty_like(targets)
    latest = -np.inf
    for c in range(targets.shape[0]):
        for k in range(2):
            out[c, k] = _toward(s0[k], targets[c, k], hold[c], accel, decel)
        latest = max(latest, hold[c] + max(abs(out[c, 0]), abs(out[c, 1])) / decel + settle)
    return out, latest


@numba.njit(cache=True)
def stop_motion(
    s0: np.ndarray,
    targets: np.ndarray,
    hold: np.ndarray,
    s1: np.ndarray,
    n: int,
    dt: float,
    accel: float,
    decel: float,
    lag: int,
    alpha: float,
    chunk: int,
    grow: np.ndarray,
    decay: np.ndarray,
    track: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eqs P1-P3 and 1-4 up to the headings: each target's wheel speeds over n steps
    (ramped, then through the motor lag), f1's speed v and turn rate w, the heading
    and the heading halfway through each step (whose cos and sin numpy takes).

    `lag`: 0 no lag, 1 a lag that settles within a step (the commanded speeds from
    step 1), 2 the lag in closed form over chunks of `chunk` steps, with `grow` and
    `decay` the powers of 1 - alpha for each step after the first."""
    nc = targets.shape[0]
    v = np.empty((nc, n))
    w = np.empty((nc, n))
    u = np.empty(n)
    wl = np.empty(n)
    wr = np.empty(n)
    for c in range(nc):
        tr = hold[c]
        for k in range(2):
            out = wl if k == 0 else wr
            for i in range(n):
                t = i * dt
                if t <= tr:
                    u[i] = _toward(s0[k], targets[c, k], t, accel, decel)
                else:
                    u[i] = _toward(s1[c, k], 0.0, t - tr, accel, decel)
            if lag != 2:  # no lag: u; a lag that settles within a step: s0, then u
                for i in range(n):
                    out[i] = s0[k] if lag == 1 and i == 0 else u[i]
                continue
            out[0] = s0[k]
            base = s0[k]
            j = 1
            while j < n:
                m = min(chunk, n - j)
                acc = 0.0
                for i in range(m):
                    term = alpha * u[j + i] * grow[j - 1 + i]
                    acc = term if i == 0 else acc + term
                    out[j + i] = (base + acc) * decay[j - 1 + i]
                base = out[j + m - 1]
                j += m
        for i in range(n):
            v[c, i] = 0.5 * (wl[i] + wr[i])
            w[c, i] = (wr[i] - wl[i]) / track
    yaw = np.zeros((nc, n))
    mid = np.empty((nc, n - 1))
    for c in range(nc):
        for i in range(1, n):
            step = w[c, i - 1] * dt
            yaw[c, i] = step if i == 1 else yaw[c, i - 1] + step
        for i in range(n - 1):
            mid[c, i] = yaw[c, i] + 0.5 * w[c, i] * dt
    return v, w, yaw, mid


@numba.njit(cache=True)
def _cumulate(out: np.ndarray, at: int, steps: np.ndarray) -> None:
    """out[at] = 0, out[at + i] = steps[0] + ... + steps[i - 1] (np.cumsum's order)."""
    out[at] = 0.0
    for i in range(1, steps.shape[0] + 1):
        out[at + i] = steps[i - 1] if i == 1 else out[at + i - 1] + steps[i - 1]


@numba.njit(cache=True)
def stop_poses(
    v: np.ndarray,
    w: np.ndarray,
    yaw: np.ndarray,
    cos_mid: np.ndarray,
    sin_mid: np.ndarray,
    dt: float,
    spread: np.ndarray,
    ref_radius: float,
) -> np.ndarray:
    """The rest of `stopping_trajectories`: the poses (eqs 1-4, midpoint headings), f1's
    path and turn, and the poses at the fractions `spread` (0..1) of how far each
    trajectory moves, interpolated between steps: (5, C, P) x, y, yaw, path, turn."""
    nc, n = v.shape
    size = nc * n
    every = np.empty((5, size))  # x, y, yaw, path, turn; row c's steps at c * n
    steps = np.empty(n - 1)
    for c in range(nc):
        at = c * n
        for k in range(4):
            for i in range(n - 1):
                if k == 0:
                    steps[i] = v[c, i] * cos_mid[c, i] * dt
                elif k == 1:
                    steps[i] = v[c, i] * sin_mid[c, i] * dt
                elif k == 2:
                    steps[i] = abs(v[c, i]) * dt
                else:
                    steps[i] = abs(w[c, i]) * dt
            _cumulate(every[(0, 1, 3, 4)[k]], at, steps)
        for i in range(n):
            every[2, at + i] = yaw[c, i]
    total = np.empty(nc)
    flat = np.empty(size)
    span = -np.inf
    for c in range(nc):
        for i in range(n):
            flat[c * n + i] = every[3, c * n + i] + every[4, c * n + i] * ref_radius
        total[c] = flat[c * n + n - 1]
        span = max(span, total[c])
    span += 1.0
    for c in range(nc):
        for i in range(n):
            flat[c * n + i] += c * span
    npose = spread.shape[0]
    out = np.empty((5, nc, npose))
    for c in range(nc):
        for q in range(npose):
            want = spread[q] * total[c] + c * span
            lo, hi = 0, size  # np.searchsorted(flat, want, side="left")
            while lo < hi:
                half = (lo + hi) // 2
                if flat[half] < want:
                    lo = half + 1
                else:
                    hi = half
            j = min(max(lo, 1), size - 1)
            a, b = flat[j - 1], flat[j]
            f = (want - a) / (b - a if b > a else 1.0)
            f = min(max(f, 0.0), 1.0)
            for k in range(5):
                out[k, c, q] = every[k, j - 1] + f * (every[k, j] - every[k, j - 1])
        for k in range(5):
            out[k, c, 0] = 0.0
    return out


@numba.njit(cache=True)
def centre_bounds(
    x: np.ndarray,
    y: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    centres: np.ndarray,
    layer_of: np.ndarray,
    layers: int,
) -> np.ndarray:
    """(L, 4) the least x, least y, largest x, largest y of each layer's group centres
    over every row and pose of the trajectories."""
    out = np.empty((layers, 4))
    for li in range(layers):
        out[li, 0] = out[li, 1] = np.inf
        out[li, 2] = out[li, 3] = -np.inf
    for r in range(x.shape[0]):
        for p in range(x.shape[1]):
            px, py, c, s = x[r, p], y[r, p], cos[r, p], sin[r, p]
            for g in range(centres.shape[0]):
                gx, gy = centres[g, 0], centres[g, 1]
                cx = px + c * gx - s * gy
                cy = py + s * gx + c * gy
                li = layer_of[g]
                out[li, 0] = min(out[li, 0], cx)
                out[li, 1] = min(out[li, 1], cy)
                out[li, 2] = max(out[li, 2], cx)
                out[li, 3] = max(out[li, 3], cy)
    return out


@numba.njit(cache=True)
def field_setup(
    x: np.ndarray,
    y: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    path: np.ndarray,
    turn: np.ndarray,
    radius: np.ndarray,
    n: int,
    centres: np.ndarray,
    layer_of: np.ndarray,
    margin: float,
    loss: float,
    cell: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a set of trajectories, per layer of outline `radius`: how far the footprint
    moves between poses (eq P7), (R, P - 1, L); the reach beyond which a point cannot
    decide anything (the margin, the loss, half the stops' (rows < n) largest step and
    two cells), (L,); and the box of the group centres (`centre_bounds`)."""
    rows, npose = x.shape
    layers = radius.shape[0]
    delta = np.empty((rows, max(npose - 1, 0), layers))
    step = np.zeros(layers)
    for r in range(rows):
        for p in range(npose - 1):
            dpath, dturn = path[r, p + 1] - path[r, p], turn[r, p + 1] - turn[r, p]
            for li in range(layers):
                d = dpath + dturn * radius[li]
                delta[r, p, li] = d
                if r < n:
                    step[li] = max(step[li], d)
    reach = np.empty(layers)
    for li in range(layers):
        reach[li] = margin + loss + 0.5 * step[li] + 2.0 * cell
    return delta, reach, centre_bounds(x, y, cos, sin, centres, layer_of, layers)


@numba.njit(cache=True)
def rasterise(
    points: np.ndarray, kx0: int, ky0: int, nx: int, ny: int, inv: float
) -> tuple[np.ndarray, bool]:
    """Eq P5's image: 0 on the cells of the points in the grid, 1 elsewhere; and whether
    any point was in it. A point's cell is floor(x / cell) on the lattice of f1 now, less
    the grid's first cell (kx0, ky0): the same cell whatever region a grid covers."""
    img = np.ones((ny, nx), dtype=np.uint8)
    hit = False
    for k in range(points.shape[0]):
        px, py = points[k, 0], points[k, 1]
        if not (px == px and py == py):
            continue
        fx, fy = math.floor(px * inv), math.floor(py * inv)
        if fx < kx0 or fy < ky0 or fx >= kx0 + nx or fy >= ky0 + ny:
            continue
        img[int(fy) - ky0, int(fx) - kx0] = 0
        hit = True
    return img, hit


@numba.njit(cache=True)
def grid_clearance(
    rows: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    cos: np.ndarray,
    sin: np.ndarray,
    centres: np.ndarray,
    gsx: np.ndarray,
    gsy: np.ndarray,
    spread: np.ndarray,
    layer_of: np.ndarray,
    grid_kx: np.ndarray,
    grid_ky: np.ndarray,
    grid_nx: np.ndarray,
    grid_off: np.ndarray,
    reach: np.ndarray,
    dist: np.ndarray,
    inv: float,
    cell_diag: float,
    loss: float,
    give_up: float,
) -> np.ndarray:
    """Eq P6 per row, pose and layer through the distance grids: (len(rows), P, L), +inf
    beyond reach and for a layer without a grid (grid_off < 0); a position's cell is
    floor(x / cell) on f1's lattice less the grid's first cell. A group whose centre is
    farther than its spread (and a cell's diagonal, and the loss) beyond reach is skipped
    whole; `dist` is float32, and so is the least distance of a group's samples less
    the loss, as numpy computed it. A row whose clearance falls below `give_up` at a
    pose (-inf: never) is left there, its poses taken last to first (a look ahead that
    only needs to know whether it keeps a margin, and is blocked far more often near
    its end than near now); the rest of its poses stay +inf."""
    npose = x.shape[1]
    layers = grid_off.shape[0]
    out = np.empty((rows.shape[0], npose, layers))
    out[...] = np.inf
    loss32 = np.float32(loss)
    size = dist.shape[0]
    early = give_up > -np.inf
    for a in range(rows.shape[0]):
        r = rows[a]
        for q in range(npose):
            p = npose - 1 - q if early else q
            if early and q > 0 and out[a, npose - q].min() < give_up:
                break
            px, py, c, s = x[r, p], y[r, p], cos[r, p], sin[r, p]
            for g in range(centres.shape[0]):
                li = layer_of[g]
                off = grid_off[li]
                if off < 0:
                    continue
                kx, ky, nx = grid_kx[li], grid_ky[li], grid_nx[li]
                gx, gy = centres[g, 0], centres[g, 1]
                cx = px + c * gx - s * gy
                cy = py + s * gx + c * gy
                at = off + (int(math.floor(cy * inv)) - ky) * nx + int(math.floor(cx * inv)) - kx
                if at < 0 or at >= size:
                    raise IndexError("grid clearance: a group centre outside its grid")
                bound = np.float64(dist[at]) - (spread[g] + cell_diag + loss)
                if not bound < reach[li]:
                    continue
                least = np.float32(np.inf)
                for k in range(gsx.shape[1]):
                    sx, sy = gsx[g, k], gsy[g, k]
                    sxw = math.floor((c * sx - s * sy + px) * inv)
                    syw = math.floor((s * sx + c * sy + py) * inv)
                    at = off + (int(syw) - ky) * nx + int(sxw) - kx
                    if at < 0 or at >= size:
                        raise IndexError("grid clearance: a sample outside its grid")
                    least = min(least, dist[at])
                got = np.float64(least - loss32)
                if got < out[a, p, li]:
                    out[a, p, li] = got
        for p in range(npose):
            for li in range(layers):
                if grid_off[li] >= 0 and out[a, p, li] >= reach[li]:
                    out[a, p, li] = np.inf
    return out


@numba.njit(cache=True)
def s_bend_poses(
    targets: np.ndarray,
    track: float,
    look_ahead: float,
    look_turn: float,
    decel: float,
    lag: float,
    spread: np.ndarray,
    ref_radius: float,
) -> np.ndarray:
    """`predictive.s_bends` (eq P10b), pose by pose: (5, C, P) x, y, yaw, path, turn.
    New with the S-bend (no numpy code before it to match), so libm's sin and cos."""
    nc, npose = targets.shape[0], spread.shape[0]
    out = np.zeros((5, nc, npose))
    for c in range(nc):
        v = 0.5 * (targets[c, 0] + targets[c, 1])
        w = (targets[c, 1] - targets[c, 0]) / track
        speed = abs(v)
        if not speed > 1e-9:
            continue  # a pivot's S has no path
        k = w / speed  # rad per metre of path
        arc = 0.5 * look_ahead
        if k != 0.0:
            arc = min(arc, look_turn / abs(k))
        rest = look_ahead - 2.0 * arc + speed * speed / (2.0 * decel) + speed * lag
        bend = arc * (1.0 + ref_radius * abs(k))  # footprint motion of each arc
        per = arc / bend if bend > 0.0 else 0.0
        sign = -1.0 if v < 0.0 else 1.0  # backwards: x and y flip, the heading does not
        flat = abs(k) < 1e-9
        mid = k * arc
        cm, sm = math.cos(mid), math.sin(mid)
        total = 2.0 * bend + rest
        for q in range(npose):
            m = spread[q] * total
            s1 = min(m, bend) * per
            s2 = min(max(m - bend, 0.0), bend) * per
            s3 = max(m - 2.0 * bend, 0.0)
            if flat:
                x, y = s1 + s2, 0.0
            else:
                a1 = k * s1  # the heading in the first arc
                x = math.sin(a1) / k
                y = (1.0 - math.cos(a1)) / k
                if s2 > 0.0:  # the mirror arc from the first's end, heading `mid`
                    y2 = mid - k * s2
                    x += (sm - math.sin(y2)) / k
                    y += (math.cos(y2) - cm) / k
            out[0, c, q] = sign * (x + s3)
            out[1, c, q] = sign * y
            out[2, c, q] = k * (s1 - s2)
            out[3, c, q] = s1 + s2 + s3
            out[4, c, q] = abs(k) * (s1 + s2)
    return out


@numba.njit(cache=True)
def stop_clearance(
    c: np.ndarray, delta: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq P7 on the first len(rows) rows of c (their stopping trajectories): the least
    clearance at the poses and between them, (n, L); and the least of the next len(rows)
    rows (their look aheads, at the poses alone) when c has them, else +inf."""
    n = rows.shape[0]
    npose, layers = c.shape[1], c.shape[2]
    stop = np.empty((n, layers))
    ahead = np.empty((n, layers))
    ahead[...] = np.inf
    for a in range(n):
        r = rows[a]
        for li in range(layers):
            at_poses = np.inf
            for p in range(npose):
                at_poses = min(at_poses, c[a, p, li])
            between = np.inf
            for p in range(npose - 1):
                between = min(between, 0.5 * (c[a, p, li] + c[a, p + 1, li] - delta[r, p, li]))
            stop[a, li] = min(at_poses, between)
            if c.shape[0] > n:
                for p in range(npose):
                    ahead[a, li] = min(ahead[a, li], c[n + a, p, li])
    return stop, ahead


@numba.njit(cache=True)
def footprint_distance(px: float, py: float, planes: np.ndarray, pieces: np.ndarray) -> float:
    """predictive.footprint_distance for one point: per convex piece the largest of its
    half-planes' signed distances, the least over the pieces, 0 inside (numpy's
    maximum: a -0.0 stays)."""
    least = np.inf
    for q in range(pieces.shape[0]):
        end = pieces[q + 1] if q + 1 < pieces.shape[0] else planes.shape[0]
        most = px * planes[pieces[q], 0] + py * planes[pieces[q], 1] - planes[pieces[q], 2]
        for e in range(pieces[q] + 1, end):
            most = max(most, px * planes[e, 0] + py * planes[e, 1] - planes[e, 2])
        least = min(least, most)
    return least if least >= 0.0 or np.isnan(least) else 0.0


@numba.njit(cache=True)
def split_points(
    points: np.ndarray,
    reach2: float,
    samples: np.ndarray,
    planes: np.ndarray,
    pieces: np.ndarray,
    near_by: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A layer's points within reach (x^2 + y^2 <= reach2; NaN and inf are not), split as
    predictive._split does: those inside the footprint now dropped, those within
    `near_by` of it apart with their distance; the rest far. Each in the points' order.
    Only points within `near_by` of the outline `samples`' box are measured."""
    lo0 = lo1 = np.inf
    hi0 = hi1 = -np.inf
    for i in range(samples.shape[0]):
        lo0, lo1 = min(lo0, samples[i, 0]), min(lo1, samples[i, 1])
        hi0, hi1 = max(hi0, samples[i, 0]), max(hi1, samples[i, 1])
    lo0, lo1, hi0, hi1 = lo0 - near_by, lo1 - near_by, hi0 + near_by, hi1 + near_by
    k = points.shape[0]
    far = np.empty((k, 2))
    near = np.empty((k, 2))
    near_now = np.empty(k)
    a = b = 0
    for i in range(k):
        px, py = points[i, 0], points[i, 1]
        if not px * px + py * py <= reach2:
            continue
        if px >= lo0 and py >= lo1 and px <= hi0 and py <= hi1:
            d = footprint_distance(px, py, planes, pieces)
            if d < near_by:
                if d > 0.0:
                    near[b, 0], near[b, 1], near_now[b] = px, py, d
                    b += 1
                continue
        far[a, 0], far[a, 1] = px, py
        a += 1
    return far[:a], near[:b], near_now[:b]


_F1, _R2, _I1 = (
    nt.Array(nt.float64, 1, "C"),
    nt.Array(nt.float32, 2, "C"),
    nt.Array(nt.intp, 1, "C"),
)
# the field's constants (dlaff._field) are read-only arrays
_C1, _C2 = (nt.Array(nt.float64, n, "C", readonly=True) for n in (1, 2))


@numba.njit(nt.UniTuple(nt.float64, 4)(_R2, _C1, _C2, _F1, _F1, _C2, _I1, _I1), cache=True)
def quadrant_force(
    d: np.ndarray,
    cos_t: np.ndarray,
    r_in: np.ndarray,
    a_out: np.ndarray,
    e_out2: np.ndarray,
    k_f: np.ndarray,
    first: np.ndarray,
    place: np.ndarray,
) -> tuple[float, float, float, float]:
    """F per quadrant (QUADRANTS order) of the ranges `d` (L, N): eq 8's outer radius and
    eq 5 per bin, the largest over each quadrant's run of bins (`first`, ascending) and
    the layers (quadrant j's run is `place[j]`). dlaff.py's numpy expressions (`_quadrant_force_numpy` in
    tests/test_dlaff.py) bin by bin, in the same order: the same F to the last bit, in
    one call instead of a dozen numpy calls on a few hundred bins."""
    n_l, n = d.shape
    run = np.zeros(first.shape[0])
    for q in range(first.shape[0]):
        lo = first[q]
        hi = first[q + 1] if q + 1 < first.shape[0] else n
        if hi <= lo:  # np.maximum.reduceat: a run that does not ascend is its first bin
            hi = lo + 1
        best = 0.0
        for layer in range(n_l):
            e = math.sqrt(e_out2[layer])
            num = a_out[layer] * (1.0 - e_out2[layer])
            k = k_f[layer, 0]
            for i in range(lo, hi):
                di = np.float64(d[layer, i])
                r_out = num / (1.0 - e * cos_t[i])
                if di <= r_in[layer, i]:
                    f = 1.0
                elif di < r_out:
                    f = -math.expm1(-max((r_out - di) / k, 0.0))
                else:
                    f = 0.0
                if f > best:
                    best = f
        run[q] = best
    return run[place[0]], run[place[1]], run[place[2]], run[place[3]]


__all__ = [
    "centre_bounds",
    "field_setup",
    "footprint_distance",
    "grid_clearance",
    "hold_ends",
    "quadrant_force",
    "rasterise",
    "s_bend_poses",
    "split_points",
    "stop_clearance",
    "stop_motion",
    "stop_poses",
]
