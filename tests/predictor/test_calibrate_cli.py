"""End to end on a tiny synthetic dataset: train with a classification target (recorded in the
checkpoint, kept on resume), `pioformer calibrate` on the validation split, `pioformer evaluate`
reporting the calibration before and after with a reliability diagram, and the two controls."""
import json

import pytest
import torch

from predictor import train as train_mod
from predictor.checkpoint import read_checkpoint
from predictor.errors import PredictorInputError
from predictor.synthetic import write_synthetic_dataset
from sim.cli import main as cli
from tests.predictor.test_predictor_training import _train_args

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(folder, {"train": 8, "val": 6, "test": 6}, agents=(2, 4), per_shard=8)
    return folder


def test_target_calibrate_evaluate(dataset, tmp_path):
    run = tmp_path / "run"
    assert train_mod.main(_train_args(dataset, run, dim=16, max_steps=1, stage="1", variant="ctn",
                                      cls_target="mixture-nll")) == 0
    best = run / "stage1" / "best.pt"
    assert read_checkpoint(best)["loss_config"]["cls_target"] == "mixture-nll"
    with pytest.raises(PredictorInputError, match="--cls-target mixture-nll"):
        train_mod.main(_train_args(dataset, run, dim=16, max_steps=1, stage="1", variant="ctn", resume=True,
                                   cls_target="wta"))
    calibrated = tmp_path / "calibrated.pt"
    assert cli(["calibrate", "--data", str(dataset), "--checkpoint", str(best), "--predictor", "ctn",
                "--out", str(calibrated), "--json", str(tmp_path / "fit.json"), "--threads", "1"]) == 0
    fit = json.loads((tmp_path / "fit.json").read_text())
    assert fit["best_mode_nll_after"] <= fit["best_mode_nll_before"] + 1e-9
    assert read_checkpoint(calibrated)["temperature"] == pytest.approx(fit["temperature"])
    out = tmp_path / "eval.json"
    assert cli(["evaluate", "--data", str(dataset), "--split", "test", "--predictor", "ctn", "--checkpoint",
                str(calibrated), "--json", str(out), "--threads", "1"]) == 0
    result = json.loads(out.read_text())
    cal = result["calibration"]
    assert cal["temperature"] == pytest.approx(fit["temperature"]) and cal["endpoint_density"]
    assert cal["after_temperature"]["overall"]["p_best6"] == pytest.approx(result["overall"]["p_best6"])
    assert cal["before_temperature"]["overall"]["top1_accuracy"] == cal["after_temperature"]["overall"]["top1_accuracy"]
    assert (tmp_path / "eval-reliability.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_controls_train_from_the_same_stages(dataset, tmp_path):
    base = tmp_path / "base"
    assert train_mod.main(_train_args(dataset, base, dim=16, max_steps=1, stage="all")) == 0
    same = tmp_path / "same"  # the parts not adopted start as the source run's own stage 1 built them
    assert train_mod.main(_train_args(dataset, same, dim=16, max_steps=1, stage="3",
                                      stage2_from=str(base / "stage2" / "best.pt"))) == 0
    adopted, own = (read_checkpoint(r / "stage2" / "best.pt")["state_dict"] for r in (same, base))
    assert all(torch.equal(v, own[k]) for k, v in adopted.items()) and adopted.keys() == own.keys()
    zero = tmp_path / "zero"
    assert train_mod.main(_train_args(dataset, zero, dim=16, max_steps=1, stage="3", variant="no-prn-offsets",
                                      stage2_from=str(base / "stage2" / "best.pt"))) == 0
    history = json.loads((zero / "stage3" / "history.jsonl").read_text().splitlines()[0])
    assert {"reg_refine", "cls_refine"} <= set(history["train"])  # the stage-3 losses, offsets zero
    pairwise = tmp_path / "pairwise"
    assert train_mod.main(_train_args(dataset, pairwise, dim=16, max_steps=1, variant="pairwise-gnn",
                                      stage1_from=str(base / "stage1" / "best.pt"))) == 0
    assert read_checkpoint(pairwise / "stage3" / "best.pt")["model_config"]["variant"] == "pairwise-gnn"
