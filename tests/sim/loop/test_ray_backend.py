"""The "ray" backend of sim/loop/runner.py on a real local Ray cluster of 2 workers: the same
episodes.jsonl as the local backend; a sweep killed mid-run resumes with every episode exactly
once; a worker process killed mid-episode has that episode run again, once (a worker that dies
on every try gives the episode a failed line), and the sweep ends with every episode once.
Slow: starting a Ray cluster and its workers takes tens of seconds."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.evaluation.experiment import run_grid
from sim.evaluation.metrics import episode_metrics
from sim.loop.episode_log import load_episode_log
from sim.loop.run_dir import EPISODES_FILE, episode_key, read_episodes
from sim.loop.runner import RAY_TASK_RETRIES, make_tasks, run_tasks

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow

#: The repository under test: Ray's worker processes import it through PYTHONPATH (they do not
#: inherit the pytest process's sys.path).
REPO_ROOT = Path(__file__).resolve().parents[3]
#: Takeover at step 19 (sim.loop.episode.TAKEOVER_STEP), then a handful of policy steps.
MAX_STEPS = 24
#: A Ray cluster of this many one-CPU workers.
RAY_WORKERS = 2
#: Seeds past the default dataset's episode seeds (sim.cli.grid.CLOSED_LOOP_FIRST_SEED's rule).
FIRST_SEED = 1000
#: Per-run fields that differ between two runs of the same episode: where and how it ran, how long it took.
RUN_FIELDS = ("provenance", "wall_s")
TIMING_PREFIX = "time_"
#: How long the killed sweep may take to write its first line (Ray's start included).
FIRST_LINE_TIMEOUT_S = 300
#: The environment variable naming the folder where the dying scorer counts each episode's tries.
TRIES_DIR_ENV = "PIOFORMER_TEST_RAY_TRIES"
#: The episodes whose worker the scorer kills: on the first try only, and on every try.
DIES_ONCE, DIES_ALWAYS = episode_key("merge", "idm", FIRST_SEED), episode_key("highway", "idm", FIRST_SEED + 1)
#: The process title of a Ray worker while it runs an episode (Ray names it after the task's function).
EPISODE_WORKER_TITLE = "ray::run_episode_task"


def score_killing_workers(log) -> dict:
    """episode_metrics, after counting the try in TRIES_DIR_ENV; SIGKILLs its own worker on the first
    try of DIES_ONCE and on every try of DIES_ALWAYS (mid-episode: the log is saved, no line returned)."""
    key = episode_key(log.meta["scenario"], log.meta["policy"], log.meta["seed"])
    tries = Path(os.environ[TRIES_DIR_ENV]) / key
    with open(tries, "a") as fh:
        fh.write("try\n")
    if key == DIES_ALWAYS or (key == DIES_ONCE and tries.read_text().count("try") == 1):
        os.kill(os.getpid(), signal.SIGKILL)
    return episode_metrics(log)


def _ray_env() -> dict[str, str]:
    """The environment of a Ray driver and, through its raylet, of its workers."""
    path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")


def _comparable(row: dict) -> dict:
    """An episodes.jsonl line without its provenance and timing fields."""
    return {k: v for k, v in row.items() if k not in RUN_FIELDS and not k.startswith(TIMING_PREFIX)}


def _rows_by_key(out: Path) -> dict[str, dict]:
    rows = read_episodes(out)
    assert len(rows) == len({r["key"] for r in rows})
    return {r["key"]: _comparable(r) for r in rows}


def _keys(out: Path) -> list[str]:
    path = out / EPISODES_FILE
    if not path.is_file():
        return []
    keys = []
    for line in path.read_text().splitlines():
        try:
            keys.append(json.loads(line)["key"])
        except (json.JSONDecodeError, KeyError):  # a line being written
            pass
    return keys


def test_ray_cluster_writes_the_local_backends_episodes(tmp_path, monkeypatch):
    """2 scenes x 2 policies (rule-based and planner-based) x 2 seeds: every line equal to the
    local backend's apart from provenance and timing, and every log's states and controls equal."""
    for name, value in _ray_env().items():
        monkeypatch.setenv(name, value)
    tasks = make_tasks(["merge", "highway"], ["idm", "cv-planner"], 2, FIRST_SEED, max_steps=MAX_STEPS)
    assert run_grid(tasks, tmp_path / "local", workers=1, progress=False) == (len(tasks), 0)
    try:
        assert run_grid(tasks, tmp_path / "ray", workers=RAY_WORKERS, backend="ray", progress=False) == (len(tasks), 0)
        assert ray.cluster_resources().get("CPU") == RAY_WORKERS
    finally:
        ray.shutdown()
    local, remote = _rows_by_key(tmp_path / "local"), _rows_by_key(tmp_path / "ray")
    assert sorted(local) == sorted(t.key for t in tasks)
    assert not any(r.get("error") for r in local.values())
    assert remote == local
    assert {r["provenance"]["backend"] for r in read_episodes(tmp_path / "ray")} == {"ray"}
    for t in tasks:
        a, b = load_episode_log(tmp_path / "local" / t.log_rel), load_episode_log(tmp_path / "ray" / t.log_rel)
        np.testing.assert_array_equal(a["state"], b["state"])
        np.testing.assert_array_equal(a["ego_control"], b["ego_control"])


def test_ray_sweep_killed_mid_run_resumes_with_every_episode_once(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sim.cli", "run", "--scenario", "highway,merge", "--policy", "idm",
            "--episodes", "4", "--seed", str(FIRST_SEED), "--max-steps", str(MAX_STEPS),
            "--workers", str(RAY_WORKERS), "--backend", "ray", "--out", str(out), "--no-report"]
    expected = {t.key for t in make_tasks(["highway", "merge"], ["idm"], 4, FIRST_SEED)}
    env = _ray_env()
    proc = subprocess.Popen(args, env=env, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + FIRST_LINE_TIMEOUT_S
        while time.time() < deadline and proc.poll() is None and not _keys(out):
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and the Ray processes it started
        proc.wait()
    first = _keys(out)
    assert 1 <= len(first) < len(expected), "the sweep should have been killed mid-way"
    with open(out / EPISODES_FILE, "a") as fh:  # a torn line, as a kill during a write leaves
        fh.write('{"key": "highway__idm__se')
    done = subprocess.run(args, env=env, cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    keys = _keys(out)
    assert sorted(keys) == sorted(expected) and len(keys) == len(set(keys))
    assert keys[:len(first)] == first  # the finished ones were kept, not re-run
    assert f"{len(expected) - len(first)} episodes run, {len(first)} already done" in done.stdout
    assert not any(r.get("error") for r in read_episodes(out))
    assert all((out / "logs" / f"{k}.npz").is_file() for k in keys)


def test_a_ray_worker_killed_mid_episode_runs_it_again_once(tmp_path, monkeypatch):
    """2 scenes x idm x 2 seeds; the worker of one episode is killed on its first try, another's on
    every try: the first is run again once and finishes, the second gets one failed line after
    1 + RAY_TASK_RETRIES tries, and every other episode runs once; the sweep goes on to the end."""
    for name, value in _ray_env().items():
        monkeypatch.setenv(name, value)
    tries = tmp_path / "tries"
    tries.mkdir()
    monkeypatch.setenv(TRIES_DIR_ENV, str(tries))
    tasks = make_tasks(["merge", "highway"], ["idm"], 2, FIRST_SEED, max_steps=MAX_STEPS)
    try:
        assert run_tasks(tasks, tmp_path / "run", score_killing_workers, workers=RAY_WORKERS, backend="ray",
                         progress=False) == (len(tasks), 0)
    finally:
        ray.shutdown()
    counts = {p.name: p.read_text().count("try") for p in tries.iterdir()}
    assert counts == {t.key: {DIES_ONCE: 2, DIES_ALWAYS: 1 + RAY_TASK_RETRIES}.get(t.key, 1) for t in tasks}
    lines = [json.loads(x) for x in (tmp_path / "run" / EPISODES_FILE).read_text().splitlines()]
    assert sorted(x["key"] for x in lines) == sorted(t.key for t in tasks)  # each once
    failed = [x for x in lines if x.get("error")]
    assert [x["key"] for x in failed] == [DIES_ALWAYS] and failed[0]["attempt"] == 1
    assert "the Ray worker running the episode died" in failed[0]["error"]


def _episode_workers() -> list[int]:
    """PIDs of this machine's processes titled EPISODE_WORKER_TITLE (Ray workers running an episode)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().startswith(EPISODE_WORKER_TITLE.encode()):
                pids.append(int(proc.name))
        except OSError:  # gone meanwhile
            pass
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").is_file(), reason="finds Ray's workers through /proc")
def test_a_ray_worker_killed_from_outside_leaves_every_episode_once(tmp_path):
    """`pioformer run --backend ray`, and a Ray worker SIGKILLed while it runs an episode: the sweep
    ends (exit 0) with every episode exactly once and none failed."""
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sim.cli", "run", "--scenario", "highway,merge", "--policy", "idm",
            "--episodes", "2", "--seed", str(FIRST_SEED), "--max-steps", str(MAX_STEPS),
            "--workers", str(RAY_WORKERS), "--backend", "ray", "--out", str(out), "--no-report"]
    proc = subprocess.Popen(args, env=_ray_env(), cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline, killed = time.time() + FIRST_LINE_TIMEOUT_S, None
        while time.time() < deadline and proc.poll() is None and killed is None:
            workers = _episode_workers()
            if workers:
                killed = workers[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=FIRST_LINE_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert killed is not None, "no Ray worker was seen running an episode"
    assert proc.returncode == 0, stderr[-3000:]
    keys = _keys(out)
    assert sorted(keys) == sorted(t.key for t in make_tasks(["highway", "merge"], ["idm"], 2, FIRST_SEED))
    assert not any(r.get("error") for r in read_episodes(out))
    assert "4 episodes run, 0 already done" in stdout
