"""Time `Policy.act` per step on the benchmark scenes (sim/bench/loop.py's highway-30 and intersection)
until the episode loop is wired to the policy seam (then `pioformer bench loop` replaces this).

    python -m tests.sim.loop.time_policies --policy pdm-closed,oracle-planner --steps 60 --seed 100000

Per scene: median / mean / p95 wall time of the whole act() call, the medians of its parts (extract,
predict, plan) and the process CPU time per act() in ms, over `steps` policy steps (fewer where the
ego crashed or left the road), one episode per scene. `--scenes highway-dense,...` adds scenarios.
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv: list[str] | None = None) -> None:
    import torch

    from scenarios import get_scenario
    from sim.bench.loop import bench_scenes
    from sim.loop.policies.registry import build_policy
    from tests.sim.loop.policy_driver import drive

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="pdm-closed")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=100000)
    parser.add_argument("--scenes", default="", help="extra scenario names (e.g. highway-dense) besides the bench scenes")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    for name in args.policy.split(","):
        policy = build_policy(name.strip())
        scenes = dict(bench_scenes()) | {n: get_scenario(n) for n in filter(None, args.scenes.split(","))}
        for scene, scenario in scenes.items():
            result = drive(scenario, args.seed, policy, args.steps)
            act = np.asarray(result.step_times) * 1e3
            row = {"policy": policy.name, "scene": scene, "steps": len(act),
                   "act_median_ms": round(float(np.median(act)), 1), "act_mean_ms": round(float(act.mean()), 1), "act_p95_ms": round(float(np.percentile(act, 95)), 1)}
            for part in ("extract", "predict", "plan"):
                row[f"{part}_median_ms"] = round(float(np.median([d.timings[part] for d in result.decisions])) * 1e3, 1)
            row["crashed"] = result.crashed
            row["cpu_per_step_ms"] = round(result.cpu_s / max(1, len(act)) * 1e3, 1)
            print(json.dumps(row))


if __name__ == "__main__":
    main()
