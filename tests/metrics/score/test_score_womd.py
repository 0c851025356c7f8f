"""score_womd end to end: raw files vs shards, GT as prediction, noisy predictions, 80 vs 16 points, chunking."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import kemp_metrics.io.womd.predictions as reader
import kemp_metrics.score.womd as womd
from kemp_metrics.errors import PredictionError
from kemp_metrics.io.womd.ground_truth import iter_ground_truth, load_scenario_tracks, resolve_ground_truth
from kemp_metrics.io.womd.predictions import read_predictions
from kemp_metrics.score.womd import score_womd
from kemp_metrics.womd import MotionMetricsConfig

from _support.score_cases import assert_dicts_close, make_predictions, oracle, write_predictions


@pytest.fixture(scope="module")
def noisy(synthetic_tracks, tmp_path_factory):
    rows = make_predictions(synthetic_tracks, seed=1)
    folder = tmp_path_factory.mktemp("noisy")
    return rows, write_predictions(folder / "p16.parquet", rows, hz=2), write_predictions(
        folder / "p80.parquet", rows, hz=10)


def test_raw_files_and_shards_give_identical_results(noisy, synthetic_raw, synthetic_shards):
    _, p16, _ = noisy
    from_raw = score_womd(p16, synthetic_raw)
    from_shards = score_womd(p16, [synthetic_shards])
    assert from_raw.to_dict() == from_shards.to_dict()
    assert from_raw.num_ground_truth_scenarios == from_shards.num_ground_truth_scenarios == 8
    for name in ("min_ade", "min_fde", "miss", "matched_mode", "overlap", "trajectory_type"):
        np.testing.assert_array_equal(getattr(from_raw.evaluation.per_object, name),
                                      getattr(from_shards.evaluation.per_object, name))


def test_ground_truth_sources_are_detected(synthetic_raw, synthetic_shards):
    folder = synthetic_raw[0].parent
    kinds = [s.kind for s in resolve_ground_truth([folder, synthetic_shards, synthetic_shards / "manifest.json"])]
    assert kinds == ["womd-tfrecord", "womd-tfrecord", "shards"]  # the same shard folder twice counts once
    items = list(iter_ground_truth([synthetic_shards], scenario_ids={"synth00000000010"}))
    assert len(items) == 8
    assert [it.scenario_id for it in items if it.tracks is not None] == ["synth00000000010"]


def test_noisy_predictions_match_the_pooled_oracle(noisy, synthetic_tracks, synthetic_raw):
    rows, p16, _ = noisy
    result = score_womd(p16, synthetic_raw)
    assert_dicts_close(result.to_dict(), oracle(synthetic_tracks, rows).to_dict())
    s = result.metrics.summary
    assert s["num_breakdowns"] == len(result.metrics.breakdowns) >= 3
    assert result.evaluation.num_units == 32
    types = result.evaluation.per_object.object_type
    assert s["num_objects"] == int(np.isin(types, [1, 2, 3]).sum()) > 0  # TYPE_OTHER is never reported
    assert 0 < s["min_ade"] < s["min_fde"]
    assert 0 < s["miss_rate"] < 1
    assert 0 < s["map"] < 1


def test_80_and_16_point_inputs_give_the_same_numbers(noisy, synthetic_raw):
    _, p16, p80 = noisy
    a, b = score_womd(p16, synthetic_raw), score_womd(p80, synthetic_raw)
    assert a.to_dict() == b.to_dict()
    np.testing.assert_array_equal(a.evaluation.per_object.min_ade, b.evaluation.per_object.min_ade)


def test_result_does_not_depend_on_chunking_row_order_or_workers(noisy, synthetic_raw, tmp_path):
    rows, p16, _ = noisy
    base = score_womd(p16, synthetic_raw).to_dict()
    assert score_womd(p16, synthetic_raw, chunk_scenarios=1).to_dict() == base
    assert score_womd(p16, list(reversed(synthetic_raw)), chunk_scenarios=3).to_dict() == base
    shuffled = write_predictions(tmp_path / "shuffled.parquet", rows,
                                 order=np.random.default_rng(5).permutation(len(rows["track_id"])),
                                 row_group_size=7)
    assert score_womd(shuffled, synthetic_raw).to_dict() == base
    assert score_womd(p16, synthetic_raw, workers=2).to_dict() == base


def test_with_workers_this_process_aggregates_a_first_part_early(noisy, synthetic_raw, monkeypatch):
    """With worker processes, the first part's units are aggregated once while the others are decoded (to load
    the aggregation's kernels early), and that result is thrown away: the same numbers as without."""
    _, p16, _ = noisy
    base = score_womd(p16, synthetic_raw)
    calls: list[int] = []
    real = womd.aggregate_units

    def counted(evaluation, config):
        calls.append(evaluation.num_units)
        return real(evaluation, config)

    monkeypatch.setattr(womd, "aggregate_units", counted)
    assert score_womd(p16, synthetic_raw).to_dict() == base.to_dict()
    assert calls == [base.evaluation.num_units]  # one process: aggregated once, at the end
    calls.clear()
    with_workers = score_womd(p16, synthetic_raw, workers=2)
    assert with_workers.to_dict() == base.to_dict()
    assert len(calls) == 2 and 0 < calls[0] < calls[1] == base.evaluation.num_units


