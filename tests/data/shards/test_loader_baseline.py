"""A consumer of `iter_batches`: a constant-velocity baseline scored with plain numpy on the shard arrays
gives the same ADE/FDE as the same baseline computed in the world frame straight from the Scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.shards.reader import iter_batches
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.womd import read_womd_file

DT_S = 0.1  # WOMD steps are 10 Hz


def cv_errors_from_batch(batch: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample (ADE, FDE) of extrapolating the current velocity, in the agent frame; NaN with no future.

    hist_xy (B, H, 2), hist_vel (B, H, 2), fut_xy (B, F, 2), fut_valid (B, F); the last history step is now.
    """
    now_xy, now_vel = batch["hist_xy"][:, -1].astype(np.float64), batch["hist_vel"][:, -1].astype(np.float64)
    f = batch["fut_xy"].shape[1]
    t = DT_S * np.arange(1, f + 1)  # (F,)
    pred = now_xy[:, None, :] + now_vel[:, None, :] * t[None, :, None]  # (B, F, 2)
    err = np.hypot(*(pred - batch["fut_xy"]).transpose(2, 0, 1))  # (B, F)
    mask = batch["fut_valid"] & batch["hist_valid"][:, -1:]  # re-apply the masks: padding never counts
    count = mask.sum(axis=1)
    ade = np.where(count > 0, np.where(mask, err, 0.0).sum(axis=1) / np.maximum(count, 1), np.nan)
    last = f - 1 - np.argmax(mask[:, ::-1], axis=1)  # last valid future step
    fde = np.where(count > 0, err[np.arange(len(err)), last], np.nan)
    return ade, fde


def cv_errors_from_scene(scene, config: VectorizeConfig) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The same baseline in the world frame, from the Scene's tracks (targets: tracks_to_predict valid now)."""
    tr, cur = scene.tracks, scene.current_index
    ids, ades, fdes = [], [], []
    for t in scene.tracks_to_predict:
        if not tr.valid[t, cur]:
            continue
        steps = np.arange(cur + 1, cur + 1 + config.num_future)
        inside = steps < tr.num_steps
        valid = np.zeros(len(steps), bool)
        valid[inside] = tr.valid[t, steps[inside]]
        truth = np.zeros((len(steps), 2))
        truth[inside] = tr.position[t, steps[inside], :2]
        lead_s = DT_S * np.arange(1, len(steps) + 1)  # (F,)
        pred = tr.position[t, cur, :2] + tr.velocity[t, cur].astype(np.float64) * lead_s[:, None]
        err = np.hypot(*(pred - truth).T)
        ids.append(int(tr.ids[t]))
        ades.append(err[valid].mean() if valid.any() else np.nan)
        fdes.append(err[np.flatnonzero(valid)[-1]] if valid.any() else np.nan)
    return ids, np.array(ades), np.array(fdes)


@pytest.mark.parametrize("fmt", ["parquet", "npz", "arrow"])
@pytest.mark.parametrize("batch_size", [1, 5, 64])
def test_constant_velocity_baseline_through_the_loader(tmp_path: Path, womd_fixture_files: list[Path],
                                                       fmt: str, batch_size: int) -> None:
    config = VectorizeConfig.for_dataset("womd")
    convert_womd(womd_fixture_files, tmp_path / "shards", config, ConversionOptions(fmt=fmt))

    ids, ades, fdes = [], [], []
    for batch in iter_batches(tmp_path / "shards", batch_size=batch_size,
                              columns=["track_id", "hist_xy", "hist_vel", "hist_valid", "fut_xy", "fut_valid"]):
        ade, fde = cv_errors_from_batch(batch)
        ids += batch["track_id"].tolist()
        ades.append(ade)
        fdes.append(fde)

    want_ids, want_ade, want_fde = [], [], []
    for path in womd_fixture_files:
        for rec in read_womd_file(path):
            i, a, f = cv_errors_from_scene(rec.scene, config)
            want_ids += i
            want_ade.append(a)
            want_fde.append(f)

    assert ids == want_ids
    np.testing.assert_allclose(np.concatenate(ades), np.concatenate(want_ade), rtol=0, atol=1e-4)
    np.testing.assert_allclose(np.concatenate(fdes), np.concatenate(want_fde), rtol=0, atol=1e-4)
    mean_ade = np.nanmean(np.concatenate(ades))
    assert 0 < mean_ade < 50  # a sane number: metres over 8 s
    assert mean_ade == pytest.approx(np.nanmean(np.concatenate(want_ade)), abs=1e-4)


def test_real_scenario_baseline(tmp_path: Path, real_womd: Path) -> None:
    config = VectorizeConfig.for_dataset("womd")
    convert_womd([real_womd], tmp_path / "shards", config)
    batch = next(iter_batches(tmp_path / "shards"))
    ade, fde = cv_errors_from_batch(batch)
    ids, want_ade, want_fde = cv_errors_from_scene(next(read_womd_file(real_womd)).scene, config)
    assert batch["track_id"].tolist() == ids == [2320, 1676, 1675]
    np.testing.assert_allclose(ade, want_ade, rtol=0, atol=1e-4)
    np.testing.assert_allclose(fde, want_fde, rtol=0, atol=1e-4)
