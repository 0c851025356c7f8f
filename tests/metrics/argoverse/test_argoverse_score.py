"""score_argoverse end to end: raw files and shard folders give identical numbers; matching, missing and unknown
agents; DAC from AV1 rasters and AV2 polygons; the JSON report's shape."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kemp_data.av1.synthetic import write_drivable_raster, write_synthetic_sequences
from kemp_data.av2.synthetic import write_synthetic_split
from kemp_data.conversion import convert_av1, convert_av2
from kemp_metrics.argoverse import ForecastingConfig, reference
from kemp_metrics.errors import GroundTruthError, PredictionError
from kemp_metrics.io.argoverse.ground_truth import iter_argoverse_ground_truth
from kemp_metrics.io.argoverse.predictions import ArgoversePredictions, predictions_from_arrays, write_argoverse_parquet
from kemp_metrics.score.argoverse import score_argoverse
from kemp_metrics.score.report import format_table, write_json, write_per_agent

from _support.argoverse_cases import REAL_AV2_ID

AV1_KEYS = ["k", "min_ade", "min_fde", "miss_rate", "brier_min_fde", "brier_min_ade", "p_min_ade", "p_min_fde",
            "p_miss_rate", "dac", "num_objects"]


def _noisy(dataset: str, gt_paths: list[Path], seed: int = 0, *, task: str = "single", modes: int = 6,
           scale: float = 1.5) -> ArgoversePredictions:
    """Predictions around the true futures of every scored agent of the ground truth."""
    rng = np.random.default_rng(seed)
    t = 30 if dataset == "av1" else 60
    sids, tids, trajs = [], [], []
    for item in iter_argoverse_ground_truth(gt_paths, dataset, task=task):
        xy, _ = item.future(item.scored, t)
        for name, f in zip(item.scored_names, xy, strict=True):
            sids.append(item.scenario_id)
            tids.append(name)
            trajs.append(f[None] + rng.normal(0, scale, (modes, 1, 2)) + rng.normal(0, 0.2, (modes, t, 2)).cumsum(1))
    per_scenario = {s: rng.dirichlet(np.ones(modes)) for s in sorted(set(sids))}
    probs = np.array([per_scenario[s] for s in sids])
    return predictions_from_arrays(dataset, sids, tids, np.array(trajs), probs)


@pytest.fixture(scope="module")
def av1_raw(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> list[Path]:
    """The 16 real AV1 CSVs when present, plus 30 synthetic ones (MIA and PIT) in another folder."""
    root = tmp_path_factory.mktemp("av1")
    for base, city, seed in ((100_000, "MIA", 1), (200_000, "PIT", 2)):  # ids apart from the real files'
        for f in write_synthetic_sequences(root / city, 15, seed=seed, city=city):
            f.rename(f.with_name(f"{base + int(f.stem)}.csv"))
    paths = [root / "MIA", root / "PIT"]
    if (shared_data / "av1").is_dir():
        paths.append(shared_data / "av1")
    return paths


@pytest.fixture(scope="module")
def av1_shards(av1_raw: list[Path], tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("av1s")
    shards = []
    for i, p in enumerate(av1_raw):
        convert_av1([p], out / str(i), targets="all-observed")
        shards.append(out / str(i))
    return shards


@pytest.fixture(scope="module")
def av2_raw(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> list[Path]:
    root = tmp_path_factory.mktemp("av2") / "val"
    write_synthetic_split(root, 8, seed=3)
    paths = [root]
    real = shared_data / "av2" / REAL_AV2_ID
    if real.is_dir():
        paths.append(real)
    return paths


@pytest.fixture(scope="module")
def av2_shards(av2_raw: list[Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    out = tmp_path_factory.mktemp("av2s")
    shards: dict[str, list[Path]] = {"focal": [], "scored": []}
    for targets in shards:
        for i, p in enumerate(av2_raw):
            convert_av2([p if p.name == "val" else p.parent], out / f"{targets}{i}", targets=targets)
            shards[targets].append(out / f"{targets}{i}")
    return shards


def test_av1_raw_and_shards_identical(tmp_path: Path, av1_raw: list[Path], av1_shards: list[Path]) -> None:
    preds = _noisy("av1", av1_raw)
    path = write_argoverse_parquet(tmp_path / "p.parquet", preds)
    raw = score_argoverse(path, av1_raw, dataset="av1")
    shards = score_argoverse(path, av1_shards, dataset="av1")
    assert raw.to_dict() == shards.to_dict()
    d = raw.to_dict()
    assert d["dataset"] == "av1" and [m["k"] for m in d["metrics"]] == [6, 1]
    assert list(d["metrics"][0]) == [k for k in AV1_KEYS if k != "dac"]
    assert d["metrics"][0]["num_objects"] == raw.num_ground_truth_scenarios == preds.num_agents
    # The same numbers as the reference on the same (float32-rounded) ground truth.
    gt = {it.scenario_id: it.future(it.scored, 30)[0][0] for it in iter_argoverse_ground_truth(av1_shards, "av1")}
    f = {preds.scenario_ids[preds.agent_scenario[i]]: list(preds.trajectories[i]) for i in range(preds.num_agents)}
    p = {preds.scenario_ids[preds.agent_scenario[i]]: list(preds.probabilities[i]) for i in range(preds.num_agents)}
    for m in d["metrics"]:
        official = reference.get_displacement_errors_and_miss_rate(f, gt, m["k"], 30, 2.0, p)
        assert m["min_fde"] == pytest.approx(official["minFDE"], abs=1e-12)
        assert m["brier_min_fde"] == pytest.approx(official["brier-minFDE"], abs=1e-12)
        assert m["p_miss_rate"] == pytest.approx(official["p-MR"], abs=1e-12)


@pytest.mark.parametrize("task", ["single", "multi"])
def test_av2_raw_and_shards_identical(tmp_path: Path, av2_raw: list[Path], av2_shards: dict, task: str) -> None:
    preds = _noisy("av2", av2_raw, task=task)
    path = write_argoverse_parquet(tmp_path / "p.parquet", preds)
    raw = score_argoverse(path, av2_raw, dataset="av2", task=task)
    assert raw.to_dict() == score_argoverse(path, av2_shards["scored"], dataset="av2", task=task).to_dict()
    if task == "single":
        assert raw.to_dict() == score_argoverse(path, av2_shards["focal"], dataset="av2").to_dict()
        assert list(raw.to_dict()["metrics"][0]) == ["k", "min_ade", "min_fde", "miss_rate", "brier_min_fde",
                                                     "brier_min_ade", "num_objects"]
    else:
        assert raw.to_dict()["metrics"][0]["num_actors"] == preds.num_agents > raw.num_ground_truth_scenarios
        with pytest.raises(GroundTruthError, match="convert with --targets scored"):
            score_argoverse(path, av2_shards["focal"], dataset="av2", task=task)


def test_row_order_does_not_matter(tmp_path: Path, av1_raw: list[Path]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = write_argoverse_parquet(tmp_path / "p.parquet", _noisy("av1", av1_raw, seed=4))
    table = pq.read_table(path)
    pq.write_table(table.take(pa.array(np.random.default_rng(0).permutation(table.num_rows))), tmp_path / "s.parquet")
    assert score_argoverse(path, av1_raw, dataset="av1").to_dict() == \
        score_argoverse(tmp_path / "s.parquet", av1_raw, dataset="av1").to_dict()


def _subset(preds: ArgoversePredictions, keep: np.ndarray, *, track_ids=None) -> ArgoversePredictions:
    return predictions_from_arrays(preds.dataset, [preds.scenario_ids[preds.agent_scenario[i]] for i in keep],
                                   track_ids if track_ids is not None else [preds.track_ids[i] for i in keep],
                                   preds.trajectories[keep], preds.probabilities[keep], preds.num_modes[keep])


def test_missing_and_unknown(tmp_path: Path, av1_raw: list[Path], av2_raw: list[Path]) -> None:
    preds = _noisy("av1", av1_raw)
    part = _subset(preds, np.arange(3, preds.num_agents))
    with pytest.raises(PredictionError, match=r"no prediction for 3 scenario\(s\)"):
        score_argoverse(part, av1_raw, dataset="av1")
    res = score_argoverse(part, av1_raw, dataset="av1", allow_missing=True)
    assert len(res.missing.scenarios) == 3 and res.to_dict()["missing"]["num_scenarios"] == 3
    assert res.to_dict()["metrics"][0]["num_objects"] == preds.num_agents - 3
    wrong = _subset(preds, np.arange(preds.num_agents),
                    track_ids=["00000000-0000-0000-0000-000000000000"] + list(preds.track_ids[1:]))
    with pytest.raises(PredictionError, match="1 predicted agent.*is not scored"):  # the AV, not the AGENT
        score_argoverse(wrong, av1_raw, dataset="av1")
    ghost = _subset(preds, np.arange(preds.num_agents), track_ids=["ghost"] + list(preds.track_ids[1:]))
    with pytest.raises(PredictionError, match="'ghost' .is not a track of the scenario"):
        score_argoverse(ghost, av1_raw, dataset="av1")
    extra = predictions_from_arrays("av1", ["99999"], [preds.track_ids[0]], preds.trajectories[:1],
                                    preds.probabilities[:1])
    with pytest.raises(PredictionError, match=r"1 predicted scenario\(s\) not in the ground truth: '99999'"):
        score_argoverse(extra, av1_raw, dataset="av1", allow_missing=True)
    # Multi-world: a scored track without prediction is a missing agent.
    multi = _noisy("av2", av2_raw, task="multi")
    drop = _subset(multi, np.arange(1, multi.num_agents))
    with pytest.raises(PredictionError, match=r"no prediction for 1 agent\(s\)"):
        score_argoverse(drop, av2_raw, dataset="av2", task="multi")
    # Single-agent AV2 with the scored tracks too: they are not scored there.
    with pytest.raises(PredictionError, match="score only the AV1 AGENT / the AV2 focal track"):
        score_argoverse(multi, av2_raw, dataset="av2")


def test_ground_truth_errors(tmp_path: Path, av1_raw: list[Path]) -> None:
    test_split = tmp_path / "test"
    write_synthetic_sequences(test_split, 2, seed=5, test_split=True)
    preds = predictions_from_arrays("av1", ["1"], ["x"], np.zeros((1, 1, 30, 2)))
    with pytest.raises(GroundTruthError, match="no 30-step future after step 19 .a test split"):
        score_argoverse(preds, [test_split], dataset="av1", allow_missing=True)
    with pytest.raises(GroundTruthError, match="neither a shard folder .* nor a folder of AV1 forecasting CSVs"):
        score_argoverse(preds, [tmp_path], dataset="av1")
    with pytest.raises(GroundTruthError, match="no such ground-truth file or folder"):
        score_argoverse(preds, [tmp_path / "absent"], dataset="av1")
    twice = [av1_raw[0], av1_raw[0] / "100001.csv"]  # the same file through two paths is read once
    assert score_argoverse(_noisy("av1", [av1_raw[0]]), twice, dataset="av1").num_ground_truth_scenarios == 15


def _write_rasters(folder: Path, drivable_x_max: float) -> None:
    """AV1-style map_files rasters for MIA and PIT: drivable where city x < drivable_x_max (identity SE(2))."""
    for city in ("MIA", "PIT"):
        mask = np.zeros((3200, 3200))
        mask[:, 1 : int(drivable_x_max)] = 1.0
        write_drivable_raster(folder, mask, city)


def test_av1_dac_from_rasters(tmp_path: Path, av1_raw: list[Path], av1_shards: list[Path]) -> None:
    synthetic = av1_raw[:2]  # the synthetic cities span x in 0..3000 m
    preds = _noisy("av1", synthetic)
    _write_rasters(tmp_path / "all", 3200)
    res = score_argoverse(preds, synthetic, dataset="av1", map_dir=tmp_path / "all")
    assert list(res.to_dict()["metrics"][0]) == AV1_KEYS
    assert [m["dac"] for m in res.to_dict()["metrics"]] == [1.0, 1.0]
    _write_rasters(tmp_path / "half", 1500)
    half = score_argoverse(preds, synthetic, dataset="av1", map_dir=tmp_path / "half")
    assert 0.2 < half.to_dict()["metrics"][0]["dac"] < 0.8
    assert half.to_dict()["metrics"][0]["min_fde"] == res.to_dict()["metrics"][0]["min_fde"]
    with pytest.raises(GroundTruthError, match="shard folders do not record the city"):
        score_argoverse(preds, av1_shards[:2], dataset="av1", map_dir=tmp_path / "all")
    with pytest.raises(GroundTruthError, match=r"0 files MIA_<ID>_driveable_area_mat_<date>.npy"):
        score_argoverse(preds, synthetic, dataset="av1", map_dir=tmp_path)


def test_av2_dac_from_map_polygons(tmp_path: Path, av2_raw: list[Path], av2_shards: dict) -> None:
    preds = _noisy("av2", av2_raw)
    res = score_argoverse(preds, av2_raw, dataset="av2", dac=True)
    d = res.to_dict()["metrics"]
    assert all(0.0 <= m["dac"] <= 1.0 for m in d) and "p_min_ade" not in d[0]
    assert d[0]["min_fde"] == score_argoverse(preds, av2_raw, dataset="av2").to_dict()["metrics"][0]["min_fde"]
    with pytest.raises(GroundTruthError, match="shard folders do not hold the drivable areas"):
        score_argoverse(preds, av2_shards["focal"], dataset="av2", dac=True)


def test_reports(tmp_path: Path, av1_raw: list[Path]) -> None:
    import pyarrow.parquet as pq

    preds = _noisy("av1", av1_raw)
    res = score_argoverse(preds, av1_raw, dataset="av1", config=ForecastingConfig.for_dataset("av1", ks=(6, 3, 1)))
    table = format_table(res)
    assert table.splitlines()[0].split() == ["K", "minADE", "minFDE", "MR", "brier-minFDE", "brier-minADE",
                                             "p-minADE", "p-minFDE", "p-MR", "objects"]
    assert [line.split()[0] for line in table.splitlines()[2:]] == ["6", "3", "1"]
    assert json.loads(write_json(res, tmp_path / "m.json").read_text()) == json.loads(json.dumps(res.to_dict()))
    per = pq.read_table(write_per_agent(res, tmp_path / "a.parquet"))
    assert per.num_rows == preds.num_agents
    assert {"scenario_id", "track_id", "min_fde_k6", "p_miss_k1", "best_mode_k3"} <= set(per.column_names)
    np.testing.assert_allclose(np.mean(per.column("min_fde_k6").to_numpy()), res.metrics.for_k(6).min_fde, rtol=1e-15)
