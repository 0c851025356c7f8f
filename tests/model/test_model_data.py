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


def per_sample_shuffle(chunks: list[dict[str, np.ndarray]], capacity: int, rng: np.random.Generator) -> list[dict]:
    """The classic shuffle buffer, one sample at a time (the loop ShuffleBuffer plays a record batch at once)."""
    buffer: list[dict] = []
    out = []
    for chunk in chunks:
        for r in range(len(chunk["x"])):
            sample = {k: v[r].copy() if v.ndim > 1 else v[r] for k, v in chunk.items()}
            if len(buffer) < capacity:
                buffer.append(sample)
            else:
                j = int(rng.integers(capacity))
                out.append(buffer[j])
                buffer[j] = sample
    out += [buffer[j] for j in rng.permutation(len(buffer))]
    return out


@pytest.mark.parametrize("capacity", [1, 2, 7, 64, 500])
def test_shuffle_buffer_moves_columns_in_the_per_sample_order(capacity: int) -> None:
    """Chunks of 0 to 40 rows, many slots drawn twice within one chunk; every column, strings included."""
    from kemp_model.data import ShuffleBuffer

    make = np.random.default_rng(capacity)
    chunks, start = [], 0
    for n in make.integers(0, 41, size=25):
        ids = np.arange(start, start + n)
        chunks.append({"x": ids, "xy": np.stack([ids, -ids], axis=1).astype(np.float32)[:, None, :].repeat(3, 1),
                       "name": np.array([f"s{i}" for i in ids], dtype=object)})
        start += n
    want = per_sample_shuffle(chunks, capacity, np.random.default_rng([5, capacity]))
    buffer = ShuffleBuffer(capacity, np.random.default_rng([5, capacity]))
    parts = [buffer.exchange(c) for c in chunks] + [buffer.drain()]
    got = {k: np.concatenate([p[k] for p in parts if k in p]) for k in ("x", "xy", "name")}
    assert got["x"].tolist() == [s["x"] for s in want] and sorted(got["x"]) == list(range(start))
    assert np.array_equal(got["xy"], np.stack([s["xy"] for s in want]))
    assert got["name"].tolist() == [s["name"] for s in want]
    assert buffer.filled == 0 and len(buffer.drain()["x"]) == 0  # emptied by the drain


@pytest.mark.parametrize(("batch_size", "buffer_size", "min_travel_m"), [(1, 1, 0.0), (4, 6, 0.0), (5, 1000, 0.0),
                                                                         (3, 5, 2.0)])
def test_batches_are_the_per_sample_loops(womd_shards: Path, batch_size: int, buffer_size: int,
                                          min_travel_m: float) -> None:
    """Whole epochs against the per-sample loop over the same record batches: the same samples in the same
    batches, every column; tensors contiguous and writable (Arrow's read-only buffers are never handed out)."""
    from kemp_data.shards.reader import iter_batches
    from kemp_model.data import travel

    ds = ShardDataset([womd_shards], batch_size, shuffle=True, seed=2, buffer_size=buffer_size, meta=True,
                      max_neighbors=5, max_map_segments=9, min_travel_m=min_travel_m)
    got = epoch(ds, 3)
    ds.set_epoch(3)
    shards, _ = ds._my_shards()
    chunks = []
    for folder, index in shards:  # the reference reads the record batches itself, and cuts and filters them
        for chunk in iter_batches(folder, 128, ds.columns, shards=[index]):
            chunk = {k: v[:, :5] if k.startswith("nbr_") else v[:, :9] if k.startswith("map_") else v
                     for k, v in chunk.items()}
            keep = travel(chunk) >= min_travel_m
            chunks.append({"x": np.arange(keep.sum()), **{k: v[keep] for k, v in chunk.items()}})
    want = per_sample_shuffle(chunks, buffer_size, np.random.default_rng([2, 3, 0, 1]))
    assert [len(b["track_id"]) for b in got] == [len(want[i : i + batch_size]) for i in range(0, len(want), batch_size)]
    assert sum(len(b["track_id"]) for b in got) == len(want) > 0
    for i, b in enumerate(got):
        rows = want[i * batch_size : (i + 1) * batch_size]
        for k, v in b.items():
            stacked = np.stack([r[k] for r in rows])
            if isinstance(v, torch.Tensor):
                assert v.is_contiguous() and v.numpy().flags.writeable, k
                assert np.array_equal(v.numpy(), stacked), k
            else:
                assert np.array_equal(v, stacked), k


