"""Argoverse metrics on hand-computed cases."""
import numpy as np
import pytest

from predictor.metrics import MISS_THRESHOLD, grouped_metrics, per_agent_metrics, summarise


def _case():
    gt = np.array([[[1, 0], [2, 0], [3, 0]], [[1, 0], [2, 0], [3, 0]]], float)  # [N=2, T=3, 2]
    # agent 0: mode A off by 1 m at every step (ADE 1, FDE 1); mode B exact then 1.5 m (ADE 0.5, FDE 1.5)
    a0 = np.array([[[1, 1], [2, 1], [3, 1]], [[1, 0], [2, 0], [3, 1.5]]], float)
    # agent 1: both modes miss the end: FDE 2.5 and 4 m
    a1 = np.array([[[1, 0], [2, 0], [3, 2.5]], [[1, 0], [2, 0], [3, 4.0]]], float)
    traj = np.stack([a0, a1])
    probs = np.array([[0.2, 0.6], [3.0, 1.0]])  # not normalised on purpose
    return traj, probs, gt, np.ones((2, 3), bool)


def test_best_mode_by_fde_and_same_mode_ade():
    m = per_agent_metrics(*_case())
    assert m["best_mode"].tolist() == [0, 0]
    assert m["minFDE"] == pytest.approx([1.0, 2.5])
    # best-ADE mode (B, 0.5) differs from the best-FDE mode (A): minADE is A's ADE
    assert m["minADE"] == pytest.approx([1.0, 2.5 / 3])
    assert m["MR"].tolist() == [0.0, 1.0]
    # brier with renormalised probabilities: p_A = 0.25 and 0.75
    assert m["brier_minFDE"] == pytest.approx([1.0 + 0.75 ** 2, 2.5 + 0.25 ** 2])
    # agent 0's most probable mode is B, not the best A; agent 1's is A, the best
    assert m["p_best"] == pytest.approx([0.25, 0.75]) and m["top1_is_best"].tolist() == [0.0, 1.0]
    # soft target of agent 0: softmax(-[1, 0.5]) = [0.378, 0.622]; cross-entropy against p = [0.25, 0.75]
    t = np.exp([-1.0, -0.5]) / np.exp([-1.0, -0.5]).sum()
    assert m["soft_target_entropy"][0] == pytest.approx(-(t * np.log(t)).sum())
    assert m["soft_cross_entropy"][0] == pytest.approx(-(t * np.log([0.25, 0.75])).sum())
    assert np.all(m["soft_cross_entropy"] >= m["soft_target_entropy"] - 1e-12)


def test_summary_and_levels():
    m = per_agent_metrics(*_case())
    s = summarise(m, 6)
    assert s["count"] == 2 and s["minFDE6"] == pytest.approx(1.75) and s["MR6"] == pytest.approx(0.5)
    g = grouped_metrics(m, np.array([0, 2]), 6, ("slight", "moderate", "strong"))
    assert g["by_level"]["slight"]["minFDE6"] == pytest.approx(1.0)
    assert g["by_level"]["moderate"] == {"count": 0, "minADE6": None, "minFDE6": None, "MR6": None, "brier_minFDE6": None,
                                         "p_best6": None, "top1_is_best6": None, "soft_target_entropy6": None,
                                         "soft_cross_entropy6": None}
    assert g["by_level"]["strong"]["count"] == 1


def test_final_displacement_at_last_valid_step():
    traj, probs, gt, valid = _case()
    valid[0, 2] = False  # agent 0's end unobserved: FDE at step 1 (A: 1.0, B: 0.0)
    m = per_agent_metrics(traj, probs, gt, valid)
    assert m["best_mode"][0] == 1 and m["minFDE"][0] == pytest.approx(0.0) and m["minADE"][0] == pytest.approx(0.0)


def test_miss_threshold_is_argoverse():
    assert MISS_THRESHOLD == 2.0


def test_nan_predictions_rejected():
    traj, probs, gt, valid = _case()
    traj[1, 0, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        per_agent_metrics(traj, probs, gt, valid)
    with pytest.raises(ValueError, match="probabilities"):
        per_agent_metrics(*_case()[:1], np.zeros((2, 2)), *_case()[2:])
