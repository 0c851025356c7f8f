"""The map-segment kernel's inputs (`Features`) and a call of the kernel that returns the reference's
`Segments`, so the tests compare the two directly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kemp_data.scene import POLYGON_KINDS
from kemp_data.vectorize import _kernels

from _support.vectorize_reference import Segments


@dataclass
class Features:
    """The kernel's input: F features as offsets into one point array."""

    point_offsets: np.ndarray  # (F + 1,) int64
    points: np.ndarray  # (N, 3) float64, world frame
    closed: np.ndarray  # (F,) bool, polygon

    @staticmethod
    def from_lists(polylines: list[np.ndarray], closed: list[bool]) -> Features:
        offsets = np.zeros(len(polylines) + 1, np.int64)
        offsets[1:] = np.cumsum([len(p) for p in polylines])
        pts = np.zeros((int(offsets[-1]), 3))
        if len(pts):
            pts[:, :2] = np.concatenate([np.asarray(p, np.float64).reshape(-1, 2) for p in polylines])
        return Features(offsets, pts, np.array(closed, np.bool_))

    @staticmethod
    def of_scene(scene) -> Features:
        m = scene.map
        return Features(m.point_offsets, np.ascontiguousarray(m.points),
                        np.isin(m.kind, [int(k) for k in POLYGON_KINDS]))


def kernel_segments(f: Features, break_distance: float, p: int) -> Segments:
    n = _kernels.count_segments(f.point_offsets, f.points, f.closed, break_distance, p)
    xy, direction = np.zeros((n, p, 2)), np.zeros((n, p, 2))
    valid, feature = np.zeros((n, p), np.bool_), np.zeros(n, np.int64)
    k = _kernels.split_segments(f.point_offsets, f.points, f.closed, break_distance, p, xy, direction, valid, feature)
    assert k == n, "count_segments and split_segments disagree"
    return Segments(xy, direction, valid, feature, np.full(n, -1))
