"""plan() times of the contingency mode against the robust mode, side by side, on the benchmark's inputs.

    python -m planner.bench_modes --mix conflict --instances 20

Per instance of the mix (planner/bench.py's: the scripted conflicts, or random inputs) each mode
plans it cold (a new episode), then the next cycle warm from its own plan; the two modes take
turns on every instance, so the machine's load weighs on both alike. Every problem size the
instances need is built before the timed calls. The configuration is the planner's default with
the closed loop's probability threshold for conflicts (0.15).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np

from .bench import MIXES, _conflict_cases, _random_cases
from .config import MODE_CONTINGENCY, PlannerConfig, SolverSettings
from .planner import Planner

#: The closed loop's probability threshold of conflicts (sim's closed-loop configuration).
CLOSED_LOOP_MODE_THRESHOLD = 0.15
PHASES = ("cold", "warm")


def compare_modes(mix: str, instances: int, seed: int = 0) -> dict:
    """{"robust_cold": stats, "contingency_cold": ..., "trees_driven": ..., "fallbacks": ...} in ms."""
    base = PlannerConfig(solver=SolverSettings(backend="interpreted"),
                         conflicts=replace(PlannerConfig().conflicts,
                                           mode_probability_threshold=CLOSED_LOOP_MODE_THRESHOLD))
    planners = {"robust": Planner(base), "contingency": Planner(replace(base, mode=MODE_CONTINGENCY))}
    rng = np.random.default_rng(seed)
    cases = _conflict_cases(rng, instances) if mix == "conflict" else _random_cases(rng, instances)
    for _, inp, _ in cases:  # build every size the cases need
        for planner in planners.values():
            planner.reset()
            planner.plan(inp)
    times = {f"{mode}_{phase}": [] for mode in planners for phase in PHASES}
    trees, fallbacks = {phase: 0 for phase in PHASES}, []
    load = os.getloadavg()[0]
    for _, inp, next_input in cases:
        for mode, planner in planners.items():
            planner.reset()
            plans = {}
            for phase in PHASES:
                t0 = time.perf_counter()
                plans[phase] = planner.plan(inp if phase == "cold" else next_input(plans["cold"]))
                times[f"{mode}_{phase}"].append(time.perf_counter() - t0)
                if mode == MODE_CONTINGENCY:
                    trees[phase] += plans[phase].contingency is not None
                    fallbacks.append(plans[phase].fallback)
    out = {key: {"median_ms": round(1e3 * float(np.median(v)), 1), "p95_ms": round(1e3 * float(np.percentile(v, 95)), 1),
                 "plans": len(v)} for key, v in times.items()}
    out["contingency_trees_driven"] = trees
    out["contingency_fallbacks"] = sorted({str(f) for f in fallbacks})
    out["load_average_1min_before_after"] = [round(load, 2), round(os.getloadavg()[0], 2)]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mix", default="conflict", choices=MIXES)
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(json.dumps(compare_modes(args.mix, args.instances, args.seed), indent=1))


if __name__ == "__main__":
    main()
