"""`pioformer run`: closed-loop episodes in worker processes, resumable, then a summary and a report.

Layout of a run directory (`--out`):
  episodes.jsonl   one JSON line per finished episode (identity, metrics, provenance, log path),
                   appended by the main process with one O_APPEND write each
  logs/*.npz       one episode log each (sim/loop/episode_log.py), written atomically BEFORE its line
  summary.json     aggregates per scenario and per interaction level (sim/evaluation/aggregate.py)
  report.html/.md  sim/evaluation/report.py

Resume: an episode is done when its line is in episodes.jsonl. A killed run leaves at most
a torn last line (dropped on restart) and logs without lines (re-run and overwritten), so a
re-run neither loses nor repeats an episode. Workers fix torch to one thread so results do
not depend on --workers; `--backend ray` runs the same tasks on a Ray cluster.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from scenarios import DEFAULT_SCENARIOS, SCENARIOS, parse_scenarios
from predictor.atomic_io import write_text_atomic

#: Defaults of the main job (`pioformer run` with no arguments): a few minutes on 2 cores.
DEFAULT_EPISODES = 3
DEFAULT_WORKERS = 2
DEFAULT_OUT = "runs/main"
BACKENDS = ("local", "ray")
#: Closed-loop seeds start here: no dataset uses them (the default dataset's run from 0).
CLOSED_LOOP_FIRST_SEED = 100_000
#: Packages whose versions go into every episode's provenance.
PROVENANCE_PACKAGES = ("numpy", "scipy", "torch", "highway-env", "gymnasium", "casadi", "matplotlib")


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
        return f"{self.scenario}__{self.policy}__seed{self.seed}"

    @property
    def log_rel(self) -> str:
        return f"logs/{self.key}.npz"


def code_version() -> str | None:
    """The git commit of this checkout (+"-dirty" with local changes), or None outside git."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def package_versions() -> dict[str, str | None]:
    from importlib import metadata

    out: dict[str, str | None] = {}
    for name in PROVENANCE_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = sys.version.split()[0]
    return out


def _fix_threads() -> None:
    """One torch/BLAS thread per worker: results must not depend on --workers."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


@functools.lru_cache(maxsize=None)
def _runtime(policy: str, planner_overrides: str = ""):
    """This process's predictor + planner of a policy, built once (the planner build takes seconds)."""
    from sim.loop.episode import PolicyRuntime
    from sim.loop.policies import get_policy, planner_config

    spec = get_policy(policy)
    config = planner_config(json.loads(planner_overrides)) if planner_overrides and spec.uses_planner else None
    return PolicyRuntime.build(spec, config)


def run_task(task: EpisodeTask, out_dir: str, provenance: dict[str, Any]) -> dict[str, Any]:
    """Run one episode, save its log, return its summary line (never raises for an episode failure)."""
    _fix_threads()
    from sim.loop.episode import EpisodeConfig, run_episode
    from sim.evaluation.metrics import episode_metrics

    scenario = SCENARIOS[task.scenario]
    line: dict[str, Any] = {"key": task.key, "scenario": task.scenario, "policy": task.policy,
                            "seed": task.seed, "level": scenario.level.label}
    t0 = time.perf_counter()
    try:
        runtime = _runtime(task.policy, task.planner_overrides)
        log = run_episode(scenario, runtime, task.seed, EpisodeConfig(max_steps=task.max_steps))
        log.save(Path(out_dir) / task.log_rel)
        line["log"] = task.log_rel
        line.update(episode_metrics(log))
        prov = dict(provenance)
        prov.update(checkpoint_sha256=log.meta.get("checkpoint_sha256"), scenario=scenario.summary(),
                    planner_config=log.meta.get("planner_config"), episode_config=log.meta.get("episode_config"),
                    predictor=log.meta.get("predictor"), seed=task.seed)
        line["provenance"] = prov
    except Exception as exc:  # noqa: BLE001 - a broken episode is recorded, the run goes on
        if isinstance(exc, FileNotFoundError) and "checkpoint" in str(exc):
            raise
        line["error"] = f"{type(exc).__name__}: {exc}"
        line["provenance"] = dict(provenance, seed=task.seed)
    line["wall_s"] = time.perf_counter() - t0
    return line


# --------------------------------------------------------------------------------- bookkeeping


