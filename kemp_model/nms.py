"""Greedy non-maximum suppression over predicted trajectories, and pooling the candidates of n models.

From m candidates per agent (optionally pooled from n independently trained models) keep the K = 6 most
probable ones that are pairwise at least a distance threshold apart: repeatedly take the most probable
candidate left and suppress every candidate closer to it than the threshold. When fewer than K survive,
the most probable suppressed ones fill the remaining slots, so every agent always gets K trajectories.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

__all__ = ["DEFAULT_KEEP", "DEFAULT_THRESHOLD_M", "greedy_nms", "pool_candidates", "trajectory_distance"]

DEFAULT_KEEP = 6  # K of the WOMD and Argoverse metrics
DEFAULT_THRESHOLD_M = 2.5
Distance = Literal["final", "max", "mean"]


def trajectory_distance(a: Tensor, b: Tensor, distance: Distance = "final") -> Tensor:
    """Distance between trajectories a (..., T, 2) and b (..., T, 2) → (...): the L2 distance of their final
    points ("final"), the largest ("max") or the mean ("mean") pointwise L2 distance."""
    d = (a - b).norm(dim=-1)  # (..., T)
    if distance == "final":
        return d[..., -1]
    if distance == "max":
        return d.amax(-1)
    if distance == "mean":
        return d.mean(-1)
    raise ValueError(f"distance must be 'final', 'max' or 'mean', not {distance!r}")


def greedy_nms(trajectories: Tensor, scores: Tensor, keep: int = DEFAULT_KEEP,
               threshold_m: float = DEFAULT_THRESHOLD_M, distance: Distance = "final") -> tuple[Tensor, Tensor]:
    """Greedy NMS per agent.

    trajectories: (B, M, T, 2); scores: (B, M) probabilities (or any score, higher is better).
    A candidate is suppressed by a kept one when their distance is < threshold_m (equal is kept).
    Ties in score go to the lower candidate index.
    Returns (indices (B, K) long, in the order kept, and their scores (B, K)); K = keep.
    """
    if trajectories.ndim != 4 or trajectories.shape[-1] != 2 or scores.shape != trajectories.shape[:2]:
        raise ValueError(f"trajectories must be (B, M, T, 2) and scores (B, M), got {tuple(trajectories.shape)} "
                         f"and {tuple(scores.shape)}")
    bsz, m = scores.shape
    if not 1 <= keep <= m:
        raise ValueError(f"keep must be in 1..{m} (the candidates per agent), got {keep}")
    if not threshold_m >= 0:
        raise ValueError(f"threshold_m must be >= 0, got {threshold_m}")
    rows = torch.arange(bsz, device=scores.device)
    selected = torch.zeros(bsz, m, dtype=torch.bool, device=scores.device)
    alive = torch.ones(bsz, m, dtype=torch.bool, device=scores.device)
    low = torch.finfo(scores.dtype).min
    picks = []
    for _ in range(keep):
        free = alive & ~selected  # (B, M)
        # Where nothing unsuppressed is left, fall back to the best candidate not yet selected.
        pool = torch.where(free.any(1, keepdim=True), free, ~selected)  # (B, M)
        # argmax returns the first maximal index, so ties go to the lower index.
        pick = scores.masked_fill(~pool, low).argmax(1)  # (B,)
        picks.append(pick)
        selected[rows, pick] = True
        chosen = trajectories[rows, pick]  # (B, T, 2)
        alive &= trajectory_distance(trajectories, chosen[:, None], distance) >= threshold_m  # (B, M)
    index = torch.stack(picks, 1)  # (B, K)
    return index, scores.gather(1, index)


def pool_candidates(trajectories: list[Tensor], probs: list[Tensor]) -> tuple[Tensor, Tensor]:
    """Pool the candidates of n models: [(B, M_i, T, 2)], [(B, M_i)] → (B, ΣM_i, T, 2), (B, ΣM_i).

    Each model's probabilities are divided by n, so the pool is the equal-weight mixture of the n models.
    """
    if not trajectories or len(trajectories) != len(probs):
        raise ValueError("give one probability tensor per trajectory tensor, at least one")
    n = len(trajectories)
    return torch.cat(trajectories, 1), torch.cat(probs, 1) / n
