"""`pioformer run` (sim/cli/run.py over sim/loop/runner.py): resume after a kill, bad input, the no-checkpoint fallback."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

import predictor
from sim import cli
from sim.evaluation.experiment import run_grid
from sim.loop.policies import resolve_policies
from sim.loop.run_dir import EPISODES_FILE, done_keys
from sim.loop.runner import EpisodeTask, make_tasks

MAX_STEPS = 24  # takeover at 19: a handful of policy steps


def _keys(out):
    return [json.loads(line)["key"] for line in (out / EPISODES_FILE).read_text().splitlines()]


def test_resume_after_a_kill_neither_loses_nor_repeats(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sim.cli", "run", "--scenario", "highway,merge", "--policy", "idm",
            "--episodes", "4", "--max-steps", str(MAX_STEPS), "--workers", "1", "--out", str(out), "--no-report"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not ((out / EPISODES_FILE).is_file() and _keys(out)):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = _keys(out)
    assert 1 <= len(first) < 8, "the run should have been killed mid-way"
    with open(out / EPISODES_FILE, "a") as fh:  # a torn line, as a kill during a write leaves
        fh.write('{"key": "highway__idm__se')
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    keys = _keys(out)
    expected = {t.key for t in make_tasks(["highway", "merge"], ["idm"], 4, 0)}
    assert sorted(keys) == sorted(expected) and len(keys) == len(set(keys))
    assert keys[:len(first)] == first  # the finished ones were kept, not re-run
    assert f"{8 - len(first)} episodes run, {len(first)} already done" in done.stdout
    assert all((out / "logs" / f"{k}.npz").is_file() for k in keys)
    assert (out / "summary.json").is_file()


def test_finished_grid_is_not_rerun(tmp_path):
    tasks = [EpisodeTask("merge", "idm", 5, MAX_STEPS)]
    assert run_grid(tasks, tmp_path, progress=False) == (1, 0)
    assert run_grid(tasks, tmp_path, progress=False) == (0, 1)
    assert done_keys(tmp_path) == {"merge__idm__seed5"}


@pytest.mark.parametrize("argv,needle", [
    (["run", "--policy", "cv-planner,teleport"], "known policies: pioformer-planner"),
    (["run", "--scenario", "moon"], "known scenarios: highway"),
    (["run", "--episodes", "0", "--policy", "idm"], "--episodes: must be an integer >= 1, got 0"),
])
def test_bad_input_is_one_clear_line(argv, needle, tmp_path, capsys):
    assert cli.main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_missing_checkpoint_fails_with_the_training_command(monkeypatch, tmp_path, capsys):
    def missing(kind, **kwargs):
        raise FileNotFoundError("no weights")

    monkeypatch.setattr(predictor, "load_pretrained", missing)
    assert cli.main(["run", "--policy", "pioformer-planner", "--out", str(tmp_path)]) == 2
    assert "pioformer train" in capsys.readouterr().err
    # With no --policy the main job falls back to cv-planner + idm and says so.
    assert [p.name for p in resolve_policies(None)] == ["cv-planner", "idm"]
    assert "WARNING" in capsys.readouterr().err


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ValueError, match="pip install 'pioformer-sim\\[ray\\]'"):
        run_grid([EpisodeTask("merge", "idm", 0, MAX_STEPS)], tmp_path, backend="ray", progress=False)


@pytest.mark.slow
def test_results_do_not_depend_on_workers(tmp_path):
    import numpy as np

    from sim.loop.episode_log import load_episode_log

    tasks = make_tasks(["highway", "intersection"], ["cv-planner"], 1, 7, max_steps=MAX_STEPS + 6)
    run_grid(tasks, tmp_path / "one", workers=1, progress=False)
    run_grid(tasks, tmp_path / "two", workers=2, progress=False)
    for t in tasks:
        a = load_episode_log(tmp_path / "one" / t.log_rel)
        b = load_episode_log(tmp_path / "two" / t.log_rel)
        np.testing.assert_array_equal(a["state"], b["state"])
        np.testing.assert_array_equal(a["ego_control"], b["ego_control"])
