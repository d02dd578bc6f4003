"""plan() times on recorded closed-loop inputs: robust against contingency, and the tree solves against sqpmethod.

    python -m planner.bench_replay INPUTS.npz [--json OUT] [--no-sqp] [--limit N]

INPUTS is a recording of plan() calls from closed-loop episodes (planner/bench_inputs.py; `pioformer
bench planner-recorded --record-from SCENES` records one). Two planners of the recording's
configuration, one in the robust mode and one in the contingency mode, replay every recorded call
in order, each reset at every recorded episode's start and warm-started from its own previous
plans as in the closed loop; the two take turns on every call (which goes first alternates), so the
machine's load weighs on both alike. Every tree the contingency plan() solves is then solved again
from the same start on the same problem by the project's solver and by CasADi's sqpmethod
(Gauss-Newton Hessian, qrqp; planner/solver.py's SqpReference), again in turns. One untimed pass
over the calls first builds every problem size and tree they need, so no timed call includes a
build. The JSON: per variant the median, p95 and mean in ms, the ratios, the targets, and a SHA-256
of each mode's plan controls (the same recording and code give the same digests: a speed change
that keeps them keeps every plan bitwise).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import replace

import numpy as np

from atomic_io import write_text_atomic

from .bench_inputs import InputRecording, RecordedCall
from .config import MODE_CONTINGENCY, MODE_ROBUST, PlannerConfig
from .planner import Planner

#: The targets: contingency plan() median <= 25 ms and its tree solves <= 0.5x sqpmethod's; robust
#: plan() median <= 12 ms and p95 <= 40 ms.
TARGET_CONTINGENCY_MEDIAN_MS = 25.0
TARGET_TREE_OVER_SQP = 0.5
TARGET_ROBUST_MEDIAN_MS = 12.0
TARGET_ROBUST_P95_MS = 40.0
#: A mode's statistics are reported from this many plans up; fewer are reported as counts only.
MIN_PLANS_FOR_STATISTICS = 1
MODES = (MODE_ROBUST, MODE_CONTINGENCY)
#: A load average above this fraction of the cores marks the run as loaded (its `machine_load`).
LOADED_FRACTION = 0.5


def planners(config: PlannerConfig) -> dict[str, Planner]:
    """{mode: Planner of `config` in that mode} (the other problem sizes and the trees are built on
    first use: the untimed pass builds those the calls need)."""
    out = {mode: Planner(replace(config, mode=mode)) for mode in MODES}
    out[MODE_CONTINGENCY].contingency_planner().solve_log = []
    return out


def _replay_one(planner: Planner, call: RecordedCall) -> tuple[float, object]:
    t0 = time.perf_counter()
    plan = planner.plan(call.inp, warm_start_key=call.key)
    return time.perf_counter() - t0, plan


class _Replay:
    """One pass over the recorded calls (`run`), timing both modes and the tree solves."""

    def __init__(self, by_mode: dict[str, Planner], sqp: bool) -> None:
        self.by_mode, self.sqp = by_mode, sqp
        self.log = by_mode[MODE_CONTINGENCY].contingency_planner().solve_log
        self._sqp: dict[tuple[int, int], object] = {}  # (slots, branches) -> SqpReference

    def sqp_of(self, solve):
        from .solver import SqpReference

        key = (solve.tree.layout.branch.neighbours, solve.tree.layout.branches)
        if key not in self._sqp:
            self._sqp[key] = SqpReference(solve.tree.functions, solve.lower, solve.upper)
        return self._sqp[key]

    def run(self, calls: list[RecordedCall], timed: bool) -> dict[str, list]:
        rows: dict[str, list] = {"robust": [], "contingency": [], "tree": [], "tree_solved": [], "ours_tree": [],
                                 "sqp_tree": [],
                                 "robust_controls": [], "contingency_controls": []}
        episode = None
        for i, call in enumerate(calls):
            if call.episode != episode:
                episode = call.episode
                for planner in self.by_mode.values():
                    planner.reset()
            del self.log[:]
            order = MODES if i % 2 == 0 else MODES[::-1]
            for mode in order:
                seconds, plan = _replay_one(self.by_mode[mode], call)
                rows[mode].append(seconds)
                rows[f"{mode}_controls"].append(plan.controls)
                if mode == MODE_CONTINGENCY:
                    rows["tree"].append(plan.contingency is not None)
                    rows["tree_solved"].append(len(self.log) > 0)
            if self.sqp:
                for solve in list(self.log):
                    self._solve_both(solve, rows, first_ours=(i % 2 == 0), timed=timed)
        return rows

    def _solve_both(self, solve, rows: dict[str, list], first_ours: bool, timed: bool) -> None:
        sqp = self.sqp_of(solve)
        runs = {}
        for who in (("ours", "sqp") if first_ours else ("sqp", "ours")):
            solver = solve.solver if who == "ours" else sqp
            result = solver.solve(solve.u0, solve.params, solve.lower, solve.upper)
            runs[who] = result
        if timed:
            rows["ours_tree"].append({"time_s": runs["ours"].solve_time_s, "iterations": runs["ours"].iterations,
                                      "cost": runs["ours"].cost})
            rows["sqp_tree"].append({"time_s": runs["sqp"].solve_time_s, "iterations": runs["sqp"].iterations,
                                     "cost": solve.solver.cost(runs["sqp"].controls, solve.params),
                                     "status": runs["sqp"].status})


def _ms(values) -> dict:
    v = 1e3 * np.asarray(values, dtype=float)
    if v.size < MIN_PLANS_FOR_STATISTICS:
        return {"plans": int(v.size)}
    return {"plans": int(v.size), "median_ms": round(float(np.median(v)), 3),
            "p95_ms": round(float(np.percentile(v, 95)), 3), "mean_ms": round(float(v.mean()), 3),
            "max_ms": round(float(v.max()), 3)}


def _digest(controls: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for c in controls:
        h.update(np.ascontiguousarray(c, dtype=np.float64).tobytes())
    return h.hexdigest()


def summarise(rows: dict[str, list]) -> dict:
    """The statistics, ratios and targets of one timed pass's rows."""
    tree, solved = np.asarray(rows["tree"], bool), np.asarray(rows["tree_solved"], bool)
    contingency = np.asarray(rows["contingency"])
    out = {"robust_plan": _ms(rows["robust"]), "contingency_plan": _ms(contingency),
           "contingency_plan_tree_solved": _ms(contingency[solved]),
           "contingency_plan_no_tree": _ms(contingency[~solved]),
           "plans_tree_solved_fraction": round(float(solved.mean()), 4) if solved.size else None,
           "plans_tree_driven_fraction": round(float(tree.mean()), 4) if tree.size else None,
           "controls_sha256": {"robust": _digest(rows["robust_controls"]),
                               "contingency": _digest(rows["contingency_controls"])}}
    ratios = {"contingency_over_robust_median": _ratio(out["contingency_plan"], out["robust_plan"])}
    targets = {
        "robust_median_le_12ms": _at_most(out["robust_plan"], "median_ms", TARGET_ROBUST_MEDIAN_MS),
        "robust_p95_le_40ms": _at_most(out["robust_plan"], "p95_ms", TARGET_ROBUST_P95_MS),
        "contingency_median_le_25ms": _at_most(out["contingency_plan"], "median_ms", TARGET_CONTINGENCY_MEDIAN_MS),
    }
    if rows["ours_tree"]:
        ours = [r["time_s"] for r in rows["ours_tree"]]
        sqp = [r["time_s"] for r in rows["sqp_tree"]]
        out["tree_solve_ours"] = _ms(ours) | {"iterations_median": float(np.median(
            [r["iterations"] for r in rows["ours_tree"]]))}
        out["tree_solve_sqp"] = _ms(sqp) | {"iterations_median": float(np.median(
            [r["iterations"] for r in rows["sqp_tree"]]))}
        gap = np.array([(o["cost"] - s["cost"]) / max(abs(s["cost"]), 1e-12)
                        for o, s in zip(rows["ours_tree"], rows["sqp_tree"])])
        out["tree_cost_gap_to_sqp"] = {"median": float(np.median(gap)), "max": float(np.max(gap)),
                                       "fraction_within_1e-3": float(np.mean(gap <= 1e-3))}
        ratios["tree_solve_ours_over_sqp_median"] = _ratio(out["tree_solve_ours"], out["tree_solve_sqp"])
        ratios["tree_solve_ours_over_sqp_per_solve_median"] = round(float(np.median(np.array(ours) / np.array(sqp))),
                                                                    4)
        targets["tree_solve_le_half_sqp"] = ratios["tree_solve_ours_over_sqp_median"] <= TARGET_TREE_OVER_SQP
    out["ratios"], out["targets"] = ratios, targets
    return out


