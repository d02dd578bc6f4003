"""Training survives what long trainings meet: a SIGKILL mid-stage, a damaged resume state, a full disk.

A killed training resumed with --resume ends with the same checkpoints as one never stopped:
equal weights, optimiser and schedule state, RNG, metrics and history; only the wall times
(`wall_s`, `epoch_s`, `train_wall_s`, `wall_s_this_invocation`) differ. A corrupted or truncated
last.pt is refused with a warning naming it and the training resumes from previous.pt, the
resume state before it. Tiny synthetic data and a 16-wide model; the trainings are slow-marked.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from predictor import checkpoint
from predictor.checkpoint import CheckpointError, read_checkpoint, read_newest_good, save_keeping_previous
from predictor.config import ModelConfig
from predictor.pioformer import Pioformer
from predictor.synthetic import write_synthetic_dataset
from predictor.train import HISTORY_FILE, PREVIOUS_FILE, RESUME_FIELDS, STATE_FILE
from sim import cli
from tests.disk_full import FullDisk

#: The repository under test (the killed training runs in a child process from here).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: Fields that hold wall-clock times: the one thing a resumed training may not repeat.
WALL_TIME_FIELDS = ("wall_s", "epoch_s", "train_wall_s", "wall_s_this_invocation")
#: Seconds a child training may take.
CHILD_TIMEOUT_S = 600
#: 12 training samples in batches of 4: 3 steps an epoch, a resume state after every one.
TRAIN_ARGS = ["--epochs", "2", "--batch-size", "4", "--checkpoint-every", "1", "--dim", "16", "--val-samples", "2",
              "--device", "cpu", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(folder, {"train": 12, "val": 4, "test": 2}, agents=(2, 4), per_shard=8)
    return folder


def _train_argv(data, out, *extra: str) -> list[str]:
    return ["train", "--data", str(data), "--out", str(out), *TRAIN_ARGS, *extra]


def _equal(a, b, where: str) -> None:
    """a == b exactly (tensors bitwise), wall times left out."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: {sorted(set(a) ^ set(b))}"
        for k in a:
            if k not in WALL_TIME_FIELDS:
                _equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _assert_same_run(a: Path, b: Path) -> None:
    """Every checkpoint, history and done record of run `b` equals run `a`'s but for wall times."""
    names = sorted(p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file())
    for name in names:
        if name.endswith(".pt"):
            _equal(read_checkpoint(a / name), read_checkpoint(b / name), name)
        elif name.endswith(".jsonl"):
            _equal([json.loads(x) for x in (a / name).read_text().splitlines()],
                   [json.loads(x) for x in (b / name).read_text().splitlines()], name)
        elif name.endswith(".json"):
            _equal(json.loads((a / name).read_text()), json.loads((b / name).read_text()), name)


# ------------------------------------------------------------------------ resume states (cheap)


@pytest.fixture(scope="module")
def tiny_model():
    return Pioformer(ModelConfig(variant="ctn", embed_dim=8))


def _resume_state(model, path: Path, previous: Path, step: int) -> None:
    save_keeping_previous(path, previous, model, 1, extra=dict(dict.fromkeys(RESUME_FIELDS, 0), step=step))


def test_a_damaged_last_state_is_refused_and_the_previous_one_is_resumed(tiny_model, tmp_path, capsys):
    last, previous = tmp_path / STATE_FILE, tmp_path / PREVIOUS_FILE
    assert read_newest_good([last, previous], RESUME_FIELDS, "step") is None
    _resume_state(tiny_model, last, previous, step=3)
    _resume_state(tiny_model, last, previous, step=4)  # the step-3 state becomes previous.pt
    assert read_checkpoint(previous)["step"] == 3
    path, state = read_newest_good([last, previous], RESUME_FIELDS, "step")
    assert path == last and state["step"] == 4
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])  # truncated, as by a bad copy
    path, state = read_newest_good([last, previous], RESUME_FIELDS, "step")
    assert path == previous and state["step"] == 3
    err = capsys.readouterr().err
    assert f"checkpoint {last} is corrupted or truncated" in err and "refused and moved to" in err
    assert not last.exists() and (tmp_path / (STATE_FILE + checkpoint.REFUSED_SUFFIX)).is_file()


def test_no_good_resume_state_is_a_clear_error(tiny_model, tmp_path):
    last, previous = tmp_path / STATE_FILE, tmp_path / PREVIOUS_FILE
    _resume_state(tiny_model, last, previous, step=1)
    save_keeping_previous(last, previous, tiny_model, 1)  # a checkpoint without the resume fields
    previous.write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="no readable checkpoint to resume from") as caught:
        read_newest_good([last, previous], RESUME_FIELDS, "step")
    assert "lacks optimizer" in str(caught.value) and "corrupted or truncated" in str(caught.value)
    assert "run the same command again to train from the start" in str(caught.value)


