"""plan() times of the contingency mode against the robust mode, side by side, on the benchmark's inputs.

    python -m planner.bench_modes --mix conflict --instances 20
    python -m planner.bench_modes --mix two-futures --instances 20

Per instance of the mix (planner/bench.py's: the scripted conflicts, or random inputs; or
"two-futures": the scripted conflicts with half of each neighbour's modes its scripted future and
half the constant-velocity future from its first predicted step, so that a neighbour whose two
futures ask different things of the ego is branched on) each mode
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
from .planning_input import PlanningInput

#: The closed loop's probability threshold of conflicts (sim's closed-loop configuration).
CLOSED_LOOP_MODE_THRESHOLD = 0.15
PHASES = ("cold", "warm")


#: The mix of the scripted conflicts with two futures per neighbour (module docstring).
TWO_FUTURES = "two-futures"


def two_futures(inp: PlanningInput) -> PlanningInput:
    """inp with modes [K/2, K) of each neighbour [M, K, T, 2] replaced by the constant-velocity
    future of its first predicted step (the mode-0 one), probabilities unchanged (uniform)."""
    traj = np.array(inp.neighbour_traj)
    K, T = traj.shape[1], traj.shape[2]
    first = traj[:, 0, 0]  # [M, 2]
    velocity_step = traj[:, 0, 1] - first  # [M, 2] per step
    cv = first[:, None] + np.arange(T)[None, :, None] * velocity_step[:, None]  # [M, T, 2]
    traj[:, K // 2:] = cv[:, None]
    return replace(inp, neighbour_traj=traj)


def _cases(mix: str, rng: np.random.Generator, instances: int) -> list:
    if mix == "random":
        return _random_cases(rng, instances)
    cases = _conflict_cases(rng, instances)
    if mix == TWO_FUTURES:
        cases = [(curved, two_futures(inp), lambda plan, nxt=nxt: two_futures(nxt(plan))) for curved, inp, nxt in cases]
    return cases


def compare_modes(mix: str, instances: int, seed: int = 0) -> dict:
    """{"robust_cold": stats, "contingency_cold": ..., "trees_driven": ..., "fallbacks": ...} in ms."""
    base = PlannerConfig(solver=SolverSettings(backend="interpreted"),
                         conflicts=replace(PlannerConfig().conflicts,
                                           mode_probability_threshold=CLOSED_LOOP_MODE_THRESHOLD))
    planners = {"robust": Planner(base), "contingency": Planner(replace(base, mode=MODE_CONTINGENCY))}
    rng = np.random.default_rng(seed)
    cases = _cases(mix, rng, instances)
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
    parser.add_argument("--mix", default="conflict", choices=MIXES + (TWO_FUTURES,))
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(json.dumps(compare_modes(args.mix, args.instances, args.seed), indent=1))


if __name__ == "__main__":
    main()