def test_with_workers_this_process_keeps_the_points_only_as_a_mapping(noisy, synthetic_raw, monkeypatch):
    """The workers match and evaluate from the saved predictions, so the main process drops the points it read
    (most of the predictions' memory) for a mapping of the saved file; a PredictionSet a caller passes in is left
    as it is. The same numbers either way."""
    _, p16, _ = noisy
    seen = []
    real = womd._merge

    def merge(preds, parts, progress):
        seen.append(preds)
        return real(preds, parts, progress)

    monkeypatch.setattr(womd, "_merge", merge)
    base = score_womd(p16, synthetic_raw)
    with_workers = score_womd(p16, synthetic_raw, workers=2)
    assert with_workers.to_dict() == base.to_dict()
    read_here, mapped = seen
    assert not isinstance(read_here.trajectories, np.memmap)
    assert isinstance(mapped.trajectories, np.memmap) and not mapped.trajectories.flags.writeable
    np.testing.assert_array_equal(mapped.trajectories, read_here.trajectories)
    given = read_predictions(p16)
    assert score_womd(given, synthetic_raw, workers=2).to_dict() == base.to_dict()
    assert seen[-1] is given


def test_a_dictionary_scenario_id_column_reads_like_a_string_one(noisy, tmp_path, monkeypatch):
    """Batches that share one dictionary of scenario ids (a file written from a DictionaryArray) have its names
    looked at once; batches with other dictionaries (another file of the folder, another row group) and a plain
    string column give the same PredictionSet, and an empty id in a dictionary is still an error."""
    _, p16, _ = noisy
    plain = read_predictions(p16)
    t = pq.read_table(p16)
    half = t.num_rows // 2
    folder = tmp_path / "dictionary"
    folder.mkdir()
    for i, part in enumerate((t.slice(0, half), t.slice(half))):
        ids = part.column("scenario_id").combine_chunks().dictionary_encode()
        part = part.set_column(0, "scenario_id", ids)
        pq.write_table(part, folder / f"part-{i}.parquet", row_group_size=max(1, part.num_rows // 3))
    assert pa.types.is_dictionary(pq.read_schema(folder / "part-0.parquet").field("scenario_id").type)
    monkeypatch.setattr(reader, "BATCH_ROWS", 5)  # several batches per row group
    got = read_predictions(folder)
    assert got.scenario_ids == plain.scenario_ids
    for name in ("unit_scenario", "track_id", "trajectories", "scores", "num_modes"):
        np.testing.assert_array_equal(getattr(got, name), getattr(plain, name))
    bad = t.set_column(0, "scenario_id", pa.DictionaryArray.from_arrays(
        pa.array(np.r_[np.zeros(t.num_rows - 1, np.int32), 1]), pa.array(["a", ""])))
    pq.write_table(bad, tmp_path / "empty.parquet", row_group_size=7)
    with pytest.raises(PredictionError, match="empty scenario_id"):
        read_predictions(tmp_path / "empty.parquet")


def test_without_a_mode_column_file_order_orders_the_modes(noisy, synthetic_raw, tmp_path):
    rows, p16, _ = noisy
    base = score_womd(p16, synthetic_raw)
    # Rows already in mode order: dropping the column changes nothing.
    same = write_predictions(tmp_path / "nomode.parquet", rows, with_mode=False)
    assert score_womd(same, synthetic_raw).to_dict() == base.to_dict()
    # Reversed file order without a mode column reverses every agent's modes: the first-K order changes.
    rev = write_predictions(tmp_path / "rev.parquet", rows, with_mode=False,
                            order=np.arange(len(rows["track_id"]))[::-1])
    reversed_result = score_womd(rev, synthetic_raw)
    assert (reversed_result.evaluation.per_object.overlap_mode != base.evaluation.per_object.overlap_mode).any()
    assert (reversed_result.evaluation.scores[:, 0] == base.evaluation.scores[:, -1]).all()


def test_ground_truth_as_prediction(synthetic_tracks, synthetic_raw, tmp_path):
    rows = make_predictions(synthetic_tracks, seed=2, exact_first=True)
    # Strictly decreasing scores, the exact mode first: its match is the TP of every unit.
    rows["score"] = (0.9 - 0.1 * rows["mode"]).astype(np.float32)
    result = score_womd(write_predictions(tmp_path / "gt.parquet", rows), synthetic_raw)
    for b in result.metrics.breakdowns:
        assert b.min_ade == 0.0 and b.min_fde == 0.0 and b.miss_rate == 0.0, b
        assert b.map == 1.0 and b.soft_map == 1.0, b
    per = result.evaluation.per_object
    defined = ~np.isnan(per.miss)
    assert defined.any() and (~defined).any()  # gaps in a target's future leave some steps undefined
    assert (per.matched_mode[defined] == 0).all()


def test_real_scenario_ground_truth_as_prediction(real_scenario, tmp_path):
    tracks = load_scenario_tracks([real_scenario])
    assert [st.scenario_id for st in tracks] == ["637f20cafde22ff8"]
    rows = make_predictions(tracks, seed=3, exact_first=True)
    rows["score"] = (0.9 - 0.1 * rows["mode"]).astype(np.float32)
    result = score_womd(write_predictions(tmp_path / "real.parquet", rows), [real_scenario])
    assert {(b.object_type, b.num_objects) for b in result.metrics.breakdowns} == {("VEHICLE", 2), ("PEDESTRIAN", 1)}
    for b in result.metrics.breakdowns:
        assert (b.min_ade, b.min_fde, b.miss_rate, b.map, b.soft_map) == (0.0, 0.0, 0.0, 1.0, 1.0), b
    noisy = make_predictions(tracks, seed=4, noise_m=4.0)
    res = score_womd(write_predictions(tmp_path / "real_noisy.parquet", noisy), [real_scenario])
    assert_dicts_close(res.to_dict(), oracle(tracks, noisy).to_dict())
    assert res.metrics.summary["min_ade"] > 0


def test_trajectory_rules_2021(noisy, synthetic_tracks, synthetic_raw):
    rows, p16, _ = noisy
    cfg = MotionMetricsConfig(trajectory_rules="2021")
    result = score_womd(p16, synthetic_raw, config=cfg)
    assert result.metrics.config.trajectory_rules == "2021"
    assert_dicts_close(result.to_dict(), oracle(synthetic_tracks, rows, cfg).to_dict())


def test_json_report_shape(noisy, synthetic_raw):
    _, p16, _ = noisy
    d = score_womd(p16, synthetic_raw).to_dict()
    assert set(d) == {"dataset", "metrics", "summary"}
    assert d["dataset"] == "womd"
    keys = {"object_type", "measurement_step", "horizon_s", "min_ade", "min_fde", "miss_rate", "overlap_rate",
            "map", "soft_map", "num_objects"}
    for m in d["metrics"]:
        assert set(m) == keys
        assert m["num_objects"] > 0
        assert (m["measurement_step"], m["horizon_s"]) in {(5, 3.0), (9, 5.0), (15, 8.0)}
        assert all(math.isfinite(m[k]) for k in keys - {"object_type"})
    assert {"num_breakdowns", "min_ade", "min_fde", "miss_rate", "overlap_rate", "map", "soft_map",
            "num_objects"} == set(d["summary"])
    assert d["summary"]["soft_map"] == pytest.approx(np.mean([m["soft_map"] for m in d["metrics"]]))


def test_raw_files_and_a_shard_folder_mixed_with_worker_processes(synthetic_raw, synthetic_tracks, tmp_path):
    """Raw files go to two worker processes, the shard folder between them is read here: same numbers."""
    from kemp_data.conversion import convert_womd
    from kemp_data.womd.synthetic import write_synthetic_file

    extra = tmp_path / "extra.tfrecord"
    write_synthetic_file(extra, [40, 41, 42], num_tracks=30, num_map_points=400)
    shards = tmp_path / "extra_shards"
    convert_womd([extra], shards)
    tracks = [*synthetic_tracks, *load_scenario_tracks([extra])]
    rows = make_predictions(tracks, seed=9)
    path = write_predictions(tmp_path / "mixed.parquet", rows)
    mixed = [synthetic_raw[0], shards, synthetic_raw[1]]
    in_process = score_womd(path, mixed, workers=1)
    with_workers = score_womd(path, mixed, workers=2, chunk_scenarios=2)
    assert in_process.to_dict() == with_workers.to_dict() == score_womd(path, [*synthetic_raw, extra]).to_dict()
    assert in_process.num_ground_truth_scenarios == 11
    np.testing.assert_array_equal(in_process.difficulty, with_workers.difficulty)
    assert_dicts_close(in_process.to_dict(), oracle(tracks, rows).to_dict())


WORKER_OUTPUT = """
import multiprocessing
from kemp_metrics.io.workers import worker_processes

if __name__ == "__main__":
    with worker_processes(2) as pool:
        futures = [pool.submit(print, f"worker line {i}") for i in range(4)]
        assert [f.result() for f in futures] == [None] * 4
    print("still running:", len(multiprocessing.active_children()), flush=True)
"""


def test_worker_processes_end_without_teardown_but_keep_their_output(tmp_path):
    """A worker ends with os._exit once its pool is closed (no interpreter teardown to wait for): what it
    printed into a block-buffered pipe is not lost, and every worker has exited when close returns."""
    import subprocess
    import sys

    script = tmp_path / "workers.py"
    script.write_text(WORKER_OUTPUT)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert sorted(lines[:-1]) == [f"worker line {i}" for i in range(4)] and lines[-1] == "still running: 0"


EXIT_NOW = """
import atexit, sys
atexit.register(lambda: open(sys.argv[1], "w").write("teardown ran"))
from kemp_metrics.io.workers import _init_worker
_init_worker(())
print("printed, not flushed")
"""


def test_a_worker_skips_the_teardown_registered_before_it(tmp_path):
    """What a worker's initializer arranges: at exit its output is flushed and the process ends at once, so the
    exit handlers registered before (numba's, LLVM's, Arrow's; here a marker) never run."""
    import subprocess
    import sys

    marker = tmp_path / "marker"
    proc = subprocess.run([sys.executable, "-c", EXIT_NOW, str(marker)], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "printed, not flushed\n" and not marker.exists()
