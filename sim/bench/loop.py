"""Closed-loop step wall time split into simulator, scene extraction, prediction and planning.

`pioformer bench loop [--policy P] [--steps N] [--json OUT]` runs episodes of the chosen
policy on highway with about 30 vehicles and on the intersection (one process, torch on one
thread) until N policy steps are timed in each scene, and prints per part the median, mean
and 95th percentile in milliseconds, with the median agents per scene and the real-time
verdicts (median step <= 100 ms required, <= 50 ms targeted).
"""
from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np

from cli_values import int_at_least
from scenarios import get_scenario
from sim.bench.machine_record import emit, machine_fields
from sim.errors import ArgumentError

#: Vehicles on the benchmark motorway: a highway with about 30 vehicles.
HIGHWAY_VEHICLES = 30
#: Real-time budget at 10 Hz and our target [ms].
REQUIRED_MEDIAN_MS = 100.0
TARGET_MEDIAN_MS = 50.0
PARTS = ("sim", "extract", "predict", "plan", "step")
DEFAULT_STEPS = 100


def bench_scenes() -> dict[str, object]:
    highway = get_scenario("highway")
    return {
        f"highway-{HIGHWAY_VEHICLES}": replace(highway, name=f"highway-{HIGHWAY_VEHICLES}",
                                              traffic=replace(highway.traffic, vehicles_count=HIGHWAY_VEHICLES)),
        "intersection": get_scenario("intersection"),
    }


def _stats(values: list[float]) -> dict[str, float | None]:
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median_ms": None, "mean_ms": None, "p95_ms": None}
    return {"median_ms": float(np.median(v) * 1e3), "mean_ms": float(v.mean() * 1e3),
            "p95_ms": float(np.percentile(v, 95) * 1e3)}


def bench_scene(scenario, policy, steps: int, seed: int) -> dict:
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode

    times: dict[str, list[float]] = {p: [] for p in PARTS}
    agents: list[int] = []
    episodes = 0
    while len(times["step"]) < steps:
        # Only the steps still to time (an episode ending early leaves the rest to the next seed).
        remaining = steps - len(times["step"])
        log = run_episode(scenario, policy, seed + episodes, EpisodeConfig(max_steps=TAKEOVER_STEP + remaining))
        episodes += 1
        active = np.flatnonzero(np.isfinite(log["time_step"]))
        for p in PARTS:
            times[p].extend(log[f"time_{p}"][active].tolist())
        counts = np.bincount(log["pred_step"], minlength=log.num_steps)[active]
        agents.extend(counts.tolist())
        if episodes > 50:
            break
    out = {part: _stats(times[part][:steps]) for part in PARTS}
    return {"steps": min(steps, len(times["step"])), "episodes": episodes,
            "median_predicted_agents": float(np.median(agents)) if agents else None, "parts": out,
            "real_time": (out["step"]["median_ms"] or np.inf) <= REQUIRED_MEDIAN_MS,
            "twice_real_time": (out["step"]["median_ms"] or np.inf) <= TARGET_MEDIAN_MS}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", default="pioformer-planner", help="policy to time (default pioformer-planner)")
    parser.add_argument("--steps", type=int_at_least(1), default=DEFAULT_STEPS, help="policy steps timed per scene")
    parser.add_argument("--seed", type=int_at_least(0), default=1000, help="first episode seed (away from the reported seeds)")
    parser.add_argument("--json", default=None, help="also write the JSON to this file")
    parser.add_argument("--planner-config", default=None,
                        help="planner overrides: a JSON object of PlannerConfig fields, inline or in a file "
                             "(e.g. '{\"safety_rows\": \"casadi\"}' for the baseline of a planner change)")


def main(args: argparse.Namespace) -> int:
    from sim.loop.runner import build_policy_with_overrides, read_planner_overrides
    from sim.scene.process import fix_threads

    if args.steps < 1:
        raise ArgumentError(f"--steps must be >= 1, got {args.steps}")
    overrides = read_planner_overrides(args.planner_config)  # checked before minutes of builds
    fix_threads()
    load_before = os.getloadavg()[0]
    machine = machine_fields()  # the code as this process loaded it, before minutes of builds
    t0 = time.perf_counter()
    policy = build_policy_with_overrides(args.policy, overrides)
    planner = getattr(policy, "planner", None)
    if planner is not None:  # every problem size now, so no timed step includes a build
        planner.build_all_sizes()  # in contingency mode every tree problem too (minutes)
    build_s = time.perf_counter() - t0
    result = {
        "benchmark": "loop", "policy": policy.name, "planner_overrides": overrides, "steps_per_scene": args.steps,
        "setup_s": build_s, **machine,
        "required_median_ms": REQUIRED_MEDIAN_MS, "target_median_ms": TARGET_MEDIAN_MS, "scenes": {},
    }
    for name, scenario in bench_scenes().items():
        result["scenes"][name] = bench_scene(scenario, policy, args.steps, args.seed)
    emit(result, load_before, args.json)
    return 0
