"""Training: deterministic on the CPU, resume = uninterrupted, checkpoints that refuse mismatches, logs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from _support.model_cases import TORCH_MISSING  # no torch needed
from _support.strict import require_module

torch = require_module("torch", TORCH_MISSING)

from kemp_model.checkpoint import CheckpointError, load_checkpoint, load_model, save_checkpoint  # noqa: E402
from kemp_model.config import TrainConfig  # noqa: E402
from kemp_model.data import ShardDataset  # noqa: E402
from kemp_model.model import KempModel  # noqa: E402
from kemp_model.predict import predict  # noqa: E402
from kemp_model.train import train  # noqa: E402

from _support.model_cases import argoverse_shards, tiny_model_config, train_tiny  # noqa: E402

pytestmark = pytest.mark.slow  # training runs: the fast tier (-m "not slow") leaves it out


def weights(run: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "last.pt")["model"]


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]), k
        elif isinstance(a[k], dict):
            assert_same(a[k], b[k])
        else:
            assert a[k] == b[k], k


@pytest.mark.parametrize("variant", ["KEMP-I-LSTM", "KEMP-S"])
def test_deterministic_with_a_fixed_seed(tmp_path: Path, womd_shards: Path, variant: str) -> None:
    a = train_tiny(womd_shards, tmp_path / "a", variant, steps=5)
    b = train_tiny(womd_shards, tmp_path / "b", variant, steps=5)
    c = train_tiny(womd_shards, tmp_path / "c", variant, steps=5, seed=1)
    assert a.step == b.step == 5
    assert_same(weights(tmp_path / "a"), weights(tmp_path / "b"))
    assert a.last_train == b.last_train
    assert any(not torch.equal(x, y) for x, y in zip(weights(tmp_path / "a").values(),
                                                      weights(tmp_path / "c").values(), strict=True))
    assert c.step == 5


@pytest.mark.parametrize("variant", ["KEMP-I-MLP", "KEMP-S"])
def test_resume_equals_an_uninterrupted_run(tmp_path: Path, womd_shards: Path, variant: str) -> None:
    # 12 samples in batches of 5: epochs of 3 batches, so step 4 stops inside the second epoch.
    train_tiny(womd_shards, tmp_path / "full", variant, steps=7, lr_halving_steps=3)
    train_tiny(womd_shards, tmp_path / "part", variant, steps=4, lr_halving_steps=3)
    part = load_checkpoint(tmp_path / "part" / "last.pt")
    assert part["progress"] == {"step": 4, "epoch": 1, "batch_in_epoch": 1}
    resumed = train_tiny(womd_shards, tmp_path / "part", variant, steps=7, lr_halving_steps=3, resume=True)
    assert resumed.step == 7
    full, again = load_checkpoint(tmp_path / "full" / "last.pt"), load_checkpoint(tmp_path / "part" / "last.pt")
    assert_same(full["model"], again["model"])
    assert_same(full["optimizer"], again["optimizer"])
    assert full["scheduler"] == again["scheduler"] and full["progress"] == again["progress"]
    assert again["optimizer"]["param_groups"][0]["lr"] == pytest.approx(3e-4 / 4)  # halved at steps 3 and 6


@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")
def test_with_loader_workers_runs_are_repeatable_and_resume_exactly(tmp_path: Path, womd_shards: Path) -> None:
    """2 persistent data-loader workers over several epochs (12 samples: 4 batches an epoch): two runs agree,
    and a run stopped inside an epoch and resumed equals the uninterrupted one (the workers see each epoch)."""
    kw = {"num_workers": 2, "lr_halving_steps": 3}
    a = train_tiny(womd_shards, tmp_path / "a", "KEMP-I-MLP", steps=9, **kw)
    train_tiny(womd_shards, tmp_path / "b", "KEMP-I-MLP", steps=9, **kw)
    assert a.step == 9
    assert_same(weights(tmp_path / "a"), weights(tmp_path / "b"))
    train_tiny(womd_shards, tmp_path / "part", "KEMP-I-MLP", steps=6, **kw)
    assert load_checkpoint(tmp_path / "part" / "last.pt")["progress"] == {"step": 6, "epoch": 1,
                                                                           "batch_in_epoch": 2}
    train_tiny(womd_shards, tmp_path / "part", "KEMP-I-MLP", steps=9, resume=True, **kw)
    assert_same(weights(tmp_path / "a"), weights(tmp_path / "part"))


def test_run_directory_logs_and_validation(tmp_path: Path, womd_shards: Path) -> None:
    result = train_tiny(womd_shards, tmp_path / "run", steps=4, val=(womd_shards,), val_every=2, checkpoint_every=2)
    run = tmp_path / "run"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step-00000002.pt", "step-00000004.pt"]
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["variant"] == "KEMP-I-LSTM" and config["training"]["max_steps"] == 4
    assert config["dataset"] == "womd" and config["shard_schema_version"] == 2
    events = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events if e["event"] != "checkpoint"] == ["start", "train", "val", "train", "val",
                                                                          "end"]
    train_events = [e for e in events if e["event"] == "train"]
    assert [e["step"] for e in train_events] == [2, 4]
    assert all(e["loss"] > 0 and e["samples_per_s"] > 0 for e in train_events)
    val = [e for e in events if e["event"] == "val"][-1]
    assert val["samples"] == 12 and val["min_ade"] > 0 and 0 <= val["miss_rate"] <= 1
    assert result.last_val["min_ade"] == val["min_ade"]
    import kemp_metrics.score.womd  # noqa: F401 - kemp's own module: a broken import fails
    assert 0 <= val["womd_map"] <= 1 and val["womd_min_ade"] > 0


def test_run_directory_refusals(tmp_path: Path, womd_shards: Path) -> None:
    train_tiny(womd_shards, tmp_path / "run", steps=2)
    with pytest.raises(FileExistsError, match=r"already holds a run .* \(--resume\)"):
        train_tiny(womd_shards, tmp_path / "run", steps=2)
    with pytest.raises(CheckpointError, match="model config differs .*hidden_size: 16 != 24"):
        train_tiny(womd_shards, tmp_path / "run", steps=3, resume=True, model_kw={"hidden_size": 24})
    with pytest.raises(CheckpointError, match="training config differs .*batch_size: 5 != 4"):
        train_tiny(womd_shards, tmp_path / "run", steps=3, resume=True, batch_size=4)
    with pytest.raises(FileNotFoundError, match="no last.pt to resume"):
        train_tiny(womd_shards, tmp_path / "new", steps=3, resume=True)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        train_tiny(womd_shards, tmp_path / "busy", steps=1)
    assert train_tiny(womd_shards, tmp_path / "run", steps=3, resume=True, log_every=1).step == 3  # RESUMABLE


def test_checkpoint_round_trip(tmp_path: Path, womd_shards: Path, womd_batch: dict) -> None:
    train_tiny(womd_shards, tmp_path / "run", "KEMP-S", steps=2)
    model, meta = load_model(tmp_path / "run" / "last.pt")
    assert meta["model_config"] == tiny_model_config("KEMP-S")
    assert meta["train_config"].batch_size == 5 and meta["dataset"] == "womd"
    assert (meta["num_history"], meta["num_future"], meta["shard_schema_version"]) == (11, 80, 2)
    again = KempModel(meta["model_config"])
    again.load_state_dict(meta["model"])
    again.eval()
    with torch.no_grad():
        a, b = model(womd_batch), again(womd_batch)
    assert torch.equal(a.mean, b.mean) and torch.equal(a.logits, b.logits)
    # save_checkpoint without training state, loaded back
    save_checkpoint(tmp_path / "bare.pt", model=model, train_config=None, dataset="womd")
    bare, meta = load_model(tmp_path / "bare.pt")
    assert meta["train_config"] is None and meta["optimizer"] is None
    assert all(torch.equal(x, y) for x, y in zip(bare.state_dict().values(), model.state_dict().values(), strict=True))


def test_checkpoint_refusals(tmp_path: Path, womd_shards: Path) -> None:
    train_tiny(womd_shards, tmp_path / "run", steps=1)
    data = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    for key, value, match in (("shard_schema_version", 0, "shard schema 'kemp-shards' version 0, but this kemp "
                                                          "reads 'kemp-shards' version 2"),
                              ("format_version", 9, "checkpoint format version 9"),
                              ("architecture_version", 0, "a model of architecture version 0"),
                              ("format", "other", "not a kemp model checkpoint")):
        torch.save({**data, key: value}, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match=match):
            load_checkpoint(tmp_path / "bad.pt")
    torch.save({**data, "model_config": {**data["model_config"], "num_keyframes": 3}}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="invalid config in the checkpoint .*does not divide"):
        load_checkpoint(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable kemp checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="model config differs"):
        load_checkpoint(tmp_path / "run" / "last.pt", expected_model=tiny_model_config("MLP"))


def test_a_checkpoint_refuses_shards_of_other_horizons(tmp_path: Path, womd_shards: Path) -> None:
    train_tiny(womd_shards, tmp_path / "run", steps=1)
    av1 = argoverse_shards(tmp_path, "av1")
    with pytest.raises(CheckpointError, match=r"trained for 11 history / 80 future steps \(womd\), but the shards "
                                              r"have 20 / 30 \(av1\)"):
        predict([tmp_path / "run" / "last.pt"], [av1], tmp_path / "p.parquet", device="cpu")


def test_validation_shards_must_match(tmp_path: Path, womd_shards: Path) -> None:
    av1 = argoverse_shards(tmp_path, "av1")
    with pytest.raises(ValueError, match="validation shards are av1 20/30 steps, training shards womd 11/80"):
        train_tiny(womd_shards, tmp_path / "run", steps=1, val=(av1,))


def test_keyframes_must_divide_the_shards_horizon(tmp_path: Path) -> None:
    av1 = argoverse_shards(tmp_path, "av1")  # T = 30: k = 4 does not divide it
    with pytest.raises(ValueError, match="num_keyframes 4 does not divide the 30 future steps"):
        train([av1], tmp_path / "run", tiny_model_config("KEMP-I-LSTM", 4), TrainConfig(max_steps=1), echo=None)


def test_dataset_order_is_what_training_sees(womd_shards: Path) -> None:
    """The trainer's data stream is the dataset's seeded shuffled stream (what makes resume exact)."""
    ds = ShardDataset([womd_shards], 5, shuffle=True, seed=0, buffer_size=8, meta=True)
    ds.set_epoch(1)
    first = [list(b["track_id"]) for b in ds]
    ds.set_epoch(1)
    assert first == [list(b["track_id"]) for b in ds]
