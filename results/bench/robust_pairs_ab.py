"""The robust mode's plan() on recorded inputs (planner/bench_inputs.py), solved on the
neighbour-mode pairs that matter (the planner as it is) against the same planner solving on its
neighbour slots (every slot's every mode, `ProblemInstance.paired` left None), in one process:
the two take turns on every call (which goes first alternates), each reset at every recorded
episode's start and warm-started from its own plans, after an untimed pass that builds every
problem. Prints one JSON object: per variant the SHA-256 of all plans' controls and the median /
p95 / mean plan() time [ms], the ratio of the medians, the 1-min load before and after.

    OMP_NUM_THREADS=1 python3 results/bench/robust_pairs_ab.py runs/bench/planner-inputs.npz
"""
import hashlib
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np

from planner.bench_inputs import InputRecording
from planner.config import MODE_ROBUST
from planner.planner import Planner


class SlotPlanner(Planner):
    """The planner with every cost and solve on its neighbour slots."""

    def _paired_of(self, inst):
        return None


def replay(planners: dict, recording: InputRecording, timed: bool) -> dict:
    digests = {name: hashlib.sha256() for name in planners}
    times = {name: [] for name in planners}
    episode = None
    for i, call in enumerate(recording.calls):
        if call.episode != episode:
            for planner in planners.values():
                planner.reset()
            episode = call.episode
        order = list(planners) if i % 2 == 0 else list(planners)[::-1]
        for name in order:
            t0 = time.perf_counter()
            plan = planners[name].plan(call.inp, warm_start_key=call.key)
            times[name].append(time.perf_counter() - t0)
            digests[name].update(np.ascontiguousarray(plan.controls, dtype=np.float64).tobytes())
    return {name: {"digest": digests[name].hexdigest(), **_ms(times[name])} for name in planners} if timed else {}


def _ms(seconds: list) -> dict:
    ms = np.array(seconds) * 1e3
    return {"plans": len(ms), "median_ms": round(float(np.median(ms)), 3),
            "p95_ms": round(float(np.percentile(ms, 95)), 3), "mean_ms": round(float(ms.mean()), 3)}


def main() -> None:
    recording = InputRecording.load(sys.argv[1])
    config = replace(recording.planner_config(), mode=MODE_ROBUST)
    planners = {"pairs": Planner(config), "slots": SlotPlanner(config)}
    replay(planners, recording, timed=False)
    load_before = os.getloadavg()[0]
    out = replay(planners, recording, timed=True)
    out["pairs_over_slots_median"] = round(out["pairs"]["median_ms"] / out["slots"]["median_ms"], 4)
    out["same_plans"] = out["pairs"]["digest"] == out["slots"]["digest"]
    out["load_average_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
