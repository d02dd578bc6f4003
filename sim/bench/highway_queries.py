"""Whole episodes with highway-env's own hot queries against the scene's exact cheaper ones.

`pioformer bench highway-queries [--scenes A,B] [--policy P] [--steps N] [--repeats R]` runs
the same episode (scene, policy, seed) alternately with highway-env's own closest-lane,
neighbour, ego-prediction and priority-rule queries and with the scene's cheaper versions
(`EpisodeConfig.pruned_queries`), R times each, interleaved in one process (one thread) after
an untimed run, and prints per scene the median episode wall time of each, their ratio, and
whether every logged array other than the timings is the same in all runs (the cheaper queries
must not change an episode).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from cli_values import int_at_least
from scenarios import get_scenario
from sim.bench.machine_record import emit, machine_fields
from sim.errors import ArgumentError

DEFAULT_SCENES = "roundabout,intersection-dense"
DEFAULT_POLICY = "oracle-planner"
DEFAULT_STEPS = 150
DEFAULT_REPEATS = 2
#: Away from the grids' seeds (100000 on) and from the loop bench's.
DEFAULT_SEED = 109000
#: Logged arrays that are wall-clock timings, which differ between any two runs.
TIMING_PREFIX = "time"


def episode_arrays(log) -> dict[str, np.ndarray]:
    """The log's arrays other than the timings."""
    return {k: v for k, v in log.arrays.items() if not k.startswith(TIMING_PREFIX)}


def same_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f") for k in a)


def bench_scene(scenario, policy, steps: int, repeats: int, seed: int) -> dict:
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode

    seconds: dict[str, list[float]] = {"highway_env": [], "pruned": []}
    warm_up = run_episode(scenario, policy, seed, EpisodeConfig(max_steps=TAKEOVER_STEP + steps))  # untimed
    reference, steps_logged = episode_arrays(warm_up), warm_up.num_steps
    same = True
    for _ in range(repeats):
        for mode in seconds:
            config = EpisodeConfig(max_steps=TAKEOVER_STEP + steps, pruned_queries=mode == "pruned")
            t0 = time.perf_counter()
            log = run_episode(scenario, policy, seed, config)
            seconds[mode].append(time.perf_counter() - t0)
            same = same and same_arrays(reference, episode_arrays(log))
    medians = {mode: float(np.median(v)) for mode, v in seconds.items()}
    return {"seed": seed, "steps_logged": steps_logged, "episode_s": seconds, "median_s": medians,
            "pruned_over_highway_env": medians["pruned"] / medians["highway_env"], "same_logs": same}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenes", default=DEFAULT_SCENES, help=f"comma-separated scenarios (default {DEFAULT_SCENES})")
    parser.add_argument("--policy", default=DEFAULT_POLICY, help=f"policy driving the ego (default {DEFAULT_POLICY})")
    parser.add_argument("--steps", type=int_at_least(1), default=DEFAULT_STEPS, help="policy steps an episode at most")
    parser.add_argument("--repeats", type=int_at_least(1), default=DEFAULT_REPEATS, help="runs of each mode per scene")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help="the episodes' seed")
    parser.add_argument("--json", default=None, help="also write the JSON to this file")


def main(args: argparse.Namespace) -> int:
    from sim.loop.policies.registry import build_policy
    from sim.scene.process import fix_threads

    names = [s.strip() for s in args.scenes.split(",") if s.strip()]
    if not names:
        raise ArgumentError(f"--scenes is empty ({args.scenes!r}); name scenarios, e.g. {DEFAULT_SCENES}")
    scenarios = {name: get_scenario(name) for name in names}
    fix_threads()
    load_before = os.getloadavg()[0]
    machine = machine_fields()  # the code as this process loaded it, before minutes of builds
    policy = build_policy(args.policy)
    planner = getattr(policy, "planner", None)
    if planner is not None:
        planner.build_all_sizes()  # no timed episode includes a problem build
    result = {"benchmark": "highway-queries", "policy": policy.name, "steps": args.steps, "repeats": args.repeats,
              **machine, "scenes": {}}
    for name, scenario in scenarios.items():
        result["scenes"][name] = bench_scene(scenario, policy, args.steps, args.repeats, args.seed)
    emit(result, load_before, args.json)
    return 0
