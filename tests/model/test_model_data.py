"""The IterableDataset over shard folders: every sample once per epoch, workers splitting shards, seeded
shuffling across shards through a bounded buffer, horizons from the manifest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _support.model_cases import TORCH_MISSING  # no torch needed
from _support.strict import require_module

torch = require_module("torch", TORCH_MISSING)

from kemp_data.conversion import ConversionOptions, convert_womd  # noqa: E402
from kemp_data.shards.reader import read_all  # noqa: E402
from kemp_model.data import ShardDataset, make_loader, read_shard_info  # noqa: E402

from _support.model_cases import argoverse_shards  # noqa: E402

FORK_WARNING = "ignore:This process .* is multi-threaded:DeprecationWarning"  # Python >= 3.12 on fork with threads


def keys(batches: list[dict]) -> list[tuple[str, int]]:
    return [(str(s), int(t)) for b in batches for s, t in zip(b["scenario_id"], b["track_id"], strict=True)]


def epoch(ds: ShardDataset, e: int = 0, workers: int = 0) -> list[dict]:
    ds.set_epoch(e)
    return list(make_loader(ds, workers))


@pytest.fixture(scope="module")
def all_keys(womd_shards: Path) -> list[tuple[str, int]]:
    rows = read_all(womd_shards, columns=["scenario_id", "track_id"])
    return [(str(s), int(t)) for s, t in zip(rows["scenario_id"], rows["track_id"], strict=True)]


@pytest.mark.parametrize("batch_size", [1, 5, 64])
def test_in_order_without_shuffling(womd_shards: Path, all_keys: list, batch_size: int) -> None:
    batches = epoch(ShardDataset([womd_shards], batch_size, meta=True))
    assert keys(batches) == all_keys
    assert [len(b["track_id"]) for b in batches[:-1]] == [batch_size] * (len(batches) - 1)
    b = batches[0]
    assert b["hist_xy"].dtype == torch.float32 and b["hist_xy"].shape[1:] == (11, 2)
    assert b["fut_xy"].shape[1:] == (80, 2) and b["fut_valid"].dtype == torch.bool
    assert b["map_xy"].shape[1:] == (256, 20, 2)
    assert isinstance(b["origin_x"], np.ndarray) and b["origin_x"].dtype == np.float64


def test_shuffling_is_seeded_per_epoch_and_covers_every_sample(womd_shards: Path, all_keys: list) -> None:
    ds = ShardDataset([womd_shards], 4, shuffle=True, seed=7, buffer_size=6, meta=True)
    e0, e0_again, e1 = keys(epoch(ds, 0)), keys(epoch(ds, 0)), keys(epoch(ds, 1))
    assert sorted(e0) == sorted(all_keys) == sorted(e1)
    assert e0 == e0_again
    assert e0 != e1 and e0 != all_keys
    other_seed = keys(epoch(ShardDataset([womd_shards], 4, shuffle=True, seed=8, buffer_size=6, meta=True)))
    assert other_seed != e0


def test_the_buffer_bounds_how_far_a_sample_moves(womd_shards: Path) -> None:
    """Buffer size 1 keeps the (shard-permuted) read order; with size b a sample leaves at most b places
    after it was read, and samples of both shards mix."""
    read_order = keys(epoch(ShardDataset([womd_shards], 3, shuffle=True, seed=1, buffer_size=1, meta=True)))
    ds = ShardDataset([womd_shards], 3, shuffle=True, seed=1, buffer_size=4, meta=True)
    out = keys(epoch(ds))
    assert sorted(out) == sorted(read_order) and out != read_order
    for pos, key in enumerate(out):
        assert pos <= read_order.index(key) + 4
    first_shard = {k[0] for k in read_order[:6]}
    assert any(k[0] not in first_shard for k in out[:6])  # the first six come from more than one shard


@pytest.mark.filterwarnings(FORK_WARNING)
@pytest.mark.parametrize("shuffle", [False, True], ids=["ordered", "shuffled"])
def test_workers_split_the_shards(womd_shards: Path, all_keys: list, shuffle: bool) -> None:
    ds = ShardDataset([womd_shards], 2, shuffle=shuffle, seed=3, meta=True)
    two = keys(epoch(ds, workers=2))
    assert sorted(two) == sorted(all_keys)  # each sample exactly once
    assert two == keys(epoch(ds, workers=2))  # a fixed order for a fixed worker count
    first_batches = epoch(ds, workers=2)[:2]  # worker 0's first batch, then worker 1's: different shards
    scenarios = [{str(s) for s in b["scenario_id"]} for b in first_batches]
    assert scenarios[0].isdisjoint(scenarios[1])


@pytest.mark.filterwarnings(FORK_WARNING)
def test_persistent_workers_give_each_epoch_what_a_new_loader_gives(womd_shards: Path, all_keys: list) -> None:
    """The trainer's loader keeps its 2 workers across epochs; set_epoch still reaches them (shared memory)."""
    ds = ShardDataset([womd_shards], 2, shuffle=True, seed=3, buffer_size=4, meta=True)
    fresh = [keys(epoch(ds, e, workers=2)) for e in range(3)]
    loader = make_loader(ds, 2, persistent=True)
    assert loader.persistent_workers
    got = []
    for e in range(3):
        ds.set_epoch(e)
        got.append(keys(list(loader)))
    assert got == fresh and got[0] != got[1] and sorted(got[2]) == sorted(all_keys)
    ds.set_epoch(1)  # an epoch again, out of order: the same batches as before
    assert keys(list(loader)) == fresh[1]


