"""The compiled renderer (services/sim/kernels.py) against the numpy renderer it replaced.

`NumpyRaycaster` is that renderer, kept here as the reference (issue 16): the Raycaster
with its faces, circles and LIDAR cast done by the vectorised numpy code of commit ba1db63,
verbatim but for where it keeps its scratch buffers. Depth images (mm, with noise),
inverse depth, the chair's images of itself, the live window and LIDAR scans must be
bit-identical, pose by pose, on the scenarios the trials run, with the camera and the LIDAR
also tilted, the scan a whole turn, at 160x120 and 640x480, and in a world large enough to
reach the guard band.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.sim import kernels
from services.sim.kernels import GUARD, NEAR, SMALL_BOX
from services.sim.raycast import LIDAR_TOO_CLOSE, Raycaster, _Circles, _dropout_index, _Faces, _pad
from shared.config import ChairProfile, Mount, load_chair
from shared.scenario import Scenario, load_scenario, parse_scenario
from shared.types import Pose2D
from tools.bench_raycast import cluttered_room

# ------------------------------------------------------- the numpy renderer (reference)


def _next(a: np.ndarray) -> np.ndarray:
    """Each ring's next vertex, (F, K, ...) rolled by one along K (np.roll, cheaper)."""
    return np.concatenate([a[:, 1:], a[:, :1]], axis=1)


