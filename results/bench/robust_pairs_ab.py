"""The robust mode's plan() on recorded inputs (planner/bench_inputs.py), solved on the
neighbour-mode pairs that matter (the planner as it is) against the same planner solving on its
neighbour slots (every slot's every mode, `ProblemInstance.paired` left None), in one process:
the two take turns on every call (which goes first alternates), each reset at every recorded
episode's start and warm-started from its own plans, after an untimed pass that builds every
problem. Prints one JSON object: per variant the SHA-256 of all plans' controls and the median /
p95 / mean plan() time [ms], the ratio of the medians, the 1-min load before and after.

    OMP_NUM_THREADS=1 python3 results/bench/robust_pairs_ab.py runs/bench/planner-inputs.npz
"""
import json
import os
import sys
from dataclasses import replace

from planner.bench_ab import replay, summary
from planner.bench_inputs import InputRecording
from planner.config import MODE_ROBUST
from planner.planner import Planner


class SlotPlanner(Planner):
    """The planner with every cost and solve on its neighbour slots."""

    def _paired_of(self, inst):
        return None


def main() -> None:
    recording = InputRecording.load(sys.argv[1])
    config = replace(recording.planner_config(), mode=MODE_ROBUST)
    planners = {"pairs": Planner(config), "slots": SlotPlanner(config)}
    replay(planners, recording)
    load_before = os.getloadavg()[0]
    times, controls = replay(planners, recording)
    out = {name: summary(times[name], controls[name]) for name in planners}
    out["pairs_over_slots_median"] = round(out["pairs"]["median_ms"] / out["slots"]["median_ms"], 4)
    out["same_plans"] = out["pairs"]["controls_sha256"] == out["slots"]["controls_sha256"]
    out["load_average_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
