"""The pictures' content: ground truth in magenta, predictions in blue (opacity by score), keyframe stars in
yellow and agent boxes coloured by type, found at the pixels where the figure's data→pixel transform
projects them; for the bundled fixtures (raw and as shards), the real samples, hand-made scenes and SVG."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from _support.paths import REPO_ROOT
from _support.strict import require_module

require_module("matplotlib")

from kemp_data.scene import ObjectType  # noqa: E402
from kemp_viz import VizError, style  # noqa: E402
from kemp_viz.load import load_scene_views  # noqa: E402
from kemp_viz.predictions import read_scenario_predictions  # noqa: E402
from kemp_viz.render import (  # noqa: E402
    RenderOptions,
    _focus,
    box_corners,
    render_grid,
    render_scenario,
    save_figure,
)
from kemp_viz.scene_view import SceneView  # noqa: E402

from _support.viz_helpers import (  # noqa: E402
    blue_strength,
    fake_predictions,
    fraction_with_color,
    has_color,
    inside,
    read_png,
    to_pixels,
)

REPO = REPO_ROOT
FIXTURES = REPO / "fixtures" / "womd"
FAST = RenderOptions(size_in=4.0, dpi=100, title=False)  # 400 x 400 px


def _dense(poly: np.ndarray, step_px: float = 1.0) -> np.ndarray:
    """Points every ~step_px along a pixel polyline (n, 2)."""
    out = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        n = max(int(np.linalg.norm(b - a) / step_px), 1)
        out.append(a + (b - a) * np.linspace(0, 1, n + 1)[1:, None])
    return np.concatenate(out)


def _far(px: np.ndarray, others: list[np.ndarray], d: float) -> np.ndarray:
    """Which of px (n, 2) are farther than d pixels from every point of others."""
    if not others:
        return np.ones(len(px), bool)
    o = np.concatenate(others)
    return np.linalg.norm(px[:, None] - o[None], axis=-1).min(1) > d


def check_picture(tmp_path: Path, view: SceneView, preds_file: Path | None = None,
                  options: RenderOptions = FAST, name: str = "pic") -> dict[str, int]:
    """Render `view` (with the predictions file) to PNG and check its pixels; → how many points were checked."""
    preds = read_scenario_predictions(preds_file, [view])[0] if preds_file else None
    fig = render_scenario(view, preds, options)
    # With options.tracks only those targets get their future and predictions drawn: check only those.
    view, preds = _focus(view, preds, options)
    img = read_png(save_figure(fig, tmp_path / f"{name}.png"))
    side = round(options.size_in * options.dpi)
    assert img.shape[:2] == (side, side)
    ax, h = fig.axes[0], img.shape[0]
    checked = {"gt": 0, "pred": 0, "keyframes": 0, "boxes": 0}

    # Pixels of what is drawn on top of the ground truth (predictions, stars), to leave those points out.
    pred_lines: dict[int, list[np.ndarray]] = {}
    stars: list[np.ndarray] = []
    if preds is not None:
        for a in preds.agents:
            now = view.current_xy(a.track_index)
            pred_lines[a.track_index] = [_dense(to_pixels(ax, np.concatenate([now[None], t]), h)) for t in a.xy]
            if preds.keyframe_steps:
                stars.append(to_pixels(ax, a.keyframe_xy(preds.keyframe_steps, now).reshape(-1, 2), h))
    all_pred = [p for lines in pred_lines.values() for p in lines]

    # Ground truth: magenta along each target's valid future (past the first second, off its box).
    for i in view.targets:
        if not view.valid[i, view.current_index]:
            continue
        steps, fut = view.future(i)
        px = _dense(to_pixels(ax, fut[steps >= 10], h), 4.0) if (steps >= 10).sum() > 1 else np.zeros((0, 2))
        px = px[inside(img, px) & _far(px, all_pred + stars, 5)]
        if len(px) >= 5:
            assert fraction_with_color(img, px, style.GROUND_TRUTH) >= 0.9, f"no magenta along track {i}'s future"
            checked["gt"] += len(px)

    if preds is not None:
        for a in preds.agents:
            lines = pred_lines[a.track_index]
            order = np.argsort(-a.scores, kind="stable")
            strength = {}
            for rank, m in enumerate(order):
                above = [lines[o] for o in order[:rank]]  # the more probable modes are drawn over this one
                px = lines[m][len(lines[m]) // 4 :: 3]
                px = px[inside(img, px) & _far(px, above + stars, 4)]
                if len(px) < 5:
                    continue
                assert fraction_with_color(img, px, style.PREDICTION, tol=255) >= 0.9  # something is drawn
                strength[m] = float(np.median([blue_strength(img, p) for p in px]))
                checked["pred"] += len(px)
            best, worst = order[0], order[-1]
            if best in strength:
                assert strength[best] > 0.85, f"the best trajectory is not opaque blue ({strength[best]:.2f})"
            if best in strength and worst in strength and a.scores[best] > 1.5 * a.scores[worst]:
                assert strength[best] > strength[worst] + 0.2, f"opacity does not follow the score: {strength}"
        for s in stars:
            s = s[inside(img, s)]
            for p in s:
                assert has_color(img, p, style.KEYFRAME, tol=50), f"no yellow star at keyframe pixel {p}"
            checked["keyframes"] += len(s)

    # Boxes: each agent's centre pixel has its type's colour, where nothing else is drawn over it.
    c = view.current_index
    shown = np.flatnonzero(view.valid[:, c]) if options.agents == "all" else view.targets
    corners = box_corners(view.states[shown, c], view.object_type[shown])
    centres = to_pixels(ax, view.states[shown, c, :2], h)
    traj_px = all_pred + stars + [to_pixels(ax, view.history(i), h) for i in view.targets]
    traj_px += [_dense(to_pixels(ax, view.states[i, c:, :2][view.valid[i, c:]], h)) for i in view.targets
                if view.valid[i, c:].sum() > 1]
    ok = 0
    for k, i in enumerate(shown):
        box = to_pixels(ax, corners[k], h)
        short = min(np.linalg.norm(box[0] - box[1]), np.linalg.norm(box[1] - box[2]))
        others = [centres[j][None] for j in range(len(shown)) if j != k]
        if short < 5 or not inside(img, centres[k : k + 1])[0] or i in view.targets:
            continue
        if not _far(centres[k : k + 1], others, short + 3)[0] or not _far(centres[k : k + 1], traj_px, 4)[0]:
            continue
        color = style.AGENT_COLORS[int(view.object_type[i])]
        ok += has_color(img, centres[k], color, radius=1, tol=30)
        checked["boxes"] += 1
    if checked["boxes"]:
        assert ok >= 0.9 * checked["boxes"], f"only {ok} of {checked['boxes']} boxes have their type's colour"
    return checked


def _scene(types: list[int], xy: list[tuple[float, float]], heading: list[float], targets: list[int],
           future_v: float = 5.0) -> SceneView:
    """A hand-made scene: agents standing at xy (the targets drive along their heading at future_v m/s)."""
    a, t, cur = len(types), 31, 10
    states = np.zeros((a, t, 5))
    for i in range(a):
        d = np.array([np.cos(heading[i]), np.sin(heading[i])])
        v = future_v if i in targets else 0.0
        states[i, :, :2] = np.array(xy[i]) + ((np.arange(t) - cur) * 0.1 * v)[:, None] * d
        states[i, :, 2:4] = (4.5, 2.0) if types[i] == ObjectType.VEHICLE else (1.2, 1.2)
        states[i, :, 4] = heading[i]
    return SceneView(dataset="av1", scenario_id="hand", current_index=cur, track_id=np.arange(a, dtype=np.int64) + 7,
                     object_type=np.array(types, np.int8), states=states, valid=np.ones((a, t), bool),
                     targets=np.array(targets, np.int64), source="hand-made")


def test_hand_made_scene_every_element(tmp_path: Path) -> None:
    types = [1, 1, 2, 3, 4, 1]
    view = _scene(types, [(0, 0), (-20, 15), (15, 18), (-18, -16), (20, -14), (0, 30)], [0.3, 1.0, 2.0, -1.0, 0.0, 0.],
                  targets=[0])
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, [view], keyframe_steps=(4, 9, 14, 19), speed_mps=5.0)
    checked = check_picture(tmp_path, view, preds, RenderOptions(size_in=4, dpi=100, title=False, radius_m=30))
    assert checked["gt"] and checked["pred"] and checked["keyframes"] == 12 and checked["boxes"] >= 4
    # every type's colour is there, and the target's red outline
    img = read_png(tmp_path / "pic.png")
    for t in set(types):
        assert (np.abs(img - np.array(style.hex_rgb(style.AGENT_COLORS[t]))).max(-1) <= 10).sum() > 10
    assert (np.abs(img - np.array(style.hex_rgb(style.TARGET_EDGE))).max(-1) <= 30).sum() > 10


def test_agents_targets_only_hides_the_others(tmp_path: Path) -> None:
    view = _scene([1, 2, 3], [(0, 0), (10, 10), (-10, 10)], [0.0, 0.0, 0.0], targets=[0])
    opts = RenderOptions(size_in=3, dpi=100, title=False, radius_m=20, agents="targets")
    fig = render_scenario(view, None, opts)
    img = read_png(save_figure(fig, tmp_path / "t.png"))
    for t in (2, 3):
        assert (np.abs(img - np.array(style.hex_rgb(style.AGENT_COLORS[t]))).max(-1) <= 10).sum() == 0
    assert (np.abs(img - np.array(style.hex_rgb(style.AGENT_COLORS[1]))).max(-1) <= 10).sum() > 10


def test_fixture_scenarios_raw_with_predictions(tmp_path: Path) -> None:
    views = load_scene_views(FIXTURES, limit=4)
    assert len(views) == 4
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, views)
    total = {"gt": 0, "pred": 0, "keyframes": 0}
    for v in views[:2]:
        for track in (str(int(v.track_id[v.targets[0]])), None):  # one target zoomed in, then all of them
            opts = RenderOptions(size_in=4, dpi=100, title=False, tracks=(track,) if track else None)
            got = check_picture(tmp_path, v, preds, opts, name=f"{v.scenario_id}-{track}")
            for k in total:
                total[k] += got[k]
    assert all(total.values()), total


def test_shard_folder_matches_raw(tmp_path: Path, viz_shards: Path) -> None:
    raw = load_scene_views(FIXTURES, ["synth00000000003"])[0]
    shard = load_scene_views(viz_shards, ["synth00000000003"])[0]
    assert shard.source == str(viz_shards) and len(shard.map_points) > 0
    for i in raw.targets:  # the same world-frame futures from both sources
        j = int(np.flatnonzero(shard.track_id == raw.track_id[i])[0])
        assert j in shard.targets
        np.testing.assert_allclose(shard.future(j)[1], raw.future(i)[1], atol=1e-6)
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, [shard])
    opts = RenderOptions(size_in=4, dpi=100, title=False, tracks=(str(int(shard.track_id[shard.targets[0]])),))
    got = check_picture(tmp_path, shard, preds, opts)
    assert got["gt"] and got["pred"] and got["keyframes"]


def test_grid_panels_each_show_their_scenario(tmp_path: Path) -> None:
    views = load_scene_views(FIXTURES, limit=4)
    preds_file = tmp_path / "p.parquet"
    fake_predictions(preds_file, views)
    preds = read_scenario_predictions(preds_file, views)
    opts = RenderOptions(size_in=2.5, dpi=80, title=False)
    fig = render_grid(views, preds, opts, columns=2)
    img = read_png(save_figure(fig, tmp_path / "grid.png"))
    assert img.shape[:2] == (400, 400) and len(fig.axes) == 4
    for ax, v, p in zip(fig.axes, views, preds, strict=True):
        kf = np.concatenate([a.keyframe_xy(p.keyframe_steps, v.current_xy(a.track_index)).reshape(-1, 2)
                             for a in p.agents])
        px = to_pixels(ax, kf, img.shape[0])
        px = px[inside(img, px)]
        assert len(px) and fraction_with_color(img, px, style.KEYFRAME, tol=50) >= 0.9


def test_real_womd(tmp_path: Path, real_womd: Path) -> None:
    view = load_scene_views(real_womd)[0]
    assert view.scenario_id == "637f20cafde22ff8" and len(view.targets) == 3
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, [view])
    got = check_picture(tmp_path, view, preds, RenderOptions(size_in=5, dpi=100, title=False, fit="all"))
    assert got["gt"] and got["pred"] and got["keyframes"] and got["boxes"] >= 10


def test_real_av1_string_track_ids(tmp_path: Path, real_av1_csv: Path) -> None:
    view = load_scene_views(real_av1_csv)[0]
    assert view.dataset == "av1" and view.num_future == 30 and view.track_name
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, [view], keyframe_steps=(9, 19, 29), track_names=True)
    got = check_picture(tmp_path, view, preds, RenderOptions(size_in=4, dpi=100, title=False, fit="all"))
    assert got["pred"] and got["keyframes"] == 9


def test_real_av2(tmp_path: Path, real_av2_folder: Path) -> None:
    view = load_scene_views(real_av2_folder)[0]
    assert view.dataset == "av2" and len(view.map_points) > 0
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, [view], keyframe_steps=(14, 29, 44, 59), track_names=True)
    got = check_picture(tmp_path, view, preds, RenderOptions(size_in=4, dpi=100, title=False))
    assert got["pred"] and got["keyframes"] == 12  # the focal track stops: its 2 m future hides under its box


def test_svg_holds_the_elements(tmp_path: Path) -> None:
    view = load_scene_views(FIXTURES)[0]
    preds_file = tmp_path / "p.parquet"
    fake_predictions(preds_file, [view])
    preds = read_scenario_predictions(preds_file, [view])[0]
    fig = render_scenario(view, preds, RenderOptions(size_in=3, legend=True))
    path = save_figure(fig, tmp_path / "scene.svg")
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    groups = {g.get("id"): g for g in root.iter("{http://www.w3.org/2000/svg}g") if g.get("id")}
    tids = [int(view.track_id[a.track_index]) for a in preds.agents]
    for tid in tids:
        assert f"ground-truth-{tid}" in groups and f"history-{tid}" in groups
        for m in range(3):
            assert f"prediction-{tid}-{m}" in groups and f"keyframes-{tid}-{m}" in groups
    for gid in ("map-lanes", "map-road-edges", "map-crosswalk", "map-stop-signs", "targets", "agents-vehicle",
                "legend", "title"):
        assert gid in groups, gid

    def styles(gid: str) -> str:
        return " ".join(e.get("style", "") for e in groups[gid].iter())

    assert f"stroke: {style.GROUND_TRUTH}" in styles(f"ground-truth-{tids[0]}")
    best, worst = styles(f"prediction-{tids[0]}-0"), styles(f"prediction-{tids[0]}-2")
    assert f"stroke: {style.PREDICTION}" in best and "stroke-opacity" not in best  # score 0.6: opaque
    assert "stroke-opacity: 0.333333" in worst  # 0.2 + 0.8 * 0.1 / 0.6
    svg = path.read_text()
    assert svg.count(f"fill: {style.KEYFRAME}") >= 1 and "<use " in svg
    # the same figure again gives the same bytes (fixed hash salt, no date)
    assert save_figure(render_scenario(view, preds, RenderOptions(size_in=3, legend=True)),
                       tmp_path / "again.svg").read_text() == svg


def test_predictions_that_do_not_match(tmp_path: Path) -> None:
    views = load_scene_views(FIXTURES, limit=2)
    preds = tmp_path / "p.parquet"
    fake_predictions(preds, views[:1])
    with pytest.raises(VizError, match=f"no predictions for scenario '{views[1].scenario_id}'"):
        read_scenario_predictions(preds, views)
    assert read_scenario_predictions(preds, views, require=False)[1] is None
    other = load_scene_views(REPO / "fixtures" / "womd", ["synth00000000004"])[0]
    wrong = SceneView(**{**{f: getattr(other, f) for f in other.__dataclass_fields__},
                         "scenario_id": views[0].scenario_id})
    with pytest.raises(VizError, match="has no track"):
        read_scenario_predictions(preds, [wrong])
    with pytest.raises(VizError, match="no such predictions file"):
        read_scenario_predictions(tmp_path / "absent.parquet", views)