def _clip_near_all(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman clip of polygons (F, K, 3) to z >= NEAR, all at once.

    Returns (F, 2K, 3) rings padded by repeating their last vertex, and their lengths.
    """
    f, k = q.shape[:2]
    inside = q[..., 2] >= NEAR
    qn = _next(q)
    cross = inside != _next(inside)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (NEAR - q[..., 2]) / (qn[..., 2] - q[..., 2])
    cut = q + np.where(cross, s, 0.0)[..., None] * (qn - q)
    cand = np.stack([q, cut], axis=2).reshape(f, 2 * k, 3)
    valid = np.stack([inside, cross], axis=2).reshape(f, 2 * k)
    order = np.argsort(~valid, axis=1, kind="stable")  # kept vertices first, in order
    n = valid.sum(axis=1)
    pos = np.minimum(np.arange(2 * k)[None, :], np.maximum(n - 1, 0)[:, None])
    rows = np.arange(f)[:, None]
    return cand[rows, order[rows, pos]], n


def _pad_to(a: np.ndarray, k: int) -> np.ndarray:
    """Pad rings (F, K, D) to K' = k vertices by repeating the last one."""
    if a.shape[1] >= k:
        return a
    return np.concatenate([a, np.repeat(a[:, -1:], k - a.shape[1], axis=1)], axis=1)


def _clip_guard(p: np.ndarray, lo: float, hi_x: float, hi_y: float) -> np.ndarray:
    """Clip a projected polygon (k, 2) to the guard rectangle (keeps the spans' rows few)."""
    for axis, bound, keep_below in (
        (0, lo, False),
        (0, hi_x, True),
        (1, lo, False),
        (1, hi_y, True),
    ):
        if len(p) == 0:
            return p
        c = p[:, axis]
        inside = c <= bound if keep_below else c >= bound
        if inside.all():
            continue
        out = []
        k = len(p)
        for i in range(k):
            j = (i + 1) % k
            if inside[i]:
                out.append(p[i])
            if inside[i] != inside[j]:
                s = (bound - p[i, axis]) / (p[j, axis] - p[i, axis])
                out.append(p[i] + s * (p[j] - p[i]))
        p = np.array(out).reshape(-1, 2)
    return p


def _optical(v: np.ndarray, rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World points (..., 3) in the optical frame, q = R^T (v - t).

    Element-wise (not BLAS) so that a vertex shared by two faces maps to bitwise the same
    point: their shared edge then splits pixels identically.
    """
    d = v - t
    return d[..., 0:1] * rot[0] + d[..., 1:2] * rot[1] + d[..., 2:3] * rot[2]


@dataclasses.dataclass(frozen=True)
class _Spans:
    """Row spans of projected convex polygons clipped to a window; rows of all polygons flat."""

    sel: np.ndarray  # indices of the polygons that cover any pixel
    box: list[list[int]]  # per polygon [x0, y0, x1, y1], pixel ranges [x0, x1) x [y0, y1)
    row0: list[int]  # per polygon, its first row in xl / xr
    face: np.ndarray  # (rows,) polygon (index into sel) of every row
    v: np.ndarray  # (rows,) image row
    xl: np.ndarray  # (rows, 1) float32, leftmost pixel centre u inside
    xr: np.ndarray  # (rows, 1) float32, rightmost


def _beam_pairs(
    start: np.ndarray, span: np.ndarray, inc: float, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """(owner, beam) for every beam within [start, start + span] of each owner (one beam of
    margin each side; the exact test decides), angles from the first beam, in [0, 2 pi)."""
    owners, beams = [], []
    i0 = np.floor(start / inc).astype(np.int64) - 1
    i1 = np.ceil((start + span) / inc).astype(np.int64) + 1
    full = 2.0 * math.pi / inc
    # Also one turn down (owners reaching past 2 pi) and up (a 360 deg scan's last beams).
    for lo, hi in ((i0, i1), (i0 - full, i1 - full), (i0 + full, i1 + full)):
        lo = np.maximum(np.ceil(lo), 0).astype(np.int64)
        hi = np.minimum(np.floor(hi), n - 1).astype(np.int64)
        cnt = np.maximum(hi - lo + 1, 0)
        if not cnt.any():  # e.g. a scan of less than a turn: no beams one turn up
            continue
        own = np.repeat(np.arange(len(start)), cnt)
        start_k = np.cumsum(cnt) - cnt
        owners.append(own)
        beams.append(np.arange(int(cnt.sum())) - start_k[own] + lo[own])
    if not owners:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(owners), np.concatenate(beams)


def _cylinder_inv(
    b: np.ndarray,
    cr: np.ndarray,
    dz: np.ndarray,
    c: np.ndarray | float,
    k: np.ndarray | float,
    o2: np.ndarray | float,
    s0: np.ndarray | float,
    s1: np.ndarray | float,
) -> np.ndarray:
    """1/Z of the entry into a finite vertical cylinder, 0 where the ray misses it.

    b = o . d, cr = o x d, dz = d_z per ray; c = |o|^2 - r^2, k = r^2/|o|^2, o2 = |o|^2,
    s0, s1 = z_min - t_z, z_max - t_z (scalars, or one per ray).
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        cr2 = cr * cr
        a = b * b
        a += cr2  # a |o|^2
        disc = a * k
        disc -= cr2  # b^2 - a c = a r^2 - (o x d)^2
        np.sqrt(disc, out=disc)  # NaN where the ray misses the infinite cylinder
        disc -= b  # q = -b + sqrt(b^2 - a c)
        t_in = c / disc  # near root c / q (stable); <= 0 from inside the footprint
        t_out = disc / a
        t_out *= o2  # far root q / a
        inv_dz = 1.0 / dz
        lo = s0 * inv_dz
        hi = s1 * inv_dz
        np.maximum(t_in, np.minimum(lo, hi), out=t_in)
        np.minimum(t_out, np.maximum(lo, hi), out=t_out)
        hit = t_in <= t_out
        hit &= t_in > 0.0
        res = np.zeros_like(t_in)
        np.divide(1.0, t_in, out=res, where=hit)
    return res


class NumpyRaycaster(Raycaster):
    """The Raycaster as it was: numpy for the faces, the circles and the LIDAR cast."""

    def depth_mm(self, pose: Pose2D, rng: np.random.Generator | None = None) -> np.ndarray:
        """`depth`'s OpenCV image to 16UC1 as cv2 converts it (the path of a8f7a8e)."""
        return cv2.multiply(self.depth(pose, rng), 1000.0, dtype=cv2.CV_16U)

    def _finish_scan(self, best: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """The scan's thresholds, noise and dropout in numpy (before kernels.finish_scan)."""
        lid = self.lidar
        ranges = best.astype(np.float32)
        ranges[ranges > lid.range_max] = np.inf
        if rng is not None:
            if lid.noise_sigma > 0.0:
                finite = np.isfinite(ranges)
                noise = rng.standard_normal(len(ranges)).astype(np.float32)
                ranges[finite] += np.float32(lid.noise_sigma) * noise[finite]
            if lid.dropout > 0.0:
                ranges[_dropout_index(rng, len(ranges), lid.dropout)] = np.inf
        ranges[ranges < lid.range_min] = LIDAR_TOO_CLOSE
        return ranges

    @property
    def _live_lo(self) -> np.ndarray:
        return np.array(self._live[:2])

    @property
    def _live_hi(self) -> np.ndarray:
        return np.array(self._live[2:])

    @functools.cached_property
    def _cols(self) -> np.ndarray:
        return np.arange(self._w, dtype=np.float32)

    @functools.cached_property
    def _tmp(self) -> np.ndarray:
        return np.empty(self._h * self._w, np.float32)

    @functools.cached_property
    def _in1(self) -> np.ndarray:
        return np.empty(self._h * self._w, bool)

    @functools.cached_property
    def _in2(self) -> np.ndarray:
        return np.empty(self._h * self._w, bool)

    def _project(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image coordinates (F', K', 2) of polygons (F, K, 3) in the optical frame.

        Polygons reaching behind the near plane are clipped (all at once), those reaching
        past the guard band one by one (rare); returns (polygons, index into q).
        """
        fx, fy, cx, cy = self._k
        clip = (q[..., 2] < NEAR).any(axis=1)
        index = np.arange(len(q))
        if clip.any():
            qc, n = _clip_near_all(q[clip])
            keep = n >= 3
            k = qc.shape[1]
            q = np.concatenate([_pad_to(q[~clip], k), qc[keep]])
            index = np.concatenate([index[~clip], index[clip][keep]])
        p = np.empty(q.shape[:2] + (2,))
        p[..., 0] = fx * q[..., 0] / q[..., 2] + cx
        p[..., 1] = fy * q[..., 1] / q[..., 2] + cy
        far = (np.abs(p) > GUARD).any(axis=(1, 2))
        if far.any():
            guarded = [_clip_guard(pp, -GUARD, GUARD, GUARD) for pp in p[far]]
            ok = [len(g) >= 3 for g in guarded]
            k = max([p.shape[1]] + [len(g) for g in guarded])
            extra = [g for g, o in zip(guarded, ok, strict=True) if o]
            p = np.concatenate([_pad_to(p[~far], k)] + ([_pad(extra, k)] if extra else []))
            index = np.concatenate([index[~far], index[far][np.array(ok, bool)]])
        return p, index

    def _spans(self, p: np.ndarray) -> _Spans | None:
        """Per row of every polygon, the pixel centres inside: u in [xl, xr].

        A convex polygon is the intersection of its edges' half-planes; in row v each
        non-horizontal edge bounds u from one side at its line's x(v) (horizontal edges are
        the top and bottom and bound the rows). Every edge is evaluated from its lower end,
        so two faces sharing an edge compute the same x(v) and leave no crack.
        """
        lim_lo, lim_hi = self._live_lo, self._live_hi
        b0 = np.minimum(np.maximum(np.ceil(p.min(axis=1)), lim_lo), lim_hi).astype(np.int64)
        b1 = np.minimum(np.maximum(np.floor(p.max(axis=1)) + 1.0, lim_lo), lim_hi).astype(np.int64)
        q = _next(p)  # edge ends
        px, py, bx, by = p[..., 0], p[..., 1], q[..., 0], q[..., 1]
        area = (px * by - bx * py).sum(axis=1)
        sel = np.flatnonzero((b1 > b0).all(axis=1) & (area != 0.0))
        if not len(sel):
            return None
        if len(sel) < len(p):
            px, py, bx, by, area = px[sel], py[sel], bx[sel], by[sel], area[sel]
            b0, b1 = b0[sel], b1[sel]
        dy = by - py
        first = dy > 0.0  # the edge's start is its lower end
        lox, loy = np.where(first, px, bx), np.where(first, py, by)
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = (np.where(first, bx, px) - lox) / np.abs(dy)
        side = np.sign(area)[:, None] * dy  # > 0: bounds u from the right
        h = b1[:, 1] - b0[:, 1]
        row0 = np.cumsum(h) - h
        face = np.repeat(np.arange(len(sel)), h)
        v = np.arange(int(h.sum())) - (row0 - b0[:, 1])[face]
        with np.errstate(invalid="ignore"):
            x = lox[face] + (v[:, None] - loy[face]) * slope[face]
        xl = np.where(side[face] < 0.0, x, -np.inf).max(axis=1, keepdims=True)
        xr = np.where(side[face] > 0.0, x, np.inf).min(axis=1, keepdims=True)
        box = np.concatenate([b0, b1], axis=1).tolist()
        return _Spans(
            sel, box, row0.tolist(), face, v, xl.astype(np.float32), xr.astype(np.float32)
        )

    def _mask(self, sp: _Spans, j: int) -> np.ndarray:
        """Pixels of polygon j's box whose centre lies inside it (a scratch buffer)."""
        x0, y0, x1, y1 = sp.box[j]
        h, w = y1 - y0, x1 - x0
        r0 = sp.row0[j]
        m = self._in1[: h * w].reshape(h, w)
        m2 = self._in2[: h * w].reshape(h, w)
        cols = self._cols[None, x0:x1]
        np.greater_equal(cols, sp.xl[r0 : r0 + h], out=m)
        np.less_equal(cols, sp.xr[r0 : r0 + h], out=m2)
        np.logical_and(m, m2, out=m)
        return m

    def _fill_planes(
        self, inv: np.ndarray, sp: _Spans, coef: np.ndarray, clear: np.ndarray
    ) -> None:
        """np.maximum each plane's inverse depth into `inv` inside its polygon.

        coef (F, 3) = (A, B, C) per polygon of `sp`, with 1/Z = A*uc + B*vc + C. Polygons
        flagged `clear` (the openings of lower floor regions) are first set to 0: there the
        nominal floor is absent, and the region's floor and inner step walls, all below
        z = 0, win; everywhere else they lie behind the nominal floor and lose to it. Big
        polygons are done box by box, small ones all together through the list of their
        pixels (np.maximum.at), which saves the Python per face.
        """
        w_img = self._w
        flat_inv = inv.reshape(-1)
        box = np.array(sp.box)
        area = (box[:, 2] - box[:, 0]) * (box[:, 3] - box[:, 1])
        small = area < SMALL_BOX
        big = np.flatnonzero(~small).tolist()
        a, b, c = coef.T
        # 1/Z = (B vc + C)[row] + (A uc)[column]
        rowterm = (b[sp.face] * self._vc[sp.v] + c[sp.face]).astype(np.float32)
        if small.any():
            rows = np.flatnonzero(small[sp.face])
            f = sp.face[rows]
            lo = np.ceil(np.fmax(sp.xl[rows, 0], box[f, 0]))  # fmax: NaN-safe
            hi = np.floor(np.fmin(sp.xr[rows, 0], box[f, 2] - 1))
            n = np.maximum(hi - lo + 1, 0).astype(np.int64)
            start = np.cumsum(n) - n
            r = np.repeat(np.arange(len(rows)), n)
            u = np.arange(int(n.sum())) - start[r] + lo.astype(np.int64)[r]
            flat = sp.v[rows][r] * w_img + u
            pix_clear = clear[f][r]
            if clear.any():
                flat_inv[flat[pix_clear]] = 0.0
        for j in big:
            if clear[j]:
                x0, y0, x1, y1 = sp.box[j]
                inv[y0:y1, x0:x1][self._mask(sp, j)] = 0.0
        if small.any():
            keep = ~pix_clear
            vals = (a[f][r] * self._uc[u]).astype(np.float32)
            vals += rowterm[rows][r]
            np.maximum.at(flat_inv, flat[keep], vals[keep])
        rowterm = rowterm[:, None]
        for j in big:
            if clear[j]:
                continue
            x0, y0, x1, y1 = sp.box[j]
            m = self._mask(sp, j)
            view = inv[y0:y1, x0:x1]
            h, w = m.shape
            tmp = self._tmp[: h * w].reshape(h, w)
            r0 = sp.row0[j]
            np.add(rowterm[r0 : r0 + h], (float(a[j]) * self._uc[x0:x1])[None, :], out=tmp)
            cv2.max(view, tmp, dst=tmp)  # OpenCV: in place on the window, SIMD, 2 threads
            cv2.copyTo(tmp, m.view(np.uint8), view)

    def _render_faces(self, inv: np.ndarray, g: _Faces, rot: np.ndarray, t: np.ndarray) -> None:
        # Openings face up at z = 0, so this keeps them whenever the camera is above the floor.
        side = g.normal @ t - g.d  # > 0: camera on the side the face is seen from
        keep = (side > 1e-9) & self._visible(g.center, g.radius, rot, t)
        idx = np.flatnonzero(keep)
        if not len(idx):
            return
        q = _optical(g.rings[idx], rot, t)
        # a face wholly outside one side of the window, or behind the near plane, shows
        # nowhere in it: cull it before clipping (a long wall beside the camera)
        out = ((q @ self._frustum.T) < 0.0).all(axis=1).any(axis=1) | (q[..., 2] < NEAR).all(axis=1)
        if out.any():
            idx, q = idx[~out], q[~out]
            if not len(idx):
                return
        p, kept = self._project(q)
        sp = self._spans(p) if len(kept) else None
        if sp is None:
            return
        # 1/Z = (m . r) / D with m = R^T n (optical normal) and D = d - n . t.
        i = idx[kept[sp.sel]]
        coef = (g.normal[i] @ rot) / (-side[i])[:, None]
        self._fill_planes(inv, sp, coef, g.opening[i])

    def _circle_boxes(
        self, hull: np.ndarray, idx: np.ndarray, rot: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """Pixel boxes [x0, y0, x1, y1] bounding the circles idx (from circumscribed prisms)."""
        q = _optical(hull[idx], rot, t)  # (C, 2n, 3)
        fx, fy, cx, cy = self._k
        lo = np.zeros((len(idx), 2))
        hi = np.zeros((len(idx), 2))
        front = (q[..., 2] >= NEAR).all(axis=1)
        if front.any():
            qf = q[front]
            u = fx * qf[..., 0] / qf[..., 2] + cx
            v = fy * qf[..., 1] / qf[..., 2] + cy
            lo[front] = np.column_stack([u.min(axis=1), v.min(axis=1)])
            hi[front] = np.column_stack([u.max(axis=1), v.max(axis=1)])
        for j in np.flatnonzero(~front):  # clip the prism: keep the part in front
            qj = q[j]
            e = self._hull_edges
            za, zb = qj[e[:, 0], 2], qj[e[:, 1], 2]
            cross = (za - NEAR) * (zb - NEAR) < 0
            sfrac = (NEAR - za[cross]) / (zb[cross] - za[cross])
            cut = qj[e[cross, 0]] + sfrac[:, None] * (qj[e[cross, 1]] - qj[e[cross, 0]])
            qj = np.concatenate([qj[qj[:, 2] >= NEAR], cut])
            if len(qj):
                uv = np.column_stack([fx * qj[:, 0] / qj[:, 2] + cx, fy * qj[:, 1] / qj[:, 2] + cy])
                lo[j], hi[j] = uv.min(axis=0), uv.max(axis=0)
            else:
                lo[j], hi[j] = 1.0, 0.0  # empty
        b0 = np.minimum(np.maximum(np.ceil(lo), self._live_lo), self._live_hi)
        b1 = np.minimum(np.maximum(np.floor(hi) + 1.0, self._live_lo), self._live_hi)
        return np.concatenate([b0, b1], axis=1).astype(np.int64)

    def _render_circles(
        self, inv: np.ndarray, cs: _Circles, rot: np.ndarray, t: np.ndarray
    ) -> None:
        """Exact ray / finite vertical cylinder: entry = max(side entry, slab entry).

        For the ray t + Z d(u, v) and a circle (centre k, radius r), with o = t_xy - k:
        a Z^2 + 2 b Z + c = 0, b = o . d, c = |o|^2 - r^2, and b^2 - a c = a r^2 - (o x d)^2.
        b, o x d and d_z are affine in (uc, vc) like d itself, and a = (b^2 + (o x d)^2)/|o|^2.
        """
        idx = np.flatnonzero(self._visible(cs.center, cs.radius, rot, t))
        if not len(idx):
            return
        boxes = self._circle_boxes(cs.hull, idx, rot, t)
        ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        idx, boxes = idx[ok], boxes[ok]
        if not len(idx):
            return
        ccx, ccy, r, z0, z1 = cs.circ[idx].T
        ox, oy = t[0] - ccx, t[1] - ccy
        o2 = ox * ox + oy * oy
        # d = R r with r = (uc, vc, 1): per circle, coefficients of b, o x d and d_z on
        # (uc, vc, 1).
        cb = ox[:, None] * rot[0] + oy[:, None] * rot[1]  # (C, 3)
        ccr = ox[:, None] * rot[1] - oy[:, None] * rot[0]
        cdz = np.broadcast_to(rot[2], cb.shape)
        par = np.column_stack(
            [(o2 - r * r), r * r / np.maximum(o2, 1e-12), o2, z0 - t[2], z1 - t[2]]
        )  # c, r^2/|o|^2, |o|^2, slab
        area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        small = area < SMALL_BOX
        uc, vc = self._uc, self._vc
        if small.any():
            js = np.flatnonzero(small)
            bx = boxes[js]
            w, h = bx[:, 2] - bx[:, 0], bx[:, 3] - bx[:, 1]
            n = w * h
            start = np.cumsum(n) - n
            k = np.repeat(np.arange(len(js)), n)
            i = np.arange(int(n.sum())) - start[k]
            u = bx[k, 0] + i % w[k]
            v = bx[k, 1] + i // w[k]
            ucu, vcv = uc[u], vc[v]

            def lin(cf: np.ndarray) -> np.ndarray:
                c32 = cf[js].astype(np.float32)
                return c32[k, 0] * ucu + c32[k, 1] * vcv + c32[k, 2]

            pk = par[js].astype(np.float32)[k]
            res = _cylinder_inv(lin(cb), lin(ccr), lin(cdz), *pk.T)
            np.maximum.at(inv.reshape(-1), v * self._w + u, res)
        for j in np.flatnonzero(~small).tolist():
            x0, y0, x1, y1 = boxes[j].tolist()
            ur, vr = uc[None, x0:x1], vc[y0:y1, None]

            def grid(
                cf: np.ndarray, j: int = j, ur: np.ndarray = ur, vr: np.ndarray = vr
            ) -> np.ndarray:
                c0, c1, c2 = (float(x) for x in cf[j])
                return c0 * ur + (c1 * vr + c2)

            pj = [np.float32(x) for x in par[j]]
            res = _cylinder_inv(grid(cb), grid(ccr), grid(cdz), *pj)
            view = inv[y0:y1, x0:x1]
            np.maximum(view, res, out=view)

    # ------------------------------------------------------------------------------ LIDAR

    def _cast(
        self, pose: Pose2D, seg_a: np.ndarray, seg_e: np.ndarray, circ: np.ndarray
    ) -> np.ndarray:
        """Exact range (float64, inf = none) of every beam to the edges and circles given."""
        lid = self.lidar
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        mx, my = lid.mount.xyz[0], lid.mount.xyz[1]
        o = np.array([pose.x + c * mx - s * my, pose.y + s * mx + c * my])
        th0 = pose.yaw + math.radians(lid.mount.rpy_deg[2]) + self._beam_rel[0]
        inc = math.radians(lid.step_deg)
        nb = len(self._beam_rel)
        theta = th0 + inc * np.arange(nb)
        dx, dy = np.cos(theta), np.sin(theta)
        best = np.full(nb, np.inf)
        if len(seg_a):
            # Only edges facing the LIDAR, within range, and only the beams between their
            # ends: a front edge a -> b of a ccw outline is seen clockwise, from b to a.
            w = seg_a - o  # edge start relative to the LIDAR
            e = seg_e
            wb = w + e
            front = w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0] < 0.0  # outward normal . w < 0
            ee = np.maximum((e * e).sum(axis=1), 1e-18)
            f = np.minimum(np.maximum(-(w * e).sum(axis=1) / ee, 0.0), 1.0)
            near = np.hypot(w[:, 0] + f * e[:, 0], w[:, 1] + f * e[:, 1]) <= lid.range_max
            k = np.flatnonzero(front & near)
            if len(k):
                ang_a = np.arctan2(w[k, 1], w[k, 0])
                ang_b = np.arctan2(wb[k, 1], wb[k, 0])
                span = np.mod(ang_a - ang_b, 2 * math.pi)
                owner, beam = _beam_pairs(np.mod(ang_b - th0, 2 * math.pi), span, inc, nb)
                if len(owner):
                    kk = k[owner]
                    wx, wy, ex, ey = w[kk, 0], w[kk, 1], e[kk, 0], e[kk, 1]
                    bx, by = dx[beam], dy[beam]
                    # o + t d = a + s e: t = (w x e) / (d x e), s = (w x d) / (d x e)
                    den = bx * ey - by * ex
                    with np.errstate(divide="ignore", invalid="ignore"):
                        tt = (wx * ey - wy * ex) / den
                        ss = (wx * by - wy * bx) / den
                    ok = (ss >= 0.0) & (ss <= 1.0) & (tt > 0.0)
                    np.minimum.at(best, beam[ok], tt[ok])
        if len(circ):
            cc = circ[:, :2] - o  # centres relative to the LIDAR
            r = circ[:, 2]
            dist = np.hypot(cc[:, 0], cc[:, 1])
            k = np.flatnonzero((dist - r <= lid.range_max) & (dist > r))
            if len(k):
                half = np.arcsin(r[k] / dist[k])
                start = np.mod(np.arctan2(cc[k, 1], cc[k, 0]) - half - th0, 2 * math.pi)
                owner, beam = _beam_pairs(start, 2 * half, inc, nb)
                if len(owner):
                    kk = k[owner]
                    bx, by = dx[beam], dy[beam]
                    along = bx * cc[kk, 0] + by * cc[kk, 1]
                    across = bx * cc[kk, 1] - by * cc[kk, 0]
                    with np.errstate(invalid="ignore"):
                        tt = along - np.sqrt(r[kk] ** 2 - across**2)  # near root
                    ok = tt > 0.0  # NaN (miss) fails too
                    np.minimum.at(best, beam[ok], tt[ok])
        return best


# ---------------------------------------------------------------------------- the tests

CHAIR = load_chair()


def _tilted(chair: ChairProfile) -> ChairProfile:
    """The chair with its camera rolled and yawed and a LIDAR scanning a whole turn, yawed."""
    cam = dataclasses.replace(chair.depth, mount=Mount((-0.2, 0.05, 1.5), (4.0, 25.0, -12.0)))
    lid = dataclasses.replace(
        chair.lidar, fov_deg=360.0, mount=Mount((0.62, 0.0, 0.25), (0.0, 0.0, 10.0))
    )
    return dataclasses.replace(chair, cameras=(cam,), lidar=lid)


def _poses(scn: Scenario, n: int, seed: int) -> list[Pose2D]:
    """The start, along the route (heading to its next point), near obstacle corners and
    anywhere in the world with any heading (against walls, inside obstacles)."""
    rng = np.random.default_rng(seed)
    poses = [Pose2D(*scn.start)]
    pts = [scn.start[:2], *scn.route]
    for (x0, y0), (x1, y1) in zip(pts, pts[1:], strict=False):
        yaw = math.atan2(y1 - y0, x1 - x0)
        poses += [Pose2D(x0 + f * (x1 - x0), y0 + f * (y1 - y0), yaw) for f in (0.0, 0.5)]
    corners = [c for ob in scn.obstacles for c in ob.polygon]
    for k in rng.choice(len(corners), size=min(n, len(corners)), replace=False):
        d, a = rng.uniform(0.0, 0.8), rng.uniform(-math.pi, math.pi)
        x, y = corners[k]
        poses.append(Pose2D(x + d * math.cos(a), y + d * math.sin(a), rng.uniform(-3.2, 3.2)))
    x_lo, y_lo, x_hi, y_hi = scn.bounds
    for _ in range(n):
        xy = rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)
        poses.append(Pose2D(*xy, rng.uniform(-3.2, 3.2)))
    return poses


def _assert_identical(
    scn: Scenario, chair: ChairProfile, poses: list[Pose2D], *, seed: int, **kw: object
) -> None:
    new = Raycaster(scn, chair, **kw)  # type: ignore[arg-type]
    ref = NumpyRaycaster(scn, chair, **kw)  # type: ignore[arg-type]
    assert new._live == ref._live
    for a, b in ((new.self_inverse_depth, ref.self_inverse_depth), (new.self_scan, ref.self_scan)):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
    for i, pose in enumerate(poses):
        np.testing.assert_array_equal(
            new.inverse_depth(pose).copy(), ref.inverse_depth(pose), err_msg=f"{pose}"
        )
        rng_new, rng_ref = np.random.default_rng([seed, i]), np.random.default_rng([seed, i])
        for _ in range(2):  # the noise draws the same stream
            np.testing.assert_array_equal(
                new.depth_mm(pose, rng_new), ref.depth_mm(pose, rng_ref), err_msg=f"{pose}"
            )
            np.testing.assert_array_equal(
                new.scan(pose, rng_new), ref.scan(pose, rng_ref), err_msg=f"{pose}"
            )
        assert rng_new.bit_generator.state == rng_ref.bit_generator.state


@pytest.mark.parametrize(
    "name", ["paper-course", "pillar-hall", "shelf-turn", "desk-approach", "kerb"]
)
def test_trial_scenarios_render_bit_identical(name: str) -> None:
    """At the trials' 160x120 with the chair in its own sensors; kerb: a lower floor region."""
    scn = load_scenario(name)
    _assert_identical(scn, CHAIR, _poses(scn, 25, seed=1), seed=1, scale=0.25)


def test_full_resolution_and_tilted_sensors_bit_identical() -> None:
    """640x480 (the faces and circles too big for the batch path), the world alone and
    with the chair; a rolled, yawed camera and a whole-turn LIDAR."""
    room = cluttered_room()
    poses = _poses(room, 6, seed=2)
    _assert_identical(room, CHAIR, poses, seed=2)
    _assert_identical(room, CHAIR, poses, seed=2, self_render=False)
    hall = load_scenario("pillar-hall")
    _assert_identical(hall, _tilted(CHAIR), _poses(hall, 15, seed=3), seed=3, scale=0.5)


def test_guard_band_bit_identical(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 400 m slab under the chair: cut at the near plane, it projects past the guard band."""
    calls = []
    clip = _clip_guard

    def counted(p: np.ndarray, lo: float, hi_x: float, hi_y: float) -> np.ndarray:
        calls.append(len(p))
        return clip(p, lo, hi_x, hi_y)

    monkeypatch.setattr(sys.modules[__name__], "_clip_guard", counted)
    scn = parse_scenario(
        {
            "world": {"size": [400.0, 400.0], "walls": False},
            "obstacles": [
                {"box": {"center": [200.0, 0.0], "size": [400.0, 400.0]}, "z": [0.0, 0.05]},
                {"box": {"center": [200.0, 1.0], "size": [390.0, 0.2]}, "z": [0.0, 3.0]},
                {"circle": {"center": [201.0, -0.5], "radius": 0.3}, "z": [0.0, 1.0]},
            ],
            "start": [200.0, 0.0, 0.0],
            "route": [[200.0, 0.0], [201.0, 0.0]],
            "goal": {"center": [201.0, 0.0], "radius": 0.3},
        },
        "guard",
    )
    rng = np.random.default_rng(4)
    poses = [Pose2D(200.0 + rng.uniform(-1, 1), rng.uniform(-0.5, 0.6), rng.uniform(-3.2, 3.2))]
    poses += [Pose2D(200.0 + rng.uniform(-1, 1), rng.uniform(-0.5, 0.6), a) for a in (0.0, 1.6)]
    _assert_identical(scn, CHAIR, poses, seed=4)
    assert calls  # the reference went through the guard band


def test_kernels_compile_once_and_not_in_a_frame() -> None:
    """Every kernel has one compiled signature: a Raycaster's calls all match the warm-up's."""
    for scale, self_render in ((0.25, True), (1.0, False)):
        rc = Raycaster(cluttered_room(), CHAIR, scale=scale, self_render=self_render)
        rc.depth_mm(Pose2D(1.0, 0.0, 0.3), np.random.default_rng(0))
        rc.scan(Pose2D(1.0, 0.0, 0.3))
    for k in (kernels.face_polygons, kernels.fill_faces, kernels.render_circles, kernels.cast):
        assert len(k.signatures) == 1, (k, k.signatures)


@pytest.mark.parametrize("rows", [(0, 120), (7, 101)])
def test_depth_mm_kernel_matches_opencv_on_any_inverse_depth(
    rows: tuple[int, int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """kernels.depth_mm against the OpenCV calls on inverse depths of every kind: at and
    a rounding from range_min, range_max and the millimetre halves, beyond 65.535 m,
    0, -0, negative, inf and NaN, the chair's own image taken by cv2.max or in the kernel;
    with and without noise and dropout."""
    scn = load_scenario("paper-course")
    new, ref = Raycaster(scn, CHAIR, scale=0.25), NumpyRaycaster(scn, CHAIR, scale=0.25)
    new._live_rows = ref._live_rows = rows
    rng = np.random.default_rng(9)
    cam = new.camera
    z = rng.uniform(0.0, 6.0, (120, 160)).astype(np.float32)
    flat = z.reshape(-1)
    edges = [cam.range_min, cam.range_max, 65.535, 65.5355, 1.2345, 2.0005, 0.0005]
    for k, e in enumerate(edges):
        e32 = np.float32(e)
        near = [np.nextafter(e32, -np.inf), e32, np.nextafter(e32, np.inf)]
        flat[k * 300 : k * 300 + 300] = np.resize(np.array(near, np.float32), 300)
    with np.errstate(divide="ignore"):
        inv = np.float32(1.0) / z
    special = [0.0, -0.0, -1.0, np.inf, -np.inf, np.nan, 1e-30, 1.0 / 70.0]
    inv.reshape(-1)[3000:3800] = np.resize(np.array(special, np.float32), 800)
    rng.shuffle(inv.reshape(-1))
    monkeypatch.setattr(Raycaster, "_world_inverse_depth", lambda self, pose: inv.copy())
    pose = Pose2D(*scn.start)
    assert new.self_inverse_depth is not None
    for chair in (True, False):
        if not chair:
            new.self_inverse_depth = ref.self_inverse_depth = None
        for seed in (None, 1, 2):
            a = None if seed is None else np.random.default_rng(seed)
            b = None if seed is None else np.random.default_rng(seed)
            np.testing.assert_array_equal(new.depth_mm(pose, a), ref.depth_mm(pose, b))


@pytest.mark.parametrize("name", ["paper-course", "pillar-hall", "kerb"])
def test_visible_index_is_the_numpy_mask(name: str) -> None:
    """kernels.visible_index against `_visible`'s mask (and the faces' side test)."""
    scn = load_scenario(name)
    r = Raycaster(scn, CHAIR, scale=0.25)
    for pose in _poses(scn, 40, seed=4):
        rot, t = r.camera_pose(pose)
        g, cs = r._faces, r._circles
        side = g.normal @ t - g.d
        want = np.flatnonzero((side > 1e-9) & r._visible(g.center, g.radius, rot, t))
        np.testing.assert_array_equal(r._visible_index(g.center, g.radius, rot, t, side), want)
        want = np.flatnonzero(r._visible(cs.center, cs.radius, rot, t))
        np.testing.assert_array_equal(r._visible_index(cs.center, cs.radius, rot, t), want)


@pytest.mark.parametrize("dropout", [0.0, 0.2, 1.0])
def test_finish_scan_kernel_is_the_numpy_reference(dropout: float) -> None:
    """kernels.finish_scan against the numpy it replaced, on casts of every kind: at and a
    float32 rounding from range_min and range_max, 0, negative, +-inf and NaN; without a
    generator and with one (the same draws: the generators end in the same state)."""
    chair = load_chair(overrides={"sensors.lidar.noise.dropout": dropout})
    scn = load_scenario("paper-course")
    new, ref = Raycaster(scn, chair, scale=0.25), NumpyRaycaster(scn, chair, scale=0.25)
    lid = new.lidar
    rng = np.random.default_rng(3)
    for k in range(20):
        best = rng.uniform(0.0, 1.2 * lid.range_max, lid.beams)
        edges = [lid.range_min, lid.range_max]
        special = [0.0, -0.5, np.inf, -np.inf, np.nan]
        for e in edges:
            e32 = np.float32(e)
            special += [
                float(np.nextafter(e32, -np.inf)),
                float(e32),
                e,
                float(np.nextafter(e32, np.inf)),
            ]
        best[: len(special)] = special
        rng.shuffle(best)
        for seed in (None, k):
            a = None if seed is None else np.random.default_rng(seed)
            b = None if seed is None else np.random.default_rng(seed)
            got, want = new._finish_scan(best, a), ref._finish_scan(best, b)
            assert got.dtype == want.dtype == np.float32
            assert got.tobytes() == want.tobytes()
            if seed is not None:
                assert a.bit_generator.state == b.bit_generator.state


_COEF = st.floats(-10.0, 10.0, allow_nan=False) | st.sampled_from([0.0, -0.0, 1e-300, -1e-40])


@given(_COEF, _COEF, _COEF)
@settings(max_examples=300, deadline=None)
def test_floor_fill_is_the_numpy_floor(a: float, b: float, c: float) -> None:
    """kernels.floor_fill against the numpy floor it replaced in `inverse_depth` (Python
    floats times float32 rays, float32 results), with and without roll."""
    r = _floor_rig()
    uc, vc = r._uc, r._vc
    want = np.empty((vc.size, uc.size), np.float32)
    if a == 0.0:
        want[...] = (b * vc + c)[:, None]
    else:
        np.add(b * vc[:, None] + c, a * uc[None, :], out=want)
    got = np.full_like(want, np.nan)
    kernels.floor_fill(got, a != 0.0, np.float32(a), np.float32(b), np.float32(c), uc, vc)
    assert got.tobytes() == want.tobytes()


@functools.cache
def _floor_rig() -> Raycaster:
    return Raycaster(load_scenario("kerb"), CHAIR, scale=0.25)
