"""Calibration metrics and temperature scaling on tiny hand-computed cases (no model), and the
temperature as checkpoint metadata that predict() applies."""
import math

import numpy as np
import pytest
import torch

from predictor.calibrate import fit_checkpoint_temperature, write_temperature
from predictor.calibration import (best_mode_by_fde, best_mode_nll, brier_scores, calibration_metrics, endpoint_mixture_nll,
                                   entropies, fit_temperature, grouped_calibration, log_softmax, reliability_bins, softmax)
from predictor.checkpoint import TEMPERATURE_FIELD, CheckpointError, atomic_torch_save, read_checkpoint, save_checkpoint
from predictor.config import LossConfig, ModelConfig
from predictor.errors import PredictorInputError
from predictor.evaluate import calibration_report, reliability_path
from predictor.inference import PioformerPredictor
from predictor.pioformer import Pioformer
from predictor.synthetic import synthetic_scene

TINY = dict(embed_dim=16, num_heads=2, num_temporal_layers=1, num_global_layers=1)


def test_ece_equal_mass_bins_by_hand():
    conf, correct = np.array([0.9, 0.2, 0.8, 0.3]), np.array([True, False, False, True])
    two = reliability_bins(conf, correct, bins=2)  # {0.2 no, 0.3 yes} and {0.8 no, 0.9 yes}
    assert two.confidence == pytest.approx([0.25, 0.85]) and two.accuracy == pytest.approx([0.5, 0.5])
    assert two.ece() == pytest.approx(0.5 * 0.25 + 0.5 * 0.35)
    one_each = reliability_bins(conf, correct)  # 15 bins, 4 agents: one agent a bin
    assert one_each.count.tolist() == [1, 1, 1, 1]
    assert one_each.ece() == pytest.approx((0.2 + 0.7 + 0.8 + 0.1) / 4)
    sizes = reliability_bins(np.linspace(0, 1, 16), np.ones(16, bool)).count  # 16 agents into 15 bins
    assert sizes.tolist() == [2] + [1] * 14


def test_brier_nll_entropy_by_hand():
    probs = np.array([[0.5, 0.3, 0.2], [0.5, 0.3, 0.2]])
    assert brier_scores(probs, np.array([0, 2])) == pytest.approx([0.25 + 0.09 + 0.04, 0.25 + 0.09 + 0.64])
    assert entropies(np.array([[1 / 6] * 6, [1.0, 0, 0, 0, 0, 0]])) == pytest.approx([math.log(6), 0.0])
    # Two modes of p 1/2, endpoints (0, 0) and (10, 0), scales 1: the truth at (0, 0).
    end = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    nll = endpoint_mixture_nll(np.log([[0.5, 0.5]]), end, np.ones((1, 2, 2)), np.zeros((1, 2)))
    assert nll == pytest.approx([-math.log(0.5 * 0.25 + 0.5 * 0.25 * math.exp(-10))])


def test_calibration_metrics_of_two_agents():
    """Agent 0: top mode 0 (p 0.7) is the best; agent 1: top mode 0 (p 0.6), best mode 1."""
    probs = np.array([[0.7, 0.2, 0.1], [0.6, 0.3, 0.1]])
    m = calibration_metrics(np.log(probs), np.array([0, 1]))
    assert m["count"] == 2 and m["endpoint_nll"] is None
    assert m["ECE"] == pytest.approx(0.5 * 0.6 + 0.5 * 0.3)  # bins {0.6: wrong}, {0.7: right}
    assert m["brier"] == pytest.approx(((0.09 + 0.04 + 0.01) + (0.36 + 0.49 + 0.01)) / 2)
    assert m["p_best6"] == pytest.approx(0.5) and m["top1_accuracy"] == 0.5 and m["mean_max_p"] == pytest.approx(0.65)
    grouped = grouped_calibration(np.log(probs), np.array([0, 1]), np.array([0, 0]), ["slight", "strong"])
    assert grouped["by_level"]["slight"]["ECE"] == pytest.approx(m["ECE"])
    assert grouped["by_level"]["strong"]["count"] == 0 and grouped["by_level"]["strong"]["ECE"] is None


def test_temperature_fit_matches_the_closed_form():
    """Two modes with logits (2, 0); mode 0 is the best for 3 of 4 agents: the NLL is least where
    sigmoid(2 / T) = 3/4, T = 2 / ln 3."""
    logits = np.tile([2.0, 0.0], (4, 1))
    best = np.array([0, 0, 0, 1])
    t = fit_temperature(logits, best)
    assert t == pytest.approx(2.0 / math.log(3.0), rel=1e-4)
    assert best_mode_nll(logits, best, t) < best_mode_nll(logits, best, 1.0)
    assert softmax(logits, t)[0, 0] == pytest.approx(0.75, abs=1e-4)
    assert np.array_equal(np.argmax(softmax(logits, t), 1), np.argmax(logits, 1))  # the top mode stays
    assert fit_temperature(logits, np.zeros(4, int)) == pytest.approx(0.05, rel=1e-3)  # always right: the sharpest T
    assert log_softmax(np.array([[0.0, -np.inf]]))[0, 1] == -np.inf


