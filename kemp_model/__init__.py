"""The thin KEMP model (keyframes, interpolation and separable variants) over kemp shards; needs torch
(the optional `model` extra). Docs: docs/model.md."""

from kemp_model.config import VARIANTS, ModelConfig, TrainConfig

__all__ = ["VARIANTS", "ModelConfig", "TrainConfig"]
