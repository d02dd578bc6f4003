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
from sim.cli.grid import CLOSED_LOOP_FIRST_SEED, check_seeds
from sim.evaluation.experiment import run_grid
from sim.loop.policies.registry import resolve_policies
from sim.loop.run_dir import EPISODES_FILE, done_keys
from sim.loop.runner import EpisodeTask, make_tasks

MAX_STEPS = 24  # takeover at 19: a handful of policy steps


def _keys(out):
    return [json.loads(line)["key"] for line in (out / EPISODES_FILE).read_text().splitlines()]


@pytest.mark.slow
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
    expected = {t.key for t in make_tasks(["highway", "merge"], ["idm"], 4, CLOSED_LOOP_FIRST_SEED)}
    assert sorted(keys) == sorted(expected) and len(keys) == len(set(keys))
    assert keys[:len(first)] == first  # the finished ones were kept, not re-run
    assert f"{8 - len(first)} episodes run, {len(first)} already done" in done.stdout
    assert all((out / "logs" / f"{k}.npz").is_file() for k in keys)
    assert (out / "summary.json").is_file()


def test_resume_after_a_torn_line_runs_each_missing_episode_once(tmp_path):
    """In one process, what the kill test checks across processes: a run stopped part-way, its last
    line torn, resumes with the finished episodes kept and every other one run exactly once."""
    tasks = [EpisodeTask("merge", "idm", seed, MAX_STEPS) for seed in (5, 6, 7)]
    assert run_grid(tasks[:1], tmp_path, progress=False) == (1, 0)
    first = _keys(tmp_path)
    with open(tmp_path / EPISODES_FILE, "a") as fh:
        fh.write('{"key": "merge__idm__se')
    assert run_grid(tasks, tmp_path, progress=False) == (2, 1)
    keys = _keys(tmp_path)
    assert keys[:1] == first and sorted(keys) == sorted(t.key for t in tasks)


def test_finished_grid_is_not_rerun(tmp_path):
    tasks = [EpisodeTask("merge", "idm", 5, MAX_STEPS)]
    assert run_grid(tasks, tmp_path, progress=False) == (1, 0)
    assert run_grid(tasks, tmp_path, progress=False) == (0, 1)
    assert done_keys(tmp_path) == {"merge__idm__seed5"}


def test_summary_reports_speed_clamps(tmp_path):
    """The closed-loop summary counts vehicles that would have reversed."""
    from sim.evaluation.experiment import write_summary
    from sim.loop.run_dir import read_episodes

    run_grid([EpisodeTask("intersection", "idm", 0, 60)], tmp_path, progress=False)
    (row,) = read_episodes(tmp_path)
    assert row["speed_clamps"] >= row["speed_clamped_vehicles"] >= 0
    summary = json.loads(write_summary(tmp_path).read_text())
    assert summary["speed_clamps"] == row["speed_clamps"]
    assert "speed clamps/episode" in summary["by_scenario"][0]


@pytest.mark.parametrize("command", ["run", "compare"])
def test_closed_loop_without_scenarios_runs_the_five_original_scenes(command, monkeypatch, tmp_path):
    """No --scenario(s): the main job's five scenes, not the dense ones added for the dataset."""
    from scenarios import DEFAULT_RUN_SCENARIOS
    from sim.evaluation import experiment

    grids = []
    monkeypatch.setattr(experiment, "run_grid", lambda tasks, out_dir, **kw: (grids.append(tasks), (0, 0))[1])
    monkeypatch.setattr(experiment, "finish_run", lambda *a, **kw: None)
    argv = [command, "--policy" if command == "run" else "--policies", "idm", "--episodes", "1", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    (tasks,) = grids
    assert [t.scenario for t in tasks] == list(DEFAULT_RUN_SCENARIOS)


@pytest.mark.parametrize("command", ["run", "compare"])
@pytest.mark.parametrize("plural", [False, True])
def test_run_and_compare_take_the_singular_and_the_plural(command, plural, monkeypatch, tmp_path):
    """--scenario/--scenarios and --policy/--policies mean the same to both commands."""
    from sim.evaluation import experiment

    grids = []
    monkeypatch.setattr(experiment, "run_grid", lambda tasks, out_dir, **kw: (grids.append(tasks), (0, 0))[1])
    monkeypatch.setattr(experiment, "finish_run", lambda *a, **kw: None)
    s = "s" if plural else ""
    argv = [command, f"--scenario{s}", "merge", "--polic" + ("ies" if plural else "y"), "idm,cv-planner",
            "--episodes", "1", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    (tasks,) = grids
    assert sorted((t.scenario, t.policy) for t in tasks) == [("merge", "cv-planner"), ("merge", "idm")]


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


@pytest.mark.parametrize("command", ["run", "compare"])
def test_dataset_seeds_are_refused_unless_allowed(command, tmp_path, capsys):
    from sim.data.dataset import DEFAULT_DATASET

    scenario_flag = "--scenario" if command == "run" else "--scenarios"
    policy_flag = "--policy" if command == "run" else "--policies"
    argv = [command, scenario_flag, "highway", policy_flag, "idm", "--seed", "0", "--episodes", "3",
            "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    highway = f"highway {DEFAULT_DATASET.seed}-{DEFAULT_DATASET.seed + DEFAULT_DATASET.episodes['highway'] - 1}"
    assert f"overlap the default dataset's episode seeds ({highway})" in err and "--allow-dataset-seeds" in err
    assert "Traceback" not in err and not (tmp_path / "episodes.jsonl").exists()
    # The ranges come from the dataset's own definition: the first seed past it is accepted.
    last = DEFAULT_DATASET.seed + DEFAULT_DATASET.episodes["highway"] - 1
    with pytest.raises(ValueError, match="overlap"):
        check_seeds(["highway"], last, 1, allow_dataset_seeds=False)
    check_seeds(["highway"], last + 1, 100, allow_dataset_seeds=False)
    check_seeds(["highway"], 0, 3, allow_dataset_seeds=True)
    assert "may have trained on these episodes" in capsys.readouterr().err
    assert CLOSED_LOOP_FIRST_SEED > max(DEFAULT_DATASET.seed + n for n in DEFAULT_DATASET.episodes.values())


def test_compare_in_passes_compares_every_finished_episode_of_the_run(tmp_path, capsys, monkeypatch):
    """A grid run in passes (100 seeds for some policies, 50 for others) is compared as one:
    comparison.json covers the earlier invocation's episodes too, with each cell's count."""
    from sim.evaluation import experiment

    monkeypatch.setattr(experiment, "finish_run", lambda *a, **kw: None)  # the report: tested elsewhere
    base = ["compare", "--scenarios", "merge", "--max-steps", "3", "--workers", "1", "--out", str(tmp_path)]
    assert cli.main(base + ["--policies", "idm", "--episodes", "2"]) == 0
    assert cli.main(base + ["--policies", "pdm-closed", "--episodes", "1"]) == 0
    assert "also covers 2 finished episodes of earlier invocations" in capsys.readouterr().out
    comp = json.loads((tmp_path / "comparison.json").read_text())
    assert comp["episodes_per_cell"] == {"merge/idm": 2, "merge/pdm-closed": 1}
    assert comp["policies"] == ["pdm-closed", "idm"] and comp["scenarios"] == ["merge"]  # the registry's order
