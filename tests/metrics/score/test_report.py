"""Reports: the printed table, --json, --per-agent Parquet, --pr-curves PNG, and breakdowns left out."""

from __future__ import annotations

import json
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from kemp_cli.score import main as score_main
from kemp_metrics.score.report import format_table, per_agent_table, write_json
from kemp_metrics.score.womd import score_womd
from kemp_metrics.womd import precision_recall_curves
from kemp_viz.pr_curves import plot_pr_curves

from _support.score_cases import make_predictions, write_predictions


@pytest.fixture(scope="module")
def scored(synthetic_tracks, synthetic_raw, tmp_path_factory):
    rows = make_predictions(synthetic_tracks, seed=21)
    path = write_predictions(tmp_path_factory.mktemp("report") / "p.parquet", rows)
    return path, score_womd(path, synthetic_raw)


def test_cli_writes_every_report(scored, synthetic_raw, tmp_path):
    path, result = scored
    out = {name: tmp_path / name for name in ("m.json", "agents.parquet", "pr.png")}
    res = CliRunner().invoke(score_main, [
        str(path), "--ground-truth", str(synthetic_raw[0]), str(synthetic_raw[1]), "--json", str(out["m.json"]),
        "--per-agent", str(out["agents.parquet"]), "--pr-curves", str(out["pr.png"]), "--rules", "current",
        "--dataset", "womd",
    ], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert json.loads(out["m.json"].read_text()) == json.loads(json.dumps(result.to_dict()))
    assert res.stdout.startswith(format_table(result))
    assert f"scored 32 objects in 8 scenarios, {result.metrics.summary['num_objects']} of them" in res.stdout
    assert pq.read_table(out["agents.parquet"]).equals(per_agent_table(result))
    assert out["pr.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*tmp*"))


def test_table_layout(scored):
    _, result = scored
    lines = format_table(result).splitlines()
    assert lines[0].split() == ["type", "horizon", "minADE", "minFDE", "MR", "OR", "mAP", "soft", "mAP", "objects"]
    body = [ln for ln in lines[2:] if not ln.startswith("-")]
    assert len(body) == len(result.metrics.breakdowns) + 1
    b = result.metrics.breakdowns[0]
    assert body[0].split()[:3] == [b.object_type, f"{b.horizon_s:g}", "s"]
    assert body[0].split()[3] == f"{b.min_ade:.4f}"
    summary = body[-1].split()
    assert summary[0] == "summary" and summary[-1] == str(result.metrics.summary["num_objects"])
    assert summary[-2] == f"{result.metrics.summary['soft_map']:.4f}"


def test_breakdowns_without_objects_are_left_out(synthetic_tracks, synthetic_raw, tmp_path):
    rows = make_predictions(synthetic_tracks, seed=22)
    vehicles = {(st.scenario_id, int(st.track_id[i])) for st in synthetic_tracks for i in st.tracks_to_predict
                if st.object_type[i] == 1}
    keep = np.array([(s, t) in vehicles for s, t in zip(rows["scenario_id"], rows["track_id"], strict=True)])
    path = write_predictions(tmp_path / "veh.parquet", {k: v[keep] for k, v in rows.items()})
    result = score_womd(path, synthetic_raw, allow_missing=True)
    d = result.to_dict()
    assert {m["object_type"] for m in d["metrics"]} == {"VEHICLE"}
    assert len(d["metrics"]) == 3 and d["summary"]["num_breakdowns"] == 3
    out = tmp_path / "veh.json"
    write_json(result, out)
    assert json.loads(out.read_text())["missing"]["num_agents"] == len(result.missing.agents) > 0


def test_per_agent_columns(scored, synthetic_tracks):
    _, result = scored
    t = per_agent_table(result)
    horizons = ("3s", "5s", "8s")
    expected = ["scenario_id", "track_id", "object_type", "trajectory_type", "difficulty", "num_modes",
                "overlap_mode"]
    for h in horizons:
        expected += [f"{n}_{h}" for n in ("min_ade", "min_fde", "ade_mode", "fde_mode", "miss", "matched_mode",
                                          "overlap")]
    assert t.column_names == expected
    assert t.num_rows == 32
    assert str(t.schema.field("scenario_id").type) == "string" and str(t.schema.field("miss_8s").type) == "bool"
    d = t.to_pydict()
    ttp = {(st.scenario_id, int(st.track_id[i])): (int(st.difficulty[j]), int(st.object_type[i]))
           for st in synthetic_tracks for j, i in enumerate(st.tracks_to_predict)}
    names = {1: "VEHICLE", 2: "PEDESTRIAN", 3: "CYCLIST", 4: "OTHER"}
    for s, tid, diff, typ in zip(d["scenario_id"], d["track_id"], d["difficulty"], d["object_type"], strict=True):
        assert ttp[(s, tid)] == (diff, next(k for k, v in names.items() if v == typ))
    assert set(d["trajectory_type"]) <= {"STATIONARY", "STRAIGHT", "STRAIGHT_LEFT", "STRAIGHT_RIGHT",
                                         "LEFT_U_TURN", "LEFT_TURN", "RIGHT_TURN", None}
    # A unit that matched has a hit, and its matched mode is where the miss flag says hit.
    for h in horizons:
        for miss, matched in zip(d[f"miss_{h}"], d[f"matched_mode_{h}"], strict=True):
            assert (matched is not None) == (miss is False)
    # The breakdown means are the per-agent means.
    veh = [v for v, typ in zip(d["min_ade_8s"], d["object_type"], strict=True) if typ == "VEHICLE" and v is not None]
    assert result.metrics.breakdown("VEHICLE", 15).min_ade == pytest.approx(np.mean(veh))


def test_pr_curves_agree_with_the_map(scored, tmp_path):
    _, result = scored
    for soft in (False, True):
        curves = precision_recall_curves(result.evaluation, result.metrics.config, soft=soft)
        assert curves
        for b in result.metrics.breakdowns:
            aps = [c.ap for c in curves if c.object_type == b.object_type and c.measurement_step == b.measurement_step]
            assert np.mean(aps) == pytest.approx(b.soft_map if soft else b.map, abs=1e-12)
        for c in curves:
            assert c.recall.dtype == np.float32 and (np.diff(c.recall) >= 0).all() and c.recall[-1] <= 1
    assert plot_pr_curves(result, tmp_path / "soft.png", soft=True) == len(curves)
    assert (tmp_path / "soft.png").stat().st_size > 10_000


def test_pr_curves_without_matplotlib(scored, synthetic_raw, tmp_path, monkeypatch):
    path, result = scored
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    with pytest.raises(RuntimeError, match=r"needs matplotlib, the optional 'viz' extra: pip install 'kemp\[viz\]'"):
        plot_pr_curves(result, tmp_path / "x.png")
    res = CliRunner().invoke(score_main, [str(path), "-g", str(synthetic_raw[0]), "--pr-curves",
                                          str(tmp_path / "x.png")])
    assert res.exit_code == 1
    want = "error: --pr-curves needs matplotlib, the optional 'viz' extra: pip install 'kemp[viz]'"
    assert res.stderr.strip() == want
    assert not (tmp_path / "x.png").exists()
