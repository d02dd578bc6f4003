"""Training: loss decreases, stage reloading, resume after a kill, checkpoints and their errors."""
import argparse
import json

import numpy as np
import pytest
import torch

from predictor import train as train_mod
from predictor.checkpoint import CheckpointError, load_model, read_checkpoint, save_checkpoint, sha256_of
from predictor.config import LossConfig, ModelConfig
from predictor.data import collate, scene_tensors
from predictor.inference import PioformerPredictor
from predictor.losses import pioformer_loss
from predictor.pioformer import Pioformer
from predictor.sample import history_only
from predictor.synthetic import synthetic_scene, write_synthetic_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(folder, {"train": 12, "val": 4, "test": 4}, agents=(2, 4), per_shard=8)
    return folder


def _train_args(data, out, **over):
    args = dict(data=str(data), stage="all", epochs=1, out=str(out), resume=False, dim=64, variant="pioformer",
                end_to_end=False, seed=0, max_steps=0, batch_size=6, lr=5e-4, weight_decay=1e-4, checkpoint_every=0,
                val_samples=0, train_samples=0, epoch_samples=0, device="cpu", threads=0, no_progress=True,
                stage1_from=None, stage2_from=None, dropout=0.1, trajectory_param="velocity-residual",
                cls_target="soft", cls_temperature=1.0, sampler="windows",
                select_metric="minFDE6", patience=0, min_steps=0, pause_at_step=0)
    args.update(over)
    return argparse.Namespace(**args)


def test_few_steps_reduce_the_loss():
    torch.manual_seed(0)
    model = Pioformer(ModelConfig())
    batch = collate([scene_tensors(synthetic_scene(4, seed=s), 50.0) for s in range(4)])
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4)
    losses = []
    for _ in range(12):
        loss, parts = pioformer_loss(model(batch, stage=3, need_aux=True), batch.y, batch.y_valid, LossConfig())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert set(parts) == {"reg_aux", "cls_aux", "reg_base", "cls_base", "reg_refine", "cls_refine"}
    assert losses[-1] < 0.9 * losses[0]


def test_stages_reload_previous_weights(dataset, tmp_path):
    run = tmp_path / "run"
    assert train_mod.main(_train_args(dataset, run, stage="1")) == 0
    # lr 0: stages 2 and 3 change nothing, so their weights show exactly what was reloaded
    assert train_mod.main(_train_args(dataset, run, stage="2", lr=0.0, resume=True)) == 0
    assert train_mod.main(_train_args(dataset, run, stage="3", lr=0.0, resume=True)) == 0
    s1, s2, s3 = (read_checkpoint(run / f"stage{s}" / "best.pt")["state_dict"] for s in (1, 2, 3))
    for key, value in s1.items():
        if key.startswith(("local_encoder", "global_interactor", "aux_decoder")):
            assert torch.equal(value, s2[key]), key
        if key.startswith("aux_decoder"):
            assert torch.equal(value, s2[key.replace("aux_decoder", "main_decoder")])
    for key, value in s2.items():
        if not key.startswith("refinement"):
            assert torch.equal(value, s3[key]), key
    assert (run / "final.json").exists()
    with pytest.raises(FileExistsError, match="--resume"):
        train_mod.main(_train_args(dataset, run, stage="1"))


def test_ablation_adopts_another_runs_ctn(dataset, tmp_path):
    base = tmp_path / "base"
    assert train_mod.main(_train_args(dataset, base, stage="1")) == 0
    source = base / "stage1" / "best.pt"
    run = tmp_path / "no-tpn"
    # lr 0: stage 3 keeps the adopted CTN exactly
    assert train_mod.main(_train_args(dataset, run, stage="all", variant="no-tpn", stage1_from=str(source), lr=0.0)) == 0
    src, s3 = read_checkpoint(source)["state_dict"], read_checkpoint(run / "stage3" / "best.pt")["state_dict"]
    ctn = [k for k in src if k.startswith(("local_encoder", "global_interactor", "aux_decoder"))]
    assert ctn and all(torch.equal(src[k], s3[k]) for k in ctn)
    assert not any(k.startswith("hyper_interactor") for k in s3)
    assert not (run / "stage1" / "history.jsonl").exists()  # stage 1 was adopted, not trained
    with pytest.raises(CheckpointError, match="embed_dim"):
        train_mod.main(_train_args(dataset, tmp_path / "wide", variant="gnn", dim=128, stage1_from=str(source)))