def done_keys(out_dir: Path) -> set[str]:
    """Keys of the episodes in episodes.jsonl; a torn last line (killed mid-write) is removed."""
    from sim.evaluation.report import EPISODES_FILE

    path = out_dir / EPISODES_FILE
    if not path.is_file():
        return set()
    keys, good, torn = set(), [], False
    for raw in path.read_text().splitlines():
        if not raw.strip():
            continue
        try:
            keys.add(json.loads(raw)["key"])
            good.append(raw)
        except (json.JSONDecodeError, KeyError, TypeError):
            torn = True
    if torn:
        write_text_atomic(path, "".join(g + "\n" for g in good))
    return keys


def json_safe(value: Any) -> Any:
    """Plain JSON types; non-finite floats become None (they never reach a report as NaN)."""
    import math

    import numpy as np

    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(float(value)) else None
    return value


def append_line(out_dir: Path, line: dict[str, Any]) -> None:
    """Append one JSON line with a single O_APPEND write, then fsync."""
    from sim.evaluation.report import EPISODES_FILE

    data = (json.dumps(json_safe(line), sort_keys=True, allow_nan=False) + "\n").encode()
    fd = os.open(out_dir / EPISODES_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def write_summary(out_dir: Path) -> Path:
    """summary.json: per (scenario, policy) and (level, policy), every SUMMARY_COLUMNS estimate, collisions
    by type and comfort failures by check (sim.evaluation.aggregate.cell_entry), CLS included."""
    from sim.evaluation.aggregate import cell_entry, group_by
    from sim.evaluation.report import SUMMARY_FILE, read_episodes
    from sim.evaluation.score import add_scores

    rows = add_scores(r for r in read_episodes(out_dir) if not r.get("error"))
    summary: dict[str, Any] = {"episodes": len(rows), "failed": len(read_episodes(out_dir)) - len(rows),
                               "by_scenario": [], "by_level": []}
    for key, target in (("scenario", "by_scenario"), ("level", "by_level")):
        for (k, policy), group in sorted(group_by(rows, key, "policy").items(), key=lambda kv: str(kv[0])):
            summary[target].append({key: k, "policy": policy, **cell_entry(group)})
    path = out_dir / SUMMARY_FILE
    write_text_atomic(path, json.dumps(summary, indent=1, allow_nan=False))
    return path


# --------------------------------------------------------------------------------- backends


def _local(tasks: list[EpisodeTask], out_dir: Path, provenance: dict, workers: int) -> Iterator[dict]:
    if workers <= 1:
        _fix_threads()
        for t in tasks:
            yield run_task(t, str(out_dir), provenance)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no inherited torch / highway-env state
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_fix_threads) as pool:
        futures = [pool.submit(run_task, t, str(out_dir), provenance) for t in tasks]
        for f in as_completed(futures):
            yield f.result()