def test_neighbours_and_map_are_cut_to_the_nearest(womd_shards: Path) -> None:
    full = epoch(ShardDataset([womd_shards], 64))[0]
    cut = epoch(ShardDataset([womd_shards], 64, max_neighbors=3, max_map_segments=5))[0]
    assert cut["nbr_xy"].shape[1:] == (3, 11, 2) and cut["nbr_type"].shape[1:] == (3,)
    assert cut["map_xy"].shape[1:] == (5, 20, 2) and cut["map_type"].shape[1:] == (5,)
    assert torch.equal(cut["nbr_xy"], full["nbr_xy"][:, :3]) and torch.equal(cut["map_valid"], full["map_valid"][:, :5])
    assert "scenario_id" not in cut


def test_npz_shards(tmp_path: Path, womd_fixture_files: list[Path], all_keys: list) -> None:
    convert_womd(womd_fixture_files, tmp_path / "npz", options=ConversionOptions(fmt="npz"))
    assert keys(epoch(ShardDataset([tmp_path / "npz"], 5, meta=True))) == all_keys


@pytest.mark.parametrize("shuffle", [False, True])
def test_arrow_shards_give_the_parquet_batches(tmp_path: Path, womd_fixture_files: list[Path], womd_shards: Path,
                                               shuffle: bool) -> None:
    convert_womd(womd_fixture_files, tmp_path / "arrow", options=ConversionOptions(fmt="arrow"))
    kwargs = {"meta": True, "shuffle": shuffle, "seed": 3, "buffer_size": 4}
    got = epoch(ShardDataset([tmp_path / "arrow"], 5, **kwargs), 1)
    want = epoch(ShardDataset([womd_shards], 5, **kwargs), 1)
    assert len(got) == len(want) > 1
    for g, w in zip(got, want, strict=True):
        assert set(g) == set(w)
        for k in w:
            if isinstance(w[k], torch.Tensor):
                assert g[k].dtype == w[k].dtype and torch.equal(g[k], w[k]), k
            else:
                assert g[k].dtype == w[k].dtype and np.array_equal(g[k], w[k]), k


@pytest.mark.parametrize(("dataset", "h", "f"), [("av1", 20, 30), ("av2", 50, 60)])
def test_argoverse_horizons_come_from_the_manifest(tmp_path: Path, dataset: str, h: int, f: int) -> None:
    shards = argoverse_shards(tmp_path, dataset)
    info = read_shard_info([shards])
    assert (info.dataset, info.num_history, info.num_future, info.num_samples) == (dataset, h, f, 3)
    assert len(info.shards) == 2
    batch = epoch(ShardDataset([shards], 8, shuffle=True))[0]
    assert batch["hist_xy"].shape == (3, h, 2) and batch["fut_xy"].shape == (3, f, 2)


def test_one_dataset_per_run(tmp_path: Path, womd_shards: Path) -> None:
    av1 = argoverse_shards(tmp_path, "av1")
    with pytest.raises(ValueError, match="one run reads one dataset"):
        ShardDataset([womd_shards, av1], 4)
    with pytest.raises(ValueError, match="no kemp shard folder|no manifest"):
        ShardDataset([tmp_path], 4)


def test_iter_batches_reads_chosen_shards(womd_shards: Path, all_keys: list) -> None:
    """kemp_data's reader option the workers use: `shards=` picks manifest entries, in the order given."""
    from kemp_data.shards.reader import ShardError, iter_batches

    def read(shards: list[int]) -> list[tuple[str, int]]:
        return [(str(s), int(t)) for b in iter_batches(womd_shards, 4, ["scenario_id", "track_id"], shards=shards)
                for s, t in zip(b["scenario_id"], b["track_id"], strict=True)]

    assert read([0]) + read([1]) == all_keys == read([0, 1])
    assert read([1, 0]) == read([1]) + read([0])
    assert read([]) == []
    with pytest.raises(ShardError, match="no shard 2 .*has 2"):
        read([2])
