"""Closed-loop episodes of a task grid in worker processes, resumable, into a run directory.

Each task (scenario, policy, seed) is one episode (sim/loop/episode.py); its log is saved
and its line, with whatever the caller's `score` computes from the log (the `run` and
`compare` commands pass sim.evaluation.metrics.episode_metrics), is appended to
episodes.jsonl (sim/loop/run_dir.py has the directory's format and the resume rule).
Workers fix torch to one thread so results do not depend on `workers`; the "ray" backend
runs the same tasks on a Ray cluster.

Faults: a full disk (atomic_io.DiskFullError, from an episode's log or from episodes.jsonl) ends
the sweep at once, the episodes not yet started cancelled; the episodes it was writing get no
line, so the same command re-runs them. On Ray, an episode whose worker process dies (killed,
out of memory) is run again once (RAY_TASK_RETRIES); if that worker dies too, the episode gets a
failed line, as an episode that raises, and the sweep goes on.
"""
from __future__ import annotations

import contextlib
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal, Mapping, get_args

from atomic_io import DiskFullError
from scenarios import SCENARIOS, Scenario
from sim.errors import ArgumentError, PlannerOverrideError
from sim.loop.episode_log import EpisodeLog
from sim.loop.provenance import code_version, package_versions
from sim.loop.run_dir import LOG_DIR, MAX_ATTEMPTS, append_episode, done_keys, episode_key, failed_attempts, log_rel
from sim.scene.process import fix_threads
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, check_traffic_mode

#: Where the tasks run: worker processes on this machine, or a Ray cluster.
Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = get_args(Backend)
#: Times Ray runs an episode again when the worker process running it dies (a system failure;
#: an episode that raises is recorded, not retried).
RAY_TASK_RETRIES = 1
#: What an episode's line gets from its log (e.g. sim.evaluation.metrics.episode_metrics);
#: a module-level function, so that it reaches worker processes.
EpisodeScorer = Callable[[EpisodeLog], Mapping[str, Any]]


@dataclass(frozen=True)
class EpisodeTask:
    scenario: str
    policy: str
    seed: int
    max_steps: int | None = None
    #: JSON of planner overrides (sim.loop.policies.closed_loop_config.planner_config), "" for the closed-loop defaults.
    planner_overrides: str = ""
    #: The traffic mode (sim/scene/traffic_mode.py TRAFFIC_MODES); every line of the run says which ran.
    traffic: str = DEFAULT_TRAFFIC

    @property
    def key(self) -> str:
        return episode_key(self.scenario, self.policy, self.seed)

    @property
    def log_rel(self) -> str:
        return log_rel(self.key)


def make_tasks(scenarios: Iterable[str], policies: Iterable[str], episodes: int, seed: int,
               max_steps: int | None = None, planner_overrides: str = "",
               traffic: str = DEFAULT_TRAFFIC) -> list[EpisodeTask]:
    """Every scenario x policy x seed (seed .. seed + episodes - 1): the same seeds for every policy."""
    check_traffic_mode(traffic)
    if episodes < 1:
        raise ArgumentError(f"--episodes must be >= 1, got {episodes}")
    if seed < 0:
        raise ArgumentError(f"--seed must be >= 0 (highway-env seeds are non-negative), got {seed}")
    if max_steps is not None and max_steps < 1:
        raise ArgumentError(f"--max-steps must be >= 1 (or None for the scenario's duration), got {max_steps}")
    return [EpisodeTask(s, p, seed + i, max_steps, planner_overrides, traffic)
            for s in scenarios for p in policies for i in range(episodes)]


