"""Closed-loop episodes of a task grid in worker processes, resumable, into a run directory.

Each task (scenario, policy, seed) is one episode (sim/loop/episode.py); its log is saved
and its line, with whatever the caller's `score` computes from the log (the `run` and
`compare` commands pass sim.evaluation.metrics.episode_metrics), is appended to
episodes.jsonl (sim/loop/run_dir.py has the directory's format and the resume rule).
Workers fix torch to one thread so results do not depend on `workers`; the "ray" backend
runs the same tasks on a Ray cluster.
"""
from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal, Mapping, get_args

from scenarios import SCENARIOS, Scenario
from sim.loop.episode_log import EpisodeLog
from sim.loop.provenance import code_version, package_versions
from sim.loop.run_dir import append_episode, done_keys, episode_key, log_rel
from sim.scene.process import fix_threads

#: Where the tasks run: worker processes on this machine, or a Ray cluster.
Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = get_args(Backend)
#: What an episode's line gets from its log (e.g. sim.evaluation.metrics.episode_metrics);
#: a module-level function, so that it reaches worker processes.
EpisodeScorer = Callable[[EpisodeLog], Mapping[str, Any]]


@dataclass(frozen=True)
class EpisodeTask:
    scenario: str
    policy: str
    seed: int
    max_steps: int | None = None
    #: JSON of planner overrides (sim.loop.policies.planner_config), "" for the closed-loop defaults.
    planner_overrides: str = ""

    @property
    def key(self) -> str:
        return episode_key(self.scenario, self.policy, self.seed)

    @property
    def log_rel(self) -> str:
        return log_rel(self.key)


def make_tasks(scenarios: Iterable[str], policies: Iterable[str], episodes: int, seed: int,
               max_steps: int | None = None, planner_overrides: str = "") -> list[EpisodeTask]:
    """Every scenario x policy x seed (seed .. seed + episodes - 1): the same seeds for every policy."""
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    return [EpisodeTask(s, p, seed + i, max_steps, planner_overrides)
            for s in scenarios for p in policies for i in range(episodes)]


def read_planner_overrides(path: str | None) -> str:
    """The canonical JSON of a --planner-config file (checked by building the config), "" if none."""
    if not path:
        return ""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--planner-config {path} does not exist; give a JSON file of PlannerConfig fields")
    try:
        overrides = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"--planner-config {path} is not valid JSON ({exc})") from None
    if not isinstance(overrides, dict):
        raise ValueError(f"--planner-config {path} must hold a JSON object of PlannerConfig fields")
    from sim.loop.policies import planner_config

    planner_config(overrides)  # bad fields fail here, in the main process
    return json.dumps(overrides, sort_keys=True)


# --------------------------------------------------------------------------------- one task


@functools.lru_cache(maxsize=None)
def _runtime(policy: str, planner_overrides: str = ""):
    """This process's predictor + planner of a policy, built once (the planner build takes seconds)."""
    from sim.loop.episode import PolicyRuntime
    from sim.loop.policies import get_policy, planner_config

    spec = get_policy(policy)
    config = planner_config(json.loads(planner_overrides)) if planner_overrides and spec.uses_planner else None
    return PolicyRuntime.build(spec, config)


def _simulate(task: EpisodeTask, scenario: Scenario) -> EpisodeLog:
    from sim.loop.episode import EpisodeConfig, run_episode

    runtime = _runtime(task.policy, task.planner_overrides)
    return run_episode(scenario, runtime, task.seed, EpisodeConfig(max_steps=task.max_steps))


def _episode_provenance(provenance: Mapping[str, Any], log: EpisodeLog, scenario: Scenario, seed: int) -> dict:
    """The run's provenance plus what this episode ran with (checkpoint, configs, predictor)."""
    meta = log.meta
    return dict(provenance, checkpoint_sha256=meta.get("checkpoint_sha256"), scenario=scenario.summary(),
                planner_config=meta.get("planner_config"), episode_config=meta.get("episode_config"),
                predictor=meta.get("predictor"), seed=seed)