def _ratio(a: dict, b: dict) -> float | None:
    if "median_ms" not in a or "median_ms" not in b or b["median_ms"] <= 0:
        return None
    return round(a["median_ms"] / b["median_ms"], 4)


def _at_most(stats: dict, key: str, bound: float) -> bool | None:
    return None if key not in stats else bool(stats[key] <= bound)


def replay_benchmark(recording: InputRecording, config: PlannerConfig | None = None, sqp: bool = True,
                     limit: int | None = None) -> dict:
    """The benchmark's JSON over the recording's calls (the first `limit` of them, or all), planned
    with `config` (the recording's own where None) in both modes."""
    config = recording.planner_config() if config is None else config
    calls = recording.calls if limit is None else recording.calls[:limit]
    if not calls:
        raise ValueError("the recording holds no plan() calls: record some episodes first")
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    replay = _Replay(planners(config), sqp)
    replay.run(calls, timed=False)  # builds whatever size, tree and sqpmethod the calls need
    setup_s = time.perf_counter() - t0
    rows = replay.run(calls, timed=True)
    import casadi

    load = [round(load_before[0], 2), round(os.getloadavg()[0], 2)]
    return {
        "benchmark": "planner-recorded", "recorded_policy": recording.policy, "calls": len(calls),
        "episodes": len({c.episode for c in calls}), "scenes": sorted({c.scene for c in calls}),
        "setup_s": round(setup_s, 1),
        **summarise(rows),
        "machine_load": machine_load(load, os.cpu_count() or 1),
        "environment": {"python": platform.python_version(), "casadi": casadi.__version__, "numpy": np.__version__,
                        "cpus": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                        "load_average_1min_before_after": load},
    }


