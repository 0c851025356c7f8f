"""Helpers shared by the model tests (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

from pathlib import Path

TORCH_MISSING = "torch is not installed (the optional 'model' extra: pip install 'kemp[model]')"


def tiny_model_config(variant: str = "KEMP-I-LSTM", k: int | None = None, **kw):
    from kemp_model.config import ModelConfig

    base = {"hidden_size": 16, "num_modes": 3, "max_neighbors": 8, "max_map_segments": 16, "num_mcg_blocks": 1}
    return ModelConfig(variant=variant, num_keyframes=k, **{**base, **kw})


def train_tiny(shards: Path, run_dir: Path, variant: str = "KEMP-I-LSTM", k: int | None = None, *,
               steps: int = 4, resume: bool = False, val: tuple[Path, ...] = (), model_kw: dict | None = None,
               **train_kw):
    """A few steps of a tiny model on the shards (quiet)."""
    from kemp_model.config import TrainConfig
    from kemp_model.train import train

    tc = TrainConfig(**{"batch_size": 5, "max_steps": steps, "log_every": 2, "val_every": 0, "checkpoint_every": 0,
                        "shuffle_buffer": 8, "device": "cpu", **train_kw})
    from kemp_model.data import read_shard_info

    info = read_shard_info([shards])
    cfg = tiny_model_config(variant, k, num_history=info.num_history, num_future=info.num_future, **(model_kw or {}))
    return train([shards], run_dir, cfg, tc, val_folders=val, resume=resume, echo=None)


def random_batch(b: int = 4, h: int = 11, t: int = 80, a: int = 6, m: int = 10, p: int = 20, seed: int = 0) -> dict:
    """A batch of random inputs shaped like the shards' columns, with some padding and invalid steps."""
    import torch

    g = torch.Generator().manual_seed(seed)

    def rnd(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g)

    def mask(*shape: int, p_true: float = 0.8) -> torch.Tensor:
        return torch.rand(*shape, generator=g) < p_true

    hist_valid = mask(b, h)
    hist_valid[:, -1] = True  # every target is observed now
    nbr_valid = mask(b, a, h)
    nbr_valid[:, -2:] = False  # padding rows
    map_valid = mask(b, m, p)
    map_valid[:, -3:] = False
    fut_valid = mask(b, t, p_true=0.9)
    fut_valid[-1] = False  # a sample without any future (a test split): it must not count
    batch = {
        "hist_xy": rnd(b, h, 2) * 5, "hist_vel": rnd(b, h, 2) * 3, "hist_heading": rnd(b, h), "hist_valid": hist_valid,
        "nbr_xy": rnd(b, a, h, 2) * 20, "nbr_vel": rnd(b, a, h, 2) * 3, "nbr_heading": rnd(b, a, h),
        "nbr_valid": nbr_valid, "nbr_type": torch.randint(0, 5, (b, a), generator=g).to(torch.int8),
        "map_xy": rnd(b, m, p, 2) * 30, "map_dir": rnd(b, m, p, 2), "map_valid": map_valid,
        "map_type": torch.randint(1, 22, (b, m), generator=g).to(torch.int8),
        "fut_xy": rnd(b, t, 2).cumsum(1), "fut_valid": fut_valid,
    }
    batch["hist_xy"][:, -1] = 0.0  # the agent frame's origin
    for key, valid in (("hist_xy", hist_valid), ("nbr_xy", nbr_valid), ("map_xy", map_valid), ("fut_xy", fut_valid)):
        batch[key] = batch[key] * valid[..., None]  # masked-out entries are 0, as in the shards
    return batch


def argoverse_shards(root: Path, dataset: str, count: int = 3) -> Path:
    """A small shard folder of synthetic AV1 or AV2 scenarios (2 per shard)."""
    if dataset == "av1":
        from kemp_data.av1.synthetic import write_city_map, write_synthetic_sequences
        from kemp_data.conversion import convert_av1

        write_city_map(root / "maps", blocks=10)
        write_synthetic_sequences(root / "av1", count, extent_m=1000)
        convert_av1([root / "av1"], root / "av1-shards", map_dir=root / "maps", per_shard=2)
    else:
        from kemp_data.av2.synthetic import write_synthetic_split
        from kemp_data.conversion import convert_av2

        write_synthetic_split(root / "av2", count)
        convert_av2([root / "av2"], root / "av2-shards", per_shard=2)
    return root / f"{dataset}-shards"
