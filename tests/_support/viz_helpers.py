"""Pixel checks of kemp-viz pictures: project world-frame points with an Axes' data→pixel transform and
look at the PNG's pixels there; and predictions files written by hand for the checks."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kemp_viz import style
from kemp_viz.scene_view import SceneView


def read_png(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a PNG file."""
    from matplotlib.image import imread

    img = imread(path)
    return np.round(img[..., :3] * 255).astype(np.int16) if img.dtype.kind == "f" else img[..., :3].astype(np.int16)


def to_pixels(ax, xy: np.ndarray, height: int) -> np.ndarray:
    """(n, 2) world x, y → (n, 2) (column, row) of the PNG (row 0 at the top)."""
    disp = ax.transData.transform(np.asarray(xy, np.float64).reshape(-1, 2))
    return np.stack([disp[:, 0], height - disp[:, 1]], -1)


def inside(img: np.ndarray, px: np.ndarray, border: int = 3) -> np.ndarray:
    h, w = img.shape[:2]
    return (px[:, 0] >= border) & (px[:, 0] < w - border) & (px[:, 1] >= border) & (px[:, 1] < h - border)


def window(img: np.ndarray, p: np.ndarray, radius: int) -> np.ndarray:
    """(n, 3) the pixels within `radius` of pixel position p (column, row)."""
    c, r = int(np.floor(p[0])), int(np.floor(p[1]))
    return img[max(r - radius, 0) : r + radius + 1, max(c - radius, 0) : c + radius + 1].reshape(-1, 3)


def has_color(img: np.ndarray, p: np.ndarray, color: str, *, radius: int = 2, tol: int = 40) -> bool:
    """Some pixel within `radius` of p is `color` (every channel within tol)."""
    want = np.array(style.hex_rgb(color))
    return bool((np.abs(window(img, p, radius) - want).max(-1) <= tol).any())


def fraction_with_color(img: np.ndarray, pixels: np.ndarray, color: str, **kw: int) -> float:
    ok = [has_color(img, p, color, **kw) for p in pixels]
    return float(np.mean(ok)) if ok else float("nan")


def blue_strength(img: np.ndarray, p: np.ndarray, radius: int = 1) -> float:
    """How much of the prediction blue is painted at p: the most of (255 - red) / (255 - blue's red) nearby
    (1 for the opaque colour on white, alpha for a translucent line, 0 for white)."""
    r0 = style.hex_rgb(style.PREDICTION)[0]
    pix = window(img, p, radius)
    bluish = pix[:, 2] > 200  # ignore grey / black map pixels
    if not bluish.any():
        return 0.0
    return float(((255 - pix[bluish, 0]) / (255 - r0)).max())


def fake_predictions(path: Path, views: Sequence[SceneView], *, offsets_m: Sequence[float] = (4.0, 10.0, -8.0),
                     scores: Sequence[float] = (0.6, 0.3, 0.1), keyframe_steps: Sequence[int] | None = (19, 39, 59, 79),
                     track_names: bool = False, speed_mps: float = 6.0) -> dict[tuple[str, int], np.ndarray]:
    """A predictions Parquet file for the views' targets valid now: mode m starts at the target's current
    position and moves at `speed_mps` along its heading, drifting `offsets_m[m]` metres to its left over the
    first 2 s, with score `scores[m]`. WOMD (F = 80) gets 16 points at 2 Hz, others F. → (scenario, track index) →
    (K, P, 2) the trajectories written, world frame."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows: dict[str, list] = {"scenario_id": [], "track_id": [], "score": [], "x": [], "y": [], "mode": []}
    written = {}
    for v in views:
        f = v.num_future
        steps = np.arange(4, 80, 5) if (v.dataset == "womd" and f == 80) else np.arange(f)
        for i in v.targets:
            if not v.valid[i, v.current_index]:
                continue
            x, y, _, _, h = v.states[i, v.current_index]
            fwd, left = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
            t = (steps + 1) * 0.1
            trajs = []
            for m, (off, sc) in enumerate(zip(offsets_m, scores, strict=True)):
                # the lateral offset grows from 0 at the current position to off at 2 s, then stays
                lat = off * np.minimum(t / 2.0, 1.0)
                pts = np.array([x, y]) + speed_mps * t[:, None] * fwd + lat[:, None] * left
                trajs.append(pts)
                rows["scenario_id"].append(v.scenario_id)
                rows["track_id"].append(v.track_name[i] if track_names else int(v.track_id[i]))
                rows["score"].append(sc)
                rows["x"].append(pts[:, 0].tolist())
                rows["y"].append(pts[:, 1].tolist())
                rows["mode"].append(m)
            written[(v.scenario_id, int(i))] = np.stack(trajs)
    table = pa.table({
        "scenario_id": pa.array(rows["scenario_id"], pa.string()),
        "track_id": pa.array(rows["track_id"], pa.string() if track_names else pa.int64()),
        "score": pa.array(rows["score"], pa.float32()),
        "x": pa.array(rows["x"], pa.list_(pa.float32())),
        "y": pa.array(rows["y"], pa.list_(pa.float32())),
        "mode": pa.array(rows["mode"], pa.int8()),
    })
    if keyframe_steps is not None:
        table = table.replace_schema_metadata({b"kemp_keyframe_steps": json.dumps(list(keyframe_steps))})
    pq.write_table(table, path)
    return written
