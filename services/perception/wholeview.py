"""Where a depth camera saw a layer's whole band: the evidence that may clear the memory.

`seen_from`/`seen_to` (shared/msg/LayerRanges.msg) say where a band was crossed at *some*
height. That is enough to call a bin free next to the chair, but not to forget a
remembered obstacle: a desk top (z 0.70-0.75 in the body band 0.45-1.0) hidden by the
user's knees is crossed above by every ray that reaches the desk's far side, and would
be forgotten just before the knees reach it. A remembered point is forgotten only where
the band was seen *whole* at its range: some ray unblocked to there passes below the
band's bottom, and some ray passes above its top (the hull of the heights crossed, per
polar bin and CELL of range from f1). Rays in between that met an obstacle leave it in
view now, where perception reports it and the memory keeps it.

The geometry (each ray sampled every STEP along its length, which cell and which side
of each band each sample is on) is fixed per camera and built once; per frame the work
is one comparison per sample with how far its ray went, and a reduction per cell, in one
compiled pass (`kernels.whole_seen`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from services.perception import kernels

CELL = 0.1  # m of range from f1 per cell of the whole-view grid
STEP = 0.05  # m along a ray between samples (depth units: the optical axis)
STRIDE = 2  # every STRIDE-th visibility ray in each direction


class WholeView:
    """One camera's rays, sampled: `seen(t_end)` -> (bands, bins, cells) bool."""

    def __init__(
        self,
        origin: Sequence[float],
        dirs: np.ndarray,
        t_max: float,
        t_stop: np.ndarray,
        bands: Sequence[tuple[float, float]],
        outline: np.ndarray,
        max_range: float,
        floor: float = 0.05,
    ) -> None:
        """`floor`: below this a return is floor (perception's floor_clearance); a ray that
        ends on the floor went below a band that reaches down to it."""
        cx, cy, cz = (float(v) for v in origin)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        nb = outline.shape[1]
        self.bands, self.bins = len(bands), nb
        self.cells = int(math.ceil(max_range / CELL))
        t = np.arange(STEP / 2.0, t_max, STEP)
        ray = np.repeat(np.arange(len(d)), len(t))
        tt = np.tile(t, len(d))
        keep = tt <= np.asarray(t_stop, dtype=np.float64)[ray]  # the chair hides beyond
        ray, tt = ray[keep], tt[keep]
        x, y, z = cx + tt * d[ray, 0], cy + tt * d[ray, 1], cz + tt * d[ray, 2]
        rho = np.hypot(x, y)
        b = np.floor((np.arctan2(y, x) + math.pi) / (2.0 * math.pi / nb)).astype(np.intp) % nb
        cell = (rho / CELL).astype(np.intp)
        inside = rho <= max_range
        self.rays = len(d)
        # per sample kept: its slot (band, side: 0 below 1 above, cell), its ray, and how
        # far the ray must go to reach it (float32)
        slots, rays, need = [], [], []
        for k, (z0, z1) in enumerate(bands):
            beyond = inside & (rho > outline[k][b])
            # the floor bounds the lowest band: its samples just above the floor count,
            # as far as a return on the floor (within two samples: noise, the step)
            low = max(z0, floor)
            slack = np.float32(2.0 * STEP if low > z0 else 0.0)
            for side, sel in enumerate(
                (beyond & (z < low) & (z >= -2.0 * STEP), beyond & (z >= z1))
            ):
                key, r, t = self._nearest(sel, b, cell, ray, tt)
                slots.append((2 * k + side) * self.bins * self.cells + key)
                rays.append(r)
                need.append(t - slack if side == 0 else t)
        slot = np.concatenate([np.zeros(0, np.intp), *slots]).astype(np.intp)
        ray = np.concatenate([np.zeros(0, np.intp), *rays]).astype(np.intp)
        need = np.concatenate([np.zeros(0, np.float32), *need]).astype(np.float32)
        # by ray, nearest first: a ray reaches a prefix of its samples (kernels.whole_seen)
        order = np.lexsort((need, ray))
        self._slot, self._ray, self._need = slot[order], ray[order], need[order]
        self._starts = np.searchsorted(self._ray, np.arange(self.rays + 1)).astype(np.intp)

    def _nearest(
        self, sel: np.ndarray, b: np.ndarray, cell: np.ndarray, ray: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples `sel` as (cell key, ray, t float32), one per ray and cell: a ray that
        reaches its nearest sample in a cell reaches the cell."""
        key = b[sel] * self.cells + cell[sel]
        r, tt = ray[sel], t[sel]
        order = np.lexsort((tt, r, key))
        key, r, tt = key[order], r[order], tt[order]
        first = np.r_[True, (key[1:] != key[:-1]) | (r[1:] != r[:-1])] if key.size else key
        return key[first], r[first], tt[first].astype(np.float32)

    def seen(self, t_end: np.ndarray) -> np.ndarray:
        """Per band, bin and cell: seen whole, given how far each ray went (its return;
        -1 where it saw nothing)."""
        t = np.ascontiguousarray(t_end, dtype=np.float32).ravel()
        if t.size != self.rays:
            raise ValueError(f"WholeView.seen: {t.size} ranges for {self.rays} rays")
        cells = self.bins * self.cells
        out = kernels.whole_seen(t, self._starts, self._slot, self._need, self.bands, cells)
        return out.reshape(self.bands, self.bins, self.cells)


__all__ = ["CELL", "STEP", "STRIDE", "WholeView"]