def _is_missing_checkpoint(exc: BaseException) -> bool:
    """A missing checkpoint fails every episode alike: it stops the run instead of being recorded."""
    return isinstance(exc, FileNotFoundError) and "checkpoint" in str(exc)


def run_episode_task(task: EpisodeTask, out_dir: str, provenance: Mapping[str, Any],
                     score: EpisodeScorer) -> dict[str, Any]:
    """Run one episode, save its log, return its line (never raises for an episode failure)."""
    fix_threads()
    scenario = SCENARIOS[task.scenario]
    line: dict[str, Any] = {"key": task.key, "scenario": task.scenario, "policy": task.policy,
                            "seed": task.seed, "level": scenario.level.label}
    t0 = time.perf_counter()
    try:
        log = _simulate(task, scenario)
        log.save(Path(out_dir) / task.log_rel)
        line["log"] = task.log_rel
        line.update(score(log))
        line["provenance"] = _episode_provenance(provenance, log, scenario, task.seed)
    except Exception as exc:  # noqa: BLE001 - a broken episode is recorded, the run goes on
        if _is_missing_checkpoint(exc):
            raise
        line["error"] = f"{type(exc).__name__}: {exc}"
        line["provenance"] = dict(provenance, seed=task.seed)
    line["wall_s"] = time.perf_counter() - t0
    return line


# --------------------------------------------------------------------------------- backends


def _local(tasks: list[EpisodeTask], out_dir: Path, provenance: dict, score: EpisodeScorer,
           workers: int) -> Iterator[dict]:
    if workers <= 1:
        fix_threads()
        for t in tasks:
            yield run_episode_task(t, str(out_dir), provenance, score)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no inherited torch / highway-env state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=fix_threads) as pool:
        futures = [pool.submit(run_episode_task, t, str(out_dir), provenance, score) for t in tasks]
        for f in as_completed(futures):
            yield f.result()


def _ray(tasks: list[EpisodeTask], out_dir: Path, provenance: dict, score: EpisodeScorer,
         workers: int) -> Iterator[dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'pioformer-sim[ray]' (or use --backend local)") from None
    if not ray.is_initialized():
        ray.init(num_cpus=workers if workers > 0 else None, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1)(run_episode_task)
    pending = [remote.remote(t, str(out_dir), provenance, score) for t in tasks]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield ray.get(ready[0])


_BACKEND_RUNNERS = {"local": _local, "ray": _ray}


def check_backend(backend: str) -> Backend:
    """`backend` if it is one of BACKENDS; otherwise a ValueError naming the choices."""
    if backend not in BACKENDS:
        raise ValueError(f"--backend {backend!r} is unknown; choose from {', '.join(BACKENDS)}")
    return backend  # type: ignore[return-value]


def run_tasks(tasks: list[EpisodeTask], out_dir: Path, score: EpisodeScorer, workers: int = 1,
              backend: Backend = "local", progress: bool = True) -> tuple[int, int]:
    """Run the tasks not yet in out_dir/episodes.jsonl; returns (ran, skipped as already done)."""
    run = _BACKEND_RUNNERS[check_backend(backend)]
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    out_dir.mkdir(parents=True, exist_ok=True)
    done = done_keys(out_dir)
    todo = [t for t in tasks if t.key not in done]
    provenance = {"code_version": code_version(), "packages": package_versions(), "backend": backend}
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"episodes -> {out_dir}", unit="ep", disable=not progress or not todo)
    for line in run(todo, out_dir, provenance, score, workers):
        append_episode(out_dir, line)
        bar.update(1)
        if line.get("error"):
            bar.write(f"episode {line['key']} failed: {line['error']}")
    bar.close()
    return len(todo), len(tasks) - len(todo)