# ------------------------------------------------------------------------------- trainings (slow)


def _run_child(argv: list[str]) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    return subprocess.Popen([sys.executable, "-m", "sim.cli", *argv], cwd=REPO_ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for(proc: subprocess.Popen, path: Path, timeout_s: float = CHILD_TIMEOUT_S) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline and proc.poll() is None and not path.is_file():
        time.sleep(0.02)


@pytest.mark.slow
def test_a_training_killed_twice_resumes_to_the_same_checkpoints(dataset, tmp_path):
    """SIGKILL in stage 1 (after its first resume state) and again in stage 2, each time resumed:
    the three stages end with the checkpoints, history and final.json of a training never stopped."""
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    child = _run_child(_train_argv(dataset, whole))
    assert child.wait(CHILD_TIMEOUT_S) == 0, child.stderr.read()
    for marker, resume in ((killed / "stage1" / STATE_FILE, ()), (killed / "stage2" / STATE_FILE, ("--resume",))):
        child = _run_child(_train_argv(dataset, killed, *resume))
        _wait_for(child, marker)
        child.send_signal(signal.SIGKILL)
        child.wait()
        assert not (killed / "final.json").exists(), "the training should have been killed mid-way"
    child = _run_child(_train_argv(dataset, killed, "--resume"))
    err = child.communicate(timeout=CHILD_TIMEOUT_S)[1]
    assert child.returncode == 0, err
    assert "stage 1: already done" in err and "stage 2: resuming" in err
    _assert_same_run(whole, killed)


def _interrupted_at_second_validation(monkeypatch, argv) -> None:
    """Run `argv` in this process, stopped (KeyboardInterrupt) where it validates for the second time."""
    from predictor import train as train_mod

    real, calls = train_mod.validate, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_mod, "validate", interrupted)
    assert cli.main(argv) == cli.EXIT_INTERRUPTED
    monkeypatch.setattr(train_mod, "validate", real)


@pytest.mark.slow
def test_a_truncated_resume_state_is_refused_and_the_previous_one_resumed(dataset, tmp_path, monkeypatch, capsys):
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    assert cli.main(_train_argv(dataset, whole, "--stage", "1", "--variant", "ctn")) == 0
    _interrupted_at_second_validation(monkeypatch, _train_argv(dataset, broken, "--stage", "1", "--variant", "ctn"))
    last = broken / "stage1" / STATE_FILE
    assert read_checkpoint(last)["step"] == 6 and read_checkpoint(broken / "stage1" / PREVIOUS_FILE)["step"] == 5
    last.write_bytes(last.read_bytes()[:1000])
    capsys.readouterr()
    assert cli.main(_train_argv(dataset, broken, "--stage", "1", "--variant", "ctn", "--resume")) == 0
    err = capsys.readouterr().err
    assert f"checkpoint {last} is corrupted or truncated" in err and f"step 5 from {broken / 'stage1' / PREVIOUS_FILE}" in err
    (broken / "stage1" / (STATE_FILE + checkpoint.REFUSED_SUFFIX)).unlink()
    _assert_same_run(whole, broken)


@pytest.mark.slow
def test_a_full_disk_stops_the_training_and_resume_finishes_it(dataset, tmp_path, monkeypatch, capsys):
    whole, full = tmp_path / "whole", tmp_path / "full"
    argv = _train_argv(dataset, full, "--stage", "1", "--variant", "ctn")
    assert cli.main(_train_argv(dataset, whole, "--stage", "1", "--variant", "ctn")) == 0
    disk = FullDisk(monkeypatch, tmp_path, STATE_FILE, after=4)  # the fifth resume state finds no room
    capsys.readouterr()
    assert cli.main(argv) == cli.EXIT_DISK_FULL
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("pioformer train")]
    assert "Traceback" not in err and len(lines) == 1
    assert f"writing {full / 'stage1' / STATE_FILE}" in lines[0] and f"{' '.join(argv)} --resume`" in lines[0]
    # The failed save had moved the step-3 state (the end of epoch 1) to previous.pt: the newest whole one.
    assert not (full / "stage1" / STATE_FILE).exists() and read_checkpoint(full / "stage1" / PREVIOUS_FILE)["step"] == 3
    disk.free()
    assert cli.main(argv + ["--resume"]) == 0
    history = (full / "stage1" / HISTORY_FILE).read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in history] == [1, 2]
    _assert_same_run(whole, full)
