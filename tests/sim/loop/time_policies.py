"""Time `Policy.act` per step on the benchmark scenes (sim/bench/loop.py's highway-30 and intersection)
until the episode loop is wired to the policy seam (then `pioformer bench loop` replaces this).

    python -m tests.sim.loop.time_policies --policy pdm-closed,oracle-planner --steps 60 --seed 100000

Per scene: median / p95 of the whole act() call and of its parts (extract, predict, plan) in ms,
over `steps` policy steps (fewer where the ego crashed or left the road), one episode per scene.
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv: list[str] | None = None) -> None:
    import torch

    from sim.bench.loop import bench_scenes
    from sim.loop.registry import build_policy
    from tests.sim.loop.policy_driver import drive

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="pdm-closed")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=100000)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    for name in args.policy.split(","):
        policy = build_policy(name.strip())
        for scene, scenario in bench_scenes().items():
            result = drive(scenario, args.seed, policy, args.steps)
            act = np.asarray(result.step_times) * 1e3
            row = {"policy": policy.name, "scene": scene, "steps": len(act),
                   "act_median_ms": round(float(np.median(act)), 1), "act_p95_ms": round(float(np.percentile(act, 95)), 1)}
            for part in ("extract", "predict", "plan"):
                row[f"{part}_median_ms"] = round(float(np.median([d.timings[part] for d in result.decisions])) * 1e3, 1)
            row["crashed"] = result.crashed
            print(json.dumps(row))


if __name__ == "__main__":
    main()
