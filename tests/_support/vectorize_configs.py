"""Vectorize configurations the kernel tests run over, and the byte-for-byte comparison of column dicts."""

from __future__ import annotations

import numpy as np

from kemp_data.vectorize.config import VectorizeConfig

CONFIGS = {
    "womd-default": VectorizeConfig.for_dataset("womd"),
    "all-targets": VectorizeConfig.for_dataset("womd", targets="all"),
    "long-windows-small-caps": VectorizeConfig(num_history=15, num_future=85, targets="all", max_neighbors=5,
                                               max_polylines=12, points_per_polyline=7, max_signals=3),
    "one-of-each": VectorizeConfig(targets="all", max_neighbors=1, max_polylines=1, points_per_polyline=2,
                                   max_signals=1, break_distance_m=0.3),
    "huge-caps": VectorizeConfig(max_neighbors=200, max_polylines=100_000, max_signals=64),
    "no-future": VectorizeConfig(num_history=1, num_future=0, max_neighbors=3, max_polylines=2, max_signals=2),
}


def assert_same_columns(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for name, w in want.items():
        g = got[name]
        assert g.dtype == w.dtype and g.shape == w.shape, name
        if w.dtype.kind == "U":
            assert (g == w).all(), name
        else:  # bytes, not values: -0.0 and 0.0 differ on disk
            assert g.tobytes() == w.tobytes(), name