def _ray(tasks: list[EpisodeTask], out_dir: Path, provenance: dict, workers: int) -> Iterator[dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'pioformer-sim[ray]' (or use --backend local)") from None
    if not ray.is_initialized():
        ray.init(num_cpus=workers if workers > 0 else None, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1)(run_task)
    pending = [remote.remote(t, str(out_dir), provenance) for t in tasks]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield ray.get(ready[0])


def run_grid(tasks: list[EpisodeTask], out_dir: Path, workers: int = 1, backend: str = "local",
             progress: bool = True) -> tuple[int, int]:
    """Run the tasks not yet in out_dir/episodes.jsonl; returns (ran, skipped as already done)."""
    if backend not in BACKENDS:
        raise ValueError(f"--backend {backend!r} is unknown; choose from {', '.join(BACKENDS)}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    out_dir.mkdir(parents=True, exist_ok=True)
    done = done_keys(out_dir)
    todo = [t for t in tasks if t.key not in done]
    provenance = {"code_version": code_version(), "packages": package_versions(), "backend": backend}
    run = _local if backend == "local" else _ray
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=f"episodes -> {out_dir}", unit="ep", disable=not progress or not todo)
    for line in run(todo, out_dir, provenance, workers):
        append_line(out_dir, line)
        bar.update(1)
        if line.get("error"):
            bar.write(f"episode {line['key']} failed: {line['error']}")
    bar.close()
    return len(todo), len(tasks) - len(todo)


def dataset_seed_overlap(scenarios: Iterable[str], first: int, count: int) -> dict[str, tuple[int, int]]:
    """{scenario: (first, last) of the default dataset's episode seeds} for the scenarios whose
    dataset seeds intersect first .. first + count - 1 (sim/data/dataset.py DEFAULT_DATASET)."""
    from sim.data.dataset import DEFAULT_DATASET

    last = first + count - 1
    out = {}
    for name in scenarios:
        n = DEFAULT_DATASET.episodes.get(name)
        if n:
            lo, hi = DEFAULT_DATASET.seed, DEFAULT_DATASET.seed + n - 1
            if first <= hi and lo <= last:
                out[name] = (lo, hi)
    return out


def check_seeds(scenarios: Iterable[str], first: int, count: int, allow_dataset_seeds: bool) -> None:
    """Refuse closed-loop seeds the default dataset trains or validates on, unless allowed."""
    overlap = dataset_seed_overlap(scenarios, first, count)
    if not overlap:
        return
    ranges = ", ".join(f"{k} {lo}-{hi}" for k, (lo, hi) in overlap.items())
    if allow_dataset_seeds:
        print(f"note: seeds {first}-{first + count - 1} are also default-dataset episode seeds ({ranges}); "
              "the predictors may have trained on these episodes", file=sys.stderr)
        return
    raise ValueError(
        f"--seed {first} with --episodes {count} uses seeds {first}-{first + count - 1}, which overlap the default "
        f"dataset's episode seeds ({ranges}): the predictors trained on those episodes. Use --seed "
        f"{CLOSED_LOOP_FIRST_SEED} (the default) or pass --allow-dataset-seeds"
    )


def make_tasks(scenarios: Iterable[str], policies: Iterable[str], episodes: int, seed: int,
               max_steps: int | None = None, planner_overrides: str = "") -> list[EpisodeTask]:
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


def check_policies(policies: list) -> None:
    """Fail early, in the main process, if a policy's predictor cannot be built (missing checkpoint)."""
    from sim.loop.policies import build_predictor

    for spec in policies:
        if spec.predictor in ("pioformer", "ctn"):
            build_predictor(spec)


# --------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=None,
                        help=f"scenario name, comma list or 'all' (default: {', '.join(DEFAULT_SCENARIOS)})")
    parser.add_argument("--policy", default=None,
                        help="comma list of policies (default: pioformer-planner,idm; "
                             "falls back to cv-planner,idm while no checkpoint ships)")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes (seeds) per scenario and policy")
    parser.add_argument("--seed", type=int, default=CLOSED_LOOP_FIRST_SEED,
                        help=f"first seed; episode i uses seed + i (default {CLOSED_LOOP_FIRST_SEED}: no dataset uses it)")
    parser.add_argument("--allow-dataset-seeds", action="store_true",
                        help="allow seeds the default dataset also uses (its predictors trained on those episodes)")
    parser.add_argument("--out", default=DEFAULT_OUT, help="run directory (resumed if it exists)")
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="worker processes")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or a Ray cluster")
    parser.add_argument("--gif", action="store_true", help="render GIFs of chosen episodes into the report")
    parser.add_argument("--max-steps", type=int, default=None, help="cut every episode after this many steps (smoke tests)")
    parser.add_argument("--planner-config", default=None,
                        help="JSON file of planner overrides (PlannerConfig fields; nested weights/margins/solver)")
    parser.add_argument("--no-report", action="store_true", help="skip the report")


def resolve_policies(spec: str | None) -> list:
    """The policies to run; with no --policy, pioformer-planner + idm, or cv-planner + idm (said loudly)."""
    from sim.loop.policies import FALLBACK_POLICIES, parse_policies

    policies = parse_policies(spec)
    if spec is None:
        try:
            check_policies(policies)
        except FileNotFoundError as exc:
            print(f"WARNING: {exc}\nWARNING: running {', '.join(FALLBACK_POLICIES)} instead of the default "
                  "pioformer-planner,idm", file=sys.stderr)
            policies = parse_policies(",".join(FALLBACK_POLICIES))
    else:
        check_policies(policies)
    return policies


def finish_run(out_dir: Path, gifs: bool, report: bool = True) -> None:
    summary = write_summary(out_dir)
    print(f"summary: {summary}")
    if report:
        from sim.evaluation.report import build_report

        html = build_report(out_dir, gifs=gifs)
        print(f"report: {html} (Markdown: {html.with_suffix('.md')})")


def main(args: argparse.Namespace) -> int:
    scenarios = [s.name for s in parse_scenarios(args.scenario)]
    check_seeds(scenarios, args.seed, args.episodes, args.allow_dataset_seeds)
    policies = resolve_policies(args.policy)
    tasks = make_tasks(scenarios, [p.name for p in policies], args.episodes, args.seed, args.max_steps,
                       read_planner_overrides(args.planner_config))
    out_dir = Path(args.out)
    ran, skipped = run_grid(tasks, out_dir, workers=args.workers, backend=args.backend)
    print(f"{ran} episodes run, {skipped} already done in {out_dir}")
    finish_run(out_dir, gifs=args.gif, report=not args.no_report)
    return 0