def read_planner_overrides(spec: str | None) -> str:
    """The canonical JSON of --planner-config (a JSON object, inline or in a file), "" if none.

    Every override is checked here, in the main process and before the first episode, by building
    the closed loop's PlannerConfig (sim.loop.policies.closed_loop_config.planner_config): PlannerOverrideError
    naming the option, the field, what was found and what is expected.
    """
    if not spec:
        return ""
    inline = spec.lstrip().startswith(("{", "["))
    source = "--planner-config" if inline else f"--planner-config {spec}"
    if inline:
        text = spec
    else:
        p = Path(spec)
        if not p.is_file():
            raise FileNotFoundError(f"--planner-config {spec} does not exist; give a JSON file (or an inline "
                                    "JSON object) of PlannerConfig fields")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise PlannerOverrideError(f"{source}: not UTF-8 text; expected a JSON object of PlannerConfig fields") from None
    try:
        overrides = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlannerOverrideError(f"{source}: invalid JSON at line {exc.lineno} column {exc.colno} ({exc.msg}); "
                                   "expected a JSON object of PlannerConfig fields") from None
    if not isinstance(overrides, dict):
        raise PlannerOverrideError(f"{source}: found {type(overrides).__name__} {text.strip()[:40]!r}; "
                                   "expected a JSON object of PlannerConfig fields, e.g. '{\"num_modes\": 3}'")
    from sim.loop.policies.closed_loop_config import planner_config

    try:
        planner_config(overrides)
    except PlannerOverrideError as exc:
        raise PlannerOverrideError(f"{source}: {exc}") from None
    return json.dumps(overrides, sort_keys=True)


# --------------------------------------------------------------------------------- one task


def build_policy_with_overrides(policy: str, planner_overrides: str = ""):
    """The registered policy (sim.loop.policies.registry) with the planner overrides of
    read_planner_overrides ("" none) on the closed loop's PlannerConfig."""
    from sim.loop.policies.closed_loop_config import planner_config
    from sim.loop.policies.registry import build_policy

    return build_policy(policy, planner_config(json.loads(planner_overrides)) if planner_overrides else None)


@functools.lru_cache(maxsize=None)
def _policy(policy: str, planner_overrides: str = ""):
    """This process's policy, built once (a planner build takes seconds) and reset by each episode."""
    return build_policy_with_overrides(policy, planner_overrides)


def simulate_task(task: EpisodeTask, scenario: Scenario) -> EpisodeLog:
    """The episode of a task (deterministic for its seed), with this process's policy."""
    from sim.loop.episode import EpisodeConfig, run_episode

    return run_episode(scenario, _policy(task.policy, task.planner_overrides), task.seed,
                       EpisodeConfig(max_steps=task.max_steps, traffic=task.traffic))


def _episode_provenance(provenance: Mapping[str, Any], log: EpisodeLog, scenario: Scenario, seed: int) -> dict:
    """The run's provenance plus what this episode ran with (checkpoint, configs, predictor)."""
    meta = log.meta
    return dict(provenance, checkpoint_sha256=meta.get("checkpoint_sha256"), scenario=scenario.summary(),
                planner_config=meta.get("planner_config"), episode_config=meta.get("episode_config"),
                predictor=meta.get("predictor"), seed=seed)


def _stops_the_run(exc: BaseException) -> bool:
    """A missing checkpoint fails every episode alike, and a full disk is no failure of the episode:
    both stop the run instead of being recorded."""
    return isinstance(exc, DiskFullError) or (isinstance(exc, FileNotFoundError) and "checkpoint" in str(exc))


def _task_line(task: EpisodeTask) -> dict[str, Any]:
    """The identity fields of a task's line in episodes.jsonl."""
    return {"key": task.key, "scenario": task.scenario, "policy": task.policy, "seed": task.seed,
            "level": SCENARIOS[task.scenario].level.label, "traffic": task.traffic}


def failed_line(task: EpisodeTask, provenance: Mapping[str, Any], error: str, wall_s: float = 0.0) -> dict[str, Any]:
    """The line of an episode that failed with `error` ("<type>: <message>")."""
    return dict(_task_line(task), error=error, provenance=dict(provenance, seed=task.seed), wall_s=wall_s)


def run_episode_task(task: EpisodeTask, out_dir: str, provenance: Mapping[str, Any],
                     score: EpisodeScorer) -> dict[str, Any]:
    """Run one episode, save its log, return its line (never raises for an episode failure; raises
    for what stops the run: a missing checkpoint, a full disk)."""
    fix_threads()
    scenario = SCENARIOS[task.scenario]
    line = _task_line(task)
    t0 = time.perf_counter()
    try:
        log = simulate_task(task, scenario)
        log.save(Path(out_dir) / task.log_rel)
        line["log"] = task.log_rel
        line.update(score(log))
        line["provenance"] = _episode_provenance(provenance, log, scenario, task.seed)
    except Exception as exc:  # noqa: BLE001 - a broken episode is recorded, the run goes on
        if _stops_the_run(exc):
            raise
        return failed_line(task, provenance, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)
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
        try:
            for f in as_completed(futures):
                yield f.result()
        finally:  # the run stopped (a full disk, a signal): the episodes not yet started are not started
            for f in futures:
                f.cancel()