def machine_load(load: list[float], cpus: int) -> str:
    """What the load averages [before, after] say of the timings on `cpus` cores."""
    if max(load) > LOADED_FRACTION * cpus:
        return (f"loaded: 1-min load average {load[0]} -> {load[1]} on {cpus} cores; absolute times are inflated "
                "and noisy, only ratios measured side by side in one run compare")
    return f"idle enough: 1-min load average {load[0]} -> {load[1]} on {cpus} cores"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", help="the recording of plan() inputs (.npz, planner/bench_inputs.py)")
    parser.add_argument("--json", metavar="OUT", help="also write the result JSON to this file (atomically)")
    parser.add_argument("--no-sqp", action="store_true", help="skip CasADi's sqpmethod on the tree problems")
    parser.add_argument("--limit", type=int, default=None, help="replay only the first N recorded calls")


def main(args: argparse.Namespace) -> int:
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit={args.limit} must be at least 1")
    emit_json(replay_benchmark(InputRecording.load(args.inputs), sqp=not args.no_sqp, limit=args.limit), args.json)
    return 0


def emit_json(result: dict, path: str | None) -> None:
    """Print the result JSON, and write it to `path` (atomically) where given."""
    text = json.dumps(result, indent=1)
    if path:
        write_text_atomic(path, text + "\n")
    print(text)


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
