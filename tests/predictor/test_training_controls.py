"""Training controls of the ablation study: the no-PRN third stage, and data-parallel training
equal to one process on the same global batch."""
import json
import os
import subprocess
import sys

import pytest
import torch

from predictor import train as train_mod
from predictor.checkpoint import read_checkpoint
from predictor.pioformer import CTN_PARTS, TPN_PARTS
from predictor.synthetic import write_synthetic_dataset
from tests.predictor.test_predictor_training import _train_args


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(folder, {"train": 16, "val": 4, "test": 4}, agents=(2, 5), per_shard=8)
    return folder


def _parts(state, parts):
    return {k: v for k, v in state.items() if k.split(".", 1)[0] in parts}


def test_no_prn_third_stage_continues_stage2_on_its_losses(dataset, tmp_path):
    full = tmp_path / "full"
    assert train_mod.main(_train_args(dataset, full, dim=16, max_steps=2)) == 0
    source = full / "stage2" / "best.pt"
    control = tmp_path / "control"
    assert train_mod.main(_train_args(dataset, control, dim=16, max_steps=2, variant="no-prn", stage="3",
                                      stage2_from=str(source))) == 0
    adopted = read_checkpoint(control / "stage2" / "best.pt")["state_dict"]
    src = read_checkpoint(source)["state_dict"]
    for k, v in _parts(src, CTN_PARTS + TPN_PARTS).items():  # starts from the same stage-2 weights
        assert torch.equal(adopted[k], v), k
    assert not any(k.startswith("refinement.") for k in adopted)
    done = read_checkpoint(control / "stage3" / "best.pt")
    assert done["stage"] == 2 and done["model_config"]["variant"] == "no-prn"
    moved = [k for k, v in _parts(done["state_dict"], CTN_PARTS + TPN_PARTS).items() if not torch.equal(v, src[k])]
    assert any(k.split(".", 1)[0] in CTN_PARTS for k in moved)  # every part trains, as in stage 3
    assert any(k.split(".", 1)[0] in TPN_PARTS for k in moved)
    assert json.loads((control / "stage3" / "done.json").read_text())["steps"] == 2


def test_stage2_from_needs_something_to_train(dataset, tmp_path):
    train_mod.main(_train_args(dataset, tmp_path / "full", dim=16, max_steps=1, stage="1"))
    with pytest.raises(ValueError, match="needs a variant with a TPN"):
        train_mod.main(_train_args(dataset, tmp_path / "ctn", dim=16, variant="ctn",
                                   stage2_from=str(tmp_path / "full" / "stage1" / "best.pt")))


def _history(run, stage):
    return [json.loads(line)["train"] for line in (run / f"stage{stage}" / "history.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_two_processes_equal_one_on_the_same_global_batch(dataset, tmp_path):
    """torchrun with 2 CPU processes (gloo): each takes half of every global batch of 8 and the
    loss is normalised over the global batch, so the losses equal one process's to 1e-5."""
    common = ["train", "--data", str(dataset), "--stage", "all", "--epochs", "3", "--epoch-samples", "8",
              "--batch-size", "8", "--dim", "16", "--dropout", "0", "--val-samples", "2", "--device", "cpu",
              "--threads", "1", "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    single, multi = tmp_path / "single", tmp_path / "multi"
    subprocess.run([sys.executable, "-m", "sim.cli", *common, "--out", str(single)], env=env, check=True,
                   capture_output=True, timeout=600)
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          "-m", "sim.cli", *common, "--out", str(multi)], env=env, capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    for stage in (1, 2, 3):
        one, two = _history(single, stage), _history(multi, stage)
        assert len(one) == len(two) == 3
        for a, b in zip(one, two):
            assert a.keys() == b.keys()
            for k in a:
                assert b[k] == pytest.approx(a[k], abs=1e-5), (stage, k)
