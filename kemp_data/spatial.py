"""A uniform-grid spatial index over axis-aligned boxes, in numpy (no per-query scan of every box).

Built once per map (Argoverse 1: one city's ~12k lane segments), queried once per sequence. Each box is
registered in every grid cell it overlaps (cells of `cell_m` metres, CSR layout); a query visits only the
cells its own box overlaps and then tests the few candidate boxes exactly. World frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class GridIndex:
    boxes: np.ndarray  # (B, 4) float64: xmin, ymin, xmax, ymax
    origin: np.ndarray  # (2,) float64, world x, y of cell (0, 0)'s lower-left corner
    cell_m: float
    shape: tuple[int, int]  # cells along x, y
    cell_start: np.ndarray  # (nx * ny + 1,) int64: cell c holds items[cell_start[c]:cell_start[c + 1]]
    items: np.ndarray  # (K,) int64, box indices, ascending within a cell

    @staticmethod
    def build(boxes: np.ndarray, cell_m: float = 50.0) -> GridIndex:
        """Index boxes (B, 4) [xmin, ymin, xmax, ymax]. 50 m cells suit lane segments (~10-40 m long)."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        if not cell_m > 0:
            raise ValueError("cell_m must be > 0")
        if not np.all(np.isfinite(boxes)) or np.any(boxes[:, 2:] < boxes[:, :2]):
            raise ValueError("boxes must be finite with xmin <= xmax and ymin <= ymax")
        if len(boxes) == 0:
            return GridIndex(boxes, np.zeros(2), float(cell_m), (1, 1), np.zeros(2, np.int64), np.zeros(0, np.int64))
        origin = boxes[:, :2].min(axis=0)
        lo = np.floor((boxes[:, :2] - origin) / cell_m).astype(np.int64)
        hi = np.floor((boxes[:, 2:] - origin) / cell_m).astype(np.int64)
        nx, ny = int(hi[:, 0].max()) + 1, int(hi[:, 1].max()) + 1
        wx, wy = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
        n = wx * wy  # cells per box
        box = np.repeat(np.arange(len(boxes)), n)
        k = np.arange(len(box)) - np.repeat(np.cumsum(n) - n, n)  # rank of the cell within its box
        cx = lo[box, 0] + k % wx[box]
        cy = lo[box, 1] + k // wx[box]
        cell = cy * nx + cx
        order = np.lexsort((box, cell))
        counts = np.bincount(cell, minlength=nx * ny)
        start = np.zeros(nx * ny + 1, np.int64)
        np.cumsum(counts, out=start[1:])
        return GridIndex(boxes, origin, float(cell_m), (nx, ny), start, box[order].astype(np.int64))

    def query(self, xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
        """Indices (ascending) of the boxes that overlap [xmin, xmax] x [ymin, ymax] (touching counts)."""
        if len(self.boxes) == 0 or xmax < xmin or ymax < ymin:
            return np.zeros(0, np.int64)
        nx, ny = self.shape
        c = self.cell_m
        ox, oy = float(self.origin[0]), float(self.origin[1])
        x0 = max(math.floor((xmin - ox) / c), 0)
        y0 = max(math.floor((ymin - oy) / c), 0)
        x1 = min(math.floor((xmax - ox) / c), nx - 1)
        y1 = min(math.floor((ymax - oy) / c), ny - 1)
        if x1 < x0 or y1 < y0:
            return np.zeros(0, np.int64)
        rows = np.arange(y0, y1 + 1) * nx
        lo, hi = self.cell_start[rows + x0], self.cell_start[rows + x1 + 1]  # each row's cells are contiguous
        counts = hi - lo
        total = int(counts.sum())
        first = np.cumsum(counts) - counts
        cand = np.sort(self.items[np.repeat(lo - first, counts) + np.arange(total)])
        if total > 1:  # a box overlapping several of the cells appears once per cell
            keep = np.empty(total, np.bool_)
            keep[0] = True
            np.not_equal(cand[1:], cand[:-1], out=keep[1:])
            cand = cand[keep]
        b = self.boxes[cand]
        return cand[(b[:, 0] <= xmax) & (b[:, 2] >= xmin) & (b[:, 1] <= ymax) & (b[:, 3] >= ymin)]