def _ray_result(ray: Any, ref: Any, task: EpisodeTask, provenance: dict) -> dict:
    """The line of a finished Ray task: its result; the cause of what it raised (a full disk, a
    missing checkpoint), raised here; a failed line when its worker died on every try."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:  # the task raised: what stops the run
        cause = exc.cause if isinstance(exc.cause, Exception) else None
        if cause is None:
            raise
        raise cause from None
    except ray.exceptions.RayError as exc:  # the worker process died (killed, out of memory ...)
        reason = " ".join(str(exc).split())[:300]
        return failed_line(task, provenance, f"{type(exc).__name__}: the Ray worker running the episode died on "
                                             f"{1 + RAY_TASK_RETRIES} tries ({reason})")


def _ray(tasks: list[EpisodeTask], out_dir: Path, provenance: dict, score: EpisodeScorer,
         workers: int) -> Iterator[dict]:
    try:
        import ray
    except ImportError:
        raise ArgumentError("--backend ray needs Ray: pip install 'pioformer-sim[ray]' (or use --backend local)") from None
    if not ray.is_initialized():
        ray.init(num_cpus=workers if workers > 0 else None, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES, retry_exceptions=False)(run_episode_task)
    by_ref = {remote.remote(t, str(out_dir), provenance, score): t for t in tasks}
    pending = list(by_ref)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield _ray_result(ray, ready[0], by_ref[ready[0]], provenance)
    finally:  # the run stopped: the episodes not yet done are cancelled
        for ref in pending:
            ray.cancel(ref)


_BACKEND_RUNNERS = {"local": _local, "ray": _ray}


def check_backend(backend: str) -> Backend:
    """`backend` if it is one of BACKENDS; otherwise a ValueError naming the choices."""
    if backend not in BACKENDS:
        raise ArgumentError(f"--backend {backend!r} is unknown; choose from {', '.join(BACKENDS)}")
    return backend  # type: ignore[return-value]


def run_tasks(tasks: list[EpisodeTask], out_dir: Path, score: EpisodeScorer, workers: int = 1,
              backend: Backend = "local", progress: bool = True) -> tuple[int, int]:
    """Run the tasks not yet done in out_dir/episodes.jsonl (finished, or failed MAX_ATTEMPTS times:
    sim/loop/run_dir.py); returns (ran, skipped as already done)."""
    run = _BACKEND_RUNNERS[check_backend(backend)]
    if workers < 1:
        raise ArgumentError(f"--workers must be >= 1, got {workers}")
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in (out_dir / LOG_DIR).glob(".*.tmp"):  # a log being written when a run or a worker was killed
        stale.unlink()
    done = done_keys(out_dir)
    failures = failed_attempts(out_dir)
    todo = [t for t in tasks if t.key not in done]
    provenance = {"code_version": code_version(), "packages": package_versions(), "backend": backend}
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"episodes -> {out_dir}", unit="ep", disable=not progress or not todo)
    try:  # closing: a run that stops here (a full disk, a signal) stops its workers before the caller goes on
        with contextlib.closing(run(todo, out_dir, provenance, score, workers)) as lines:
            _record(lines, out_dir, failures, bar)
    finally:
        bar.close()
    return len(todo), len(tasks) - len(todo)


def _record(lines: Iterator[dict], out_dir: Path, failures: Mapping[str, int], bar: Any) -> None:
    """Append each finished episode's line to episodes.jsonl (failed ones numbered by attempt)."""
    for line in lines:
        if line.get("error"):
            line["attempt"] = failures.get(line["key"], 0) + 1
        append_episode(out_dir, line)
        bar.update(1)
        if line.get("error"):
            then = ("failed for good" if line["attempt"] >= MAX_ATTEMPTS
                    else "run again on resume (the same command)")
            bar.write(f"episode {line['key']} failed (attempt {line['attempt']} of {MAX_ATTEMPTS}, {then}): "
                      f"{line['error']}")