def test_each_file_is_crc_checked_once_per_process_unless_it_changes(tmp_path: Path, womd_fixture_files: list[Path],
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The first epoch checks every file's CRC-32C, the next ones only their size, until a file is another one:
    damaged in place (a new modification time) it is named in the next epoch, never read as other numbers."""
    import os

    import kemp_data.shards.manifest as manifest
    from kemp_data.shards.reader import ShardError

    folder = tmp_path / "arrow"
    convert_womd(womd_fixture_files, folder, options=ConversionOptions(fmt="arrow"))
    checked: list[str] = []
    real = manifest.crc32c_file
    monkeypatch.setattr(manifest, "crc32c_file", lambda path: checked.append(Path(path).name) or real(path))
    ds = ShardDataset([folder], 4, shuffle=True, meta=True)
    first = keys(epoch(ds, 0))
    assert sorted(checked) == sorted(p.name for p in (folder / "samples").iterdir()) and len(checked) == 2
    assert sorted(keys(epoch(ds, 1))) == sorted(first) and len(checked) == 2  # sizes only
    victim = sorted((folder / "samples").iterdir())[0]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    stat = victim.stat()
    victim.write_bytes(bytes(data))
    os.utime(victim, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))
    with pytest.raises(ShardError, match=f"{victim.name}: damaged: CRC-32C"):
        epoch(ds, 2)


def test_epochs_and_iterators_at_once_do_not_share_a_buffer(womd_shards: Path) -> None:
    """The shuffle buffer's memory is reused from epoch to epoch, never by two iterators at once; a pickled
    dataset (a spawned worker's copy) carries none of it."""
    import pickle

    ds = ShardDataset([womd_shards], 3, shuffle=True, seed=4, buffer_size=5, meta=True)
    alone = [keys(epoch(ds, e)) for e in (0, 1)]
    assert [keys(epoch(ds, e)) for e in (0, 1)] == alone  # a reused buffer gives the same epochs
    ds.set_epoch(0)
    a, b = iter(ds), iter(ds)
    together = [(next(a), next(b)) for _ in range(3)]
    assert [k for x, _ in together for k in keys([x])] == alone[0][:9]
    assert [k for _, y in together for k in keys([y])] == alone[0][:9]
    list(a), list(b)
    assert "hist_xy" in ds._buffer_store and ds._verified  # kept for the next epoch
    copy = pickle.loads(pickle.dumps(ds))
    assert copy._buffer_store == {} and copy._verified == {} and keys(epoch(copy, 1)) == alone[1]


def test_a_later_epoch_never_writes_into_batches_handed_out(womd_shards: Path) -> None:
    """The buffer's memory is reused by the next epoch: the tensors of an epoch, kept, stay as they were."""
    ds = ShardDataset([womd_shards], 3, shuffle=True, seed=5, buffer_size=4, meta=True)
    kept = epoch(ds, 0)
    copies = [{k: v.clone() if isinstance(v, torch.Tensor) else v.copy() for k, v in b.items()} for b in kept]
    epoch(ds, 1)
    epoch(ds, 2)
    for b, c in zip(kept, copies, strict=True):
        for k, v in b.items():
            assert (torch.equal(v, c[k]) if isinstance(v, torch.Tensor) else np.array_equal(v, c[k])), k


def test_folders_of_other_shapes_are_refused_in_one_line(tmp_path: Path, womd_fixture_files: list[Path],
                                                         womd_shards: Path) -> None:
    """Shards converted with other cuts cannot be batched together: one line naming both folders, unless the
    dataset's own cut makes them agree."""
    from kemp_data.vectorize.config import VectorizeConfig

    other = tmp_path / "fewer-neighbours"
    convert_womd(womd_fixture_files, other, VectorizeConfig(max_neighbors=8))
    with pytest.raises(ValueError, match=f"{other}: column nbr_xy is float32 \\(8, 11, 2\\), but {womd_shards} has "
                                         f"float32 \\(64, 11, 2\\)"):
        ShardDataset([womd_shards, other], 4)
    both = ShardDataset([womd_shards, other], 4, max_neighbors=8, meta=True)
    n = len(read_all(womd_shards, columns=["track_id"])["track_id"])
    assert sum(len(b["track_id"]) for b in epoch(both)) == 2 * n


def test_a_shard_is_crc_checked_again_after_its_folder_is_rewritten(tmp_path: Path, womd_fixture_files: list[Path],
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """The identity of a checked file includes its manifest entry: a folder converted again is checked again,
    and a file that cannot be read is never taken as checked."""
    import kemp_data.shards.manifest as manifest
    from kemp_data.shards.reader import ShardError

    folder = tmp_path / "shards"
    convert_womd(womd_fixture_files, folder, options=ConversionOptions(fmt="arrow"))
    checked: list[str] = []
    real = manifest.crc32c_file
    monkeypatch.setattr(manifest, "crc32c_file", lambda path: checked.append(Path(path).name) or real(path))
    ds = ShardDataset([folder], 4)
    epoch(ds, 0)
    assert len(checked) == 2
    convert_womd(womd_fixture_files, folder, options=ConversionOptions(fmt="arrow", compression="none",
                                                                       overwrite=True))
    epoch(ds, 1)
    assert len(checked) == 4  # the new files, checked
    assert ds._identity(str(tmp_path / "missing"), 0) is None
    victim = sorted((folder / "samples").iterdir())[0]
    victim.unlink()
    with pytest.raises(ShardError, match=f"{victim.name}: missing"):
        epoch(ds, 2)