def test_resume_after_kill_matches_uninterrupted(dataset, tmp_path, monkeypatch):
    args = dict(stage="1", variant="ctn", epochs=2, batch_size=4)
    assert train_mod.main(_train_args(dataset, tmp_path / "a", **args)) == 0
    real_validate = train_mod.validate
    calls = {"n": 0}

    def killed_in_epoch_2(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real_validate(*a, **k)

    monkeypatch.setattr(train_mod, "validate", killed_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train_mod.main(_train_args(dataset, tmp_path / "b", **args))
    monkeypatch.setattr(train_mod, "validate", real_validate)
    assert read_checkpoint(tmp_path / "b" / "stage1" / "last.pt")["epoch"] == 1
    assert train_mod.main(_train_args(dataset, tmp_path / "b", resume=True, **args)) == 0
    a = read_checkpoint(tmp_path / "a" / "stage1" / "last.pt")["state_dict"]
    b = read_checkpoint(tmp_path / "b" / "stage1" / "last.pt")["state_dict"]
    for key in a:
        assert torch.allclose(a[key], b[key], atol=1e-6), key


def test_save_reload_predicts_identically(tmp_path):
    torch.manual_seed(0)
    model = Pioformer(ModelConfig())
    path = save_checkpoint(tmp_path / "m.pt", model, stage=3)
    reloaded, _ = load_model(path, embed_dim=64, variant="pioformer", expected_sha256=sha256_of(path))
    scene = history_only(synthetic_scene(6, seed=4))
    a = PioformerPredictor(model=model, stage=3).predict(scene)
    b = PioformerPredictor(model=reloaded, stage=3).predict(scene)
    np.testing.assert_array_equal(a.traj, b.traj)
    np.testing.assert_array_equal(a.probs, b.probs)


def test_bad_checkpoints_name_the_problem(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", Pioformer(ModelConfig(variant="ctn")), stage=1)
    with pytest.raises(CheckpointError, match="embed_dim: checkpoint has 64, expected 128"):
        load_model(path, embed_dim=128)
    with pytest.raises(CheckpointError, match="variant: checkpoint has 'ctn', expected 'pioformer'"):
        load_model(path, variant="pioformer")
    with pytest.raises(CheckpointError, match="corrupted"):
        load_model(path, expected_sha256="0" * 64)
    data = path.read_bytes()
    broken = tmp_path / "broken.pt"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupted"):
        load_model(broken)
    state = read_checkpoint(path)
    state["state_dict"].pop("aux_decoder.pi.6.bias")
    torch.save(state, tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="missing weights"):
        load_model(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "nope.pt")


def test_evaluate_cv_writes_tables(dataset, tmp_path, monkeypatch):
    import json

    from predictor import evaluate

    monkeypatch.setattr(evaluate, "write_reliability", lambda path, result: "")  # the PNG: test_calibrate_cli.py (slow)

    out = tmp_path / "cv.json"
    args = argparse.Namespace(data=str(dataset), split="test", predictor="cv", checkpoint=None, json=str(out),
                              batch_size=32, threads=1, output_stage=None, sample_stride=1)
    assert evaluate.main(args) == 0
    result = json.loads(out.read_text())
    assert result["overall"]["count"] == 4
    assert set(result["by_level"]) == {"slight", "moderate", "strong"}
    assert sum(v["count"] for v in result["by_level"].values()) == 4
    # every 2nd scoreable sample: half of them, the stride recorded
    args.sample_stride, args.json = 2, str(tmp_path / "cv-stride2.json")
    assert evaluate.main(args) == 0
    strided = json.loads((tmp_path / "cv-stride2.json").read_text())
    assert strided["overall"]["count"] == 2 and strided["sample_stride"] == 2


@pytest.mark.slow
def test_patience_stops_a_stage_once_its_metric_stops_improving(dataset, tmp_path):
    """lr 0: the validation metric never improves after the first epoch, so patience 2 stops the
    stage after epoch 3; --min-steps beyond the run keeps every epoch."""
    run = tmp_path / "patient"
    args = dict(stage="1", lr=0.0, epochs=4, patience=2, select_metric="brier_minFDE6", dim=16)
    assert train_mod.main(_train_args(dataset, run, **args)) == 0
    history = [json.loads(line) for line in (run / "stage1" / "history.jsonl").read_text().splitlines()]
    assert [h["stale_evaluations"] for h in history] == [0, 1, 2] and history[-1]["stopped_early"]
    assert json.loads((run / "stage1" / "done.json").read_text())["best_brier_minFDE6"] == history[0]["val"]["brier_minFDE6"]
    late = tmp_path / "late"
    assert train_mod.main(_train_args(dataset, late, min_steps=100, **args)) == 0
    assert len((late / "stage1" / "history.jsonl").read_text().splitlines()) == 4


@pytest.mark.slow
def test_a_paused_stage_resumes_to_the_uninterrupted_weights(dataset, tmp_path):
    """12 samples, batch 4: 3 steps an epoch; paused at step 4 (mid-epoch) and step 3 (an epoch's end)."""
    args = dict(stage="1", variant="ctn", epochs=2, batch_size=4, dim=16)
    assert train_mod.main(_train_args(dataset, tmp_path / "a", **args)) == 0
    for pause in (4, 3):
        run = tmp_path / f"paused-{pause}"
        assert train_mod.main(_train_args(dataset, run, pause_at_step=pause, **args)) == 0
        assert not (run / "stage1" / "done.json").exists() and not (run / "final.json").exists()
        assert read_checkpoint(run / "stage1" / "last.pt")["step"] == pause
        assert train_mod.main(_train_args(dataset, run, resume=True, **args)) == 0
        a = read_checkpoint(tmp_path / "a" / "stage1" / "last.pt")["state_dict"]
        b = read_checkpoint(run / "stage1" / "last.pt")["state_dict"]
        assert all(torch.equal(a[key], b[key]) for key in a)
        assert (run / "stage1" / "history.jsonl").read_text().count("\n") == 2
