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
is one comparison per sample with how far its ray went, and a reduction per cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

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
        # per band: (keys, group starts, sample ray, sample t) for below and for above
        self._sides: list[tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]] = []
        self._slack: list[float] = []
        for k, (z0, z1) in enumerate(bands):
            beyond = inside & (rho > outline[k][b])
            # the floor bounds the lowest band: its samples just above the floor count,
            # as far as a return on the floor (within two samples: noise, the step)
            low = max(z0, floor)
            self._slack.append(2.0 * STEP if low > z0 else 0.0)
            self._sides.append(
                (
                    self._groups(beyond & (z < low) & (z >= -2.0 * STEP), b, cell, ray, tt),
                    self._groups(beyond & (z >= z1), b, cell, ray, tt),
                )
            )

    def _groups(
        self, sel: np.ndarray, b: np.ndarray, cell: np.ndarray, ray: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        key = b[sel] * self.cells + cell[sel]
        r, tt = ray[sel], t[sel]
        # a ray that reaches its nearest sample in a cell reaches the cell: keep that one
        order = np.lexsort((tt, r, key))
        key, r, tt = key[order], r[order], tt[order]
        first = np.r_[True, (key[1:] != key[:-1]) | (r[1:] != r[:-1])] if key.size else key
        key, r, tt = key[first], r[first], tt[first].astype(np.float32)
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if key.size else key
        return key[starts], starts, r, tt

    def seen(self, t_end: np.ndarray) -> np.ndarray:
        """Per band, bin and cell: seen whole, given how far each ray went (its return;
        -1 where it saw nothing)."""
        t_end = np.asarray(t_end, dtype=np.float32)
        out = np.zeros((self.bands, self.bins * self.cells), dtype=bool)
        for k, sides in enumerate(self._sides):
            marks = []
            for side, (keys, starts, ray, t) in enumerate(sides):
                m = np.zeros(self.bins * self.cells, dtype=bool)
                if keys.size:
                    slack = np.float32(self._slack[k] if side == 0 else 0.0)
                    reached = (t_end[ray] >= t - slack).view(np.uint8)
                    m[keys] = np.maximum.reduceat(reached, starts).astype(bool)
                marks.append(m)
            out[k] = marks[0] & marks[1]
        return out.reshape(self.bands, self.bins, self.cells)


__all__ = ["CELL", "STEP", "STRIDE", "WholeView"]
