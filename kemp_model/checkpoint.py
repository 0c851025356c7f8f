"""Checkpoints: the weights with the full model and training configs, the shard schema version and horizons
they were trained on, and the optimizer / scheduler / data position needed to resume.

Saved with `torch.save` and read back with ``weights_only=True``, so loading runs no pickled code: every
value is a tensor or a plain container of numbers and strings. Written to a temporary name and renamed.
Loading refuses a file of another format, a different shard schema version, and (when asked) a config
other than the expected one.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import torch

import kemp_data
from kemp_data.io.atomic import write_bytes
from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION
from kemp_model.config import ModelConfig, TrainConfig, config_diff
from kemp_model.model import ARCHITECTURE_VERSION, KempModel

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "CheckpointError", "load_checkpoint", "load_model",
           "save_checkpoint"]

CHECKPOINT_FORMAT = "kemp-model-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is unreadable, of another format, or does not match the shards or config it is used with."""


def save_checkpoint(path: str | os.PathLike[str], *, model: KempModel, train_config: TrainConfig | None,
                    dataset: str, optimizer: torch.optim.Optimizer | None = None,
                    scheduler: Any = None, progress: dict[str, int] | None = None) -> Path:
    """Write a checkpoint atomically. progress: step, epoch, batch_in_epoch (resume position)."""
    path = Path(path)
    cfg = model.config
    data = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "kemp_version": kemp_data.__version__,
        "shard_schema": SCHEMA_NAME,
        "shard_schema_version": SCHEMA_VERSION,
        "architecture_version": ARCHITECTURE_VERSION,
        "dataset": dataset,
        "num_history": cfg.num_history,
        "num_future": cfg.num_future,
        "model_config": cfg.to_dict(),
        "train_config": train_config.to_dict() if train_config is not None else None,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "progress": dict(progress or {}),
        "torch_rng": torch.get_rng_state(),
    }
    buffer = io.BytesIO()  # serialised in memory, so that a failed write is an OSError naming the file
    torch.save(data, buffer)
    return write_bytes(path, buffer.getbuffer(), mkdir=True)


def load_checkpoint(path: str | os.PathLike[str], *, expected_model: ModelConfig | None = None,
                    expected_train: TrainConfig | None = None, map_location: str | torch.device = "cpu",
                    ) -> dict[str, Any]:
    """Read and check a checkpoint. Refuses another format or shard schema version; with expected_model /
    expected_train, refuses a checkpoint whose config differs (training: except TrainConfig.RESUMABLE)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file (pickle, zip, runtime errors)
        raise CheckpointError(f"{path}: not a readable kemp checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a kemp model checkpoint")
    if data.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {data.get('format_version')!r}, this kemp reads "
                              f"version {CHECKPOINT_VERSION}")
    if data.get("architecture_version") != ARCHITECTURE_VERSION:
        raise CheckpointError(f"{path}: a model of architecture version {data.get('architecture_version')!r}; this "
                              f"kemp builds version {ARCHITECTURE_VERSION}")
    # Shard schema 2 changed the files' layout and Arrow types, not the arrays a model sees: models trained on
    # version-1 shards still run on version-2 shards.
    if data.get("shard_schema") != SCHEMA_NAME or data.get("shard_schema_version") not in (1, SCHEMA_VERSION):
        raise CheckpointError(f"{path}: trained on shard schema {data.get('shard_schema')!r} version "
                              f"{data.get('shard_schema_version')!r}, but this kemp reads {SCHEMA_NAME!r} version "
                              f"{SCHEMA_VERSION}; retrain on shards of the current version")
    try:
        model_config = ModelConfig.from_dict(data["model_config"])
        train_config = TrainConfig.from_dict(data["train_config"]) if data.get("train_config") else None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid config in the checkpoint ({exc})") from exc
    if expected_model is not None and model_config != expected_model:
        raise CheckpointError(f"{path}: the checkpoint's model config differs from the one given: "
                              f"{'; '.join(config_diff(model_config, expected_model))}")
    if expected_train is not None and train_config is not None:
        diff = config_diff(train_config, expected_train, ignore=TrainConfig.RESUMABLE)
        if diff:
            raise CheckpointError(f"{path}: the checkpoint's training config differs from the one given: "
                                  f"{'; '.join(diff)}")
    data["model_config"], data["train_config"] = model_config, train_config
    data["path"] = str(path)
    return data


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> tuple[KempModel, dict[str, Any]]:
    """A model in eval mode on `device` from a checkpoint, and the checkpoint's metadata."""
    data = load_checkpoint(path)
    model = KempModel(data["model_config"])
    try:
        model.load_state_dict(data["model"])
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())  # torch's message spans lines
        raise CheckpointError(f"{path}: weights do not fit the checkpoint's model config ({detail})") from exc
    return model.to(device).eval(), data