def test_report_before_and_after_temperature():
    """traj [2 agents, 2 modes, 2 steps, 2]: mode 1 ends on the truth for both agents."""
    gt = np.zeros((2, 2, 2))
    traj = np.zeros((2, 2, 2, 2))
    traj[:, 0, -1] = [3.0, 0.0]
    assert best_mode_by_fde(traj, gt).tolist() == [1, 1]
    report = calibration_report(np.array([0, 2]), traj, np.log([[0.5, 0.5], [0.25, 0.75]]), np.ones((2, 2, 2)), gt, 0.5)
    before, after = report["before_temperature"]["overall"], report["after_temperature"]["overall"]
    assert before["p_best6"] == pytest.approx((0.5 + 0.75) / 2)
    assert after["p_best6"] == pytest.approx((0.5 + 0.9) / 2)  # 0.75 at T = 1/2: 9 / (9 + 1)
    assert after["endpoint_nll"] < before["endpoint_nll"] and report["temperature"] == 0.5
    assert reliability_path("out/eval.json") == "out/eval-reliability.png"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(3)
    model = Pioformer(ModelConfig(variant="ctn", **TINY)).eval()
    return model, save_checkpoint(tmp_path_factory.mktemp("ckpt") / "ctn.pt", model, stage=1)


def test_temperature_is_checkpoint_metadata(tiny_checkpoint, tmp_path):
    model, path = tiny_checkpoint
    assert read_checkpoint(path)[TEMPERATURE_FIELD] == 1.0
    calibrated = write_temperature(path, tmp_path / "t.pt", 2.5, {"count": 3})
    assert read_checkpoint(calibrated)[TEMPERATURE_FIELD] == 2.5
    old = read_checkpoint(path)
    del old[TEMPERATURE_FIELD]  # written before the field existed: T = 1
    atomic_torch_save(old, tmp_path / "old.pt")
    assert TEMPERATURE_FIELD not in read_checkpoint(tmp_path / "old.pt")
    for bad in (-1.0, float("nan")):
        atomic_torch_save({**old, TEMPERATURE_FIELD: bad}, tmp_path / "bad.pt")
        with pytest.raises(CheckpointError, match="temperature is .*finite number > 0.*pioformer calibrate"):
            read_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="temperature"):
        save_checkpoint(tmp_path / "never.pt", model, stage=1, temperature=0.0)
    trained = save_checkpoint(tmp_path / "wta.pt", model, stage=1, loss_config=LossConfig(cls_target="wta"))
    assert read_checkpoint(trained)["loss_config"]["cls_target"] == "wta"


def test_predict_applies_the_temperature(tiny_checkpoint):
    model, _ = tiny_checkpoint
    scene = synthetic_scene(3, seed=1)
    plain = PioformerPredictor(model=model, stage=1).predict(scene)
    warm = PioformerPredictor(model=model, stage=1, temperature=2.0).predict(scene)
    rows = plain.predicted
    expected = softmax(np.log(plain.probs[rows]), 2.0)
    assert np.allclose(warm.probs[rows], expected, atol=1e-9) and np.array_equal(warm.traj, plain.traj)
    with pytest.raises(CheckpointError, match="temperature"):
        PioformerPredictor(model=model, stage=1, temperature=-1.0)


def test_a_split_without_scorable_agents_is_refused(tiny_checkpoint):
    scene = synthetic_scene(2, seed=0)
    scene["agent_valid"] = scene["agent_valid"].copy()
    scene["agent_valid"][int(scene["focal"]), -1] = False  # the focal agent's last future step unobserved
    with pytest.raises(PredictorInputError, match="no sample of this split.*fit a temperature on.*--split"):
        fit_checkpoint_temperature(str(tiny_checkpoint[1]), [scene], predictor="ctn")


def test_the_temperature_belongs_to_the_last_stage(tmp_path):
    from predictor.inference import load_predictor_model

    torch.manual_seed(4)
    path = save_checkpoint(tmp_path / "p.pt", Pioformer(ModelConfig(**TINY)), stage=3, temperature=2.0)
    assert load_predictor_model("ctn", str(path))[1]["temperature"] == 1.0  # its CTN output: as trained
    with pytest.raises(PredictorInputError, match="calibrate it with --predictor pioformer"):
        fit_checkpoint_temperature(str(path), [synthetic_scene(2, seed=0)], predictor="ctn")
