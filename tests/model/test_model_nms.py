"""Greedy NMS and pooling on hand cases."""

from __future__ import annotations

import pytest

from _support.model_cases import TORCH_MISSING  # no torch needed
from _support.strict import require_module

torch = require_module("torch", TORCH_MISSING)

from kemp_model.nms import greedy_nms, pool_candidates, trajectory_distance  # noqa: E402


def straight(ends: list[tuple[float, float]], t: int = 4) -> torch.Tensor:
    """(1, M, t, 2) straight trajectories from the origin to each end point."""
    frac = torch.arange(1, t + 1) / t
    return torch.tensor(ends)[:, None, :] * frac[None, :, None]


ENDS = [(0.0, 0.0), (0.5, 0.0), (10.0, 0.0), (20.0, 0.0)]
SCORES = torch.tensor([[0.4, 0.3, 0.2, 0.1]])


@pytest.mark.parametrize(("keep", "expected"), [(1, [0]), (2, [0, 2]), (3, [0, 2, 3]), (4, [0, 2, 3, 1])],
                         ids=["k1", "k2", "k3", "k4-fills-with-the-suppressed"])
def test_suppression_and_fill(keep: int, expected: list[int]) -> None:
    # Candidate 1 ends 0.5 m from candidate 0 (threshold 1 m): suppressed; it only fills the last slot.
    index, scores = greedy_nms(straight(ENDS)[None], SCORES, keep=keep, threshold_m=1.0)
    assert index.tolist() == [expected]
    assert scores.tolist() == [[SCORES[0, i].item() for i in expected]]


def test_threshold_is_strict_and_zero_keeps_everything_in_score_order() -> None:
    # At exactly the threshold a candidate survives (distance 0.5 < 0.5 is false).
    index, _ = greedy_nms(straight(ENDS)[None], SCORES, keep=2, threshold_m=0.5)
    assert index.tolist() == [[0, 1]]
    index, _ = greedy_nms(straight(ENDS)[None], torch.tensor([[0.1, 0.4, 0.2, 0.3]]), keep=4, threshold_m=0.0)
    assert index.tolist() == [[1, 3, 2, 0]]


def test_distance_modes() -> None:
    # Same end point, but one goes through (5, 5) on the way: "final" suppresses it, "max" does not.
    a = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    b = torch.tensor([[0.0, 0.0], [5.0, 5.0], [2.0, 0.0]])
    traj = torch.stack([a, b])[None]  # (1, 2, 3, 2)
    assert trajectory_distance(a, b, "final").item() == 0.0
    assert trajectory_distance(a, b, "max").item() == pytest.approx((16 + 25) ** 0.5)
    assert trajectory_distance(a, b, "mean").item() == pytest.approx((16 + 25) ** 0.5 / 3)
    scores = torch.tensor([[0.6, 0.4]])
    three = torch.cat([traj, traj[:, :1] + 50], 1)  # a third, far candidate
    s3 = torch.tensor([[0.6, 0.4, 0.1]])
    assert greedy_nms(three, s3, keep=2, threshold_m=1.0, distance="final")[0].tolist() == [[0, 2]]
    assert greedy_nms(three, s3, keep=2, threshold_m=1.0, distance="max")[0].tolist() == [[0, 1]]
    assert greedy_nms(traj, scores, keep=2, threshold_m=1.0)[0].tolist() == [[0, 1]]  # filled back in
    with pytest.raises(ValueError, match="distance must be"):
        trajectory_distance(a, b, "median")  # type: ignore[arg-type]


def test_ties_go_to_the_lower_index_and_agents_are_independent() -> None:
    traj = torch.cat([straight(ENDS)[None], straight([(0.0, 0.0), (30.0, 0.0), (0.2, 0.0), (60.0, 0.0)])[None]])
    scores = torch.tensor([[0.25, 0.25, 0.25, 0.25], [0.1, 0.2, 0.3, 0.4]])
    index, _ = greedy_nms(traj, scores, keep=3, threshold_m=1.0)
    assert index.tolist() == [[0, 2, 3], [3, 2, 1]]  # agent 1: candidate 0 is within 1 m of candidate 2


def test_pooling_two_models() -> None:
    # Two models predict nearly the same best trajectory: pooled, NMS keeps one of them, and the pooled
    # probabilities are each model's halved.
    a, pa = straight([(10.0, 0.0), (0.0, 10.0)])[None], torch.tensor([[0.7, 0.3]])
    b, pb = straight([(10.2, 0.0), (-10.0, 0.0)])[None], torch.tensor([[0.6, 0.4]])
    traj, prob = pool_candidates([a, b], [pa, pb])
    assert traj.shape == (1, 4, 4, 2)
    torch.testing.assert_close(prob, torch.tensor([[0.35, 0.15, 0.3, 0.2]]))
    index, scores = greedy_nms(traj, prob, keep=3, threshold_m=1.0)
    assert index.tolist() == [[0, 3, 1]]
    torch.testing.assert_close(scores, torch.tensor([[0.35, 0.2, 0.15]]))
    with pytest.raises(ValueError, match="one probability tensor per trajectory"):
        pool_candidates([a], [])


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"keep": 5}, r"keep must be in 1\.\.4"), ({"keep": 0}, "keep must be"),
    ({"keep": 2, "threshold_m": -1.0}, "threshold_m"),
], ids=["keep-too-many", "keep-zero", "negative-threshold"])
def test_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        greedy_nms(straight(ENDS)[None], SCORES, **kwargs)
    with pytest.raises(ValueError, match=r"\(B, M, T, 2\)"):
        greedy_nms(straight(ENDS), SCORES)
