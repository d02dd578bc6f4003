"""plan() of two planner variants on recorded inputs, in turns: what a change to the planner costs or saves.

    python -m planner.bench_ab INPUTS.npz [--mode robust|contingency] [--set FIELD=VALUE]
                               [--baseline FIELD=VALUE] [--limit N] [--json OUT]

INPUTS is a recording of plan() calls from closed-loop episodes (planner/bench_inputs.py). Two
planners of the recording's configuration in one mode, the candidate (with the `--set` fields) and
the baseline (with the `--baseline` fields; SECTION.FIELD sets a nested one, e.g.
solver.backend=compiled), replay every recorded call in order, each reset at
every recorded episode's start and warm-started from its own plans as in the closed loop; the two
take turns on every call (which goes first alternates), so the machine's load weighs on both alike,
after an untimed pass that builds every problem either needs. The JSON: per variant the median, p95
and mean plan() time [ms] and a SHA-256 of its plans' controls, the ratio of the medians, and how
far the two variants' plans lie apart (the largest control difference per call: 0 everywhere where
the change keeps every plan bitwise).
"""
from __future__ import annotations

import argparse
import ast
import hashlib
import os
import sys
import time
from dataclasses import fields, is_dataclass, replace

import numpy as np

from .bench_inputs import InputRecording
from .bench_replay import emit_json
from .config import MODE_ROBUST, PLANNER_MODES, PlannerConfig
from .planner import Planner

CANDIDATE, BASELINE = "candidate", "baseline"


def replay(planners: dict[str, Planner], recording: InputRecording, limit: int | None = None
           ) -> tuple[dict[str, list[float]], dict[str, list[np.ndarray]]]:
    """({name: plan() seconds per call}, {name: controls [T, 2] per call}) of the planners on the
    recording's calls (the first `limit`), taking turns on every call."""
    calls = recording.calls if limit is None else recording.calls[:limit]
    times = {name: [] for name in planners}
    controls = {name: [] for name in planners}
    episode = None
    for i, call in enumerate(calls):
        if call.episode != episode:
            for planner in planners.values():
                planner.reset()
            episode = call.episode
        for name in (list(planners) if i % 2 == 0 else list(planners)[::-1]):
            t0 = time.perf_counter()
            plan = planners[name].plan(call.inp, warm_start_key=call.key)
            times[name].append(time.perf_counter() - t0)
            controls[name].append(plan.controls)
    return times, controls


def summary(times: list[float], controls: list[np.ndarray]) -> dict:
    """Median / p95 / mean plan() time [ms] and the SHA-256 of the plans' controls."""
    ms = np.array(times) * 1e3
    digest = hashlib.sha256()
    for c in controls:
        digest.update(np.ascontiguousarray(c, dtype=np.float64).tobytes())
    return {"plans": len(ms), "median_ms": round(float(np.median(ms)), 3),
            "p95_ms": round(float(np.percentile(ms, 95)), 3), "mean_ms": round(float(ms.mean()), 3),
            "controls_sha256": digest.hexdigest()}


def plan_differences(a: list[np.ndarray], b: list[np.ndarray]) -> dict:
    """How far two variants' plans lie apart: the largest |control difference| of each call."""
    d = np.array([float(np.max(np.abs(x - y))) for x, y in zip(a, b)])
    return {"max_control_difference_median": float(np.median(d)), "max_control_difference_p95":
            float(np.percentile(d, 95)), "max_control_difference_max": float(d.max()),
            "fraction_bitwise_same": round(float(np.mean(d == 0.0)), 4),
            "fraction_within_1e-6": round(float(np.mean(d <= 1e-6)), 4)}


def parse_overrides(items: list[str]) -> dict:
    """{field: value} of FIELD=VALUE items naming PlannerConfig fields, a nested one as
    SECTION.FIELD (solver.backend=compiled) given as {section: {field: value}} (VALUE a Python
    literal, or a bare word taken as a string)."""
    sections = {f.name: f for f in fields(PlannerConfig)}
    out: dict = {}
    for item in items:
        name, sep, text = item.partition("=")
        section, _, inner = name.partition(".")
        default = getattr(PlannerConfig(), section, None) if section in sections else None
        if not sep or section not in sections or (inner and not (is_dataclass(default) and inner in {
                f.name for f in fields(default)})):
            raise ValueError(f"{item!r}: expected FIELD=VALUE with FIELD a PlannerConfig field or SECTION.FIELD "
                             "of a nested one, e.g. safety_rows=casadi or solver.backend=compiled")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        if inner:
            out.setdefault(section, {})[inner] = value
        else:
            out[name] = value
    return out


def with_overrides(config: PlannerConfig, overrides: dict) -> PlannerConfig:
    """`config` with parse_overrides' fields, the nested ones replaced inside their section."""
    return replace(config, **{name: replace(getattr(config, name), **value) if isinstance(value, dict) else value
                              for name, value in overrides.items()})


def ab_benchmark(recording: InputRecording, mode: str, candidate: dict, baseline: dict,
                 limit: int | None = None) -> dict:
    """The benchmark's JSON: the recording's configuration in `mode` with the `candidate` fields
    against the same with the `baseline` fields."""
    config = replace(recording.planner_config(), mode=mode)
    planners = {CANDIDATE: Planner(with_overrides(config, candidate)), BASELINE: Planner(with_overrides(config, baseline))}
    t0 = time.perf_counter()
    replay(planners, recording, limit)  # builds every problem and tree either needs
    setup_s = time.perf_counter() - t0
    load_before = os.getloadavg()[0]
    times, controls = replay(planners, recording, limit)
    out = {"benchmark": "planner-ab", "mode": mode, "calls": len(times[CANDIDATE]), "candidate_fields": candidate,
           "baseline_fields": baseline, "setup_s": round(setup_s, 1),
           **{name: summary(times[name], controls[name]) for name in planners}}
    out["candidate_over_baseline_median"] = round(out[CANDIDATE]["median_ms"] / out[BASELINE]["median_ms"], 4)
    out["plans"] = plan_differences(controls[CANDIDATE], controls[BASELINE])
    out["load_average_1min_before_after"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    out["cpus"] = os.cpu_count()
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", help="the recording of plan() inputs (.npz, planner/bench_inputs.py)")
    parser.add_argument("--mode", choices=PLANNER_MODES, default=MODE_ROBUST, help="planner mode (default robust)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a PlannerConfig field of the candidate, SECTION.FIELD for a nested one (repeatable)")
    parser.add_argument("--baseline", action="append", default=[], metavar="FIELD=VALUE",
                        help="a PlannerConfig field of the baseline (repeatable), e.g. safety_rows=casadi")
    parser.add_argument("--limit", type=int, default=None, help="replay only the first N recorded calls")
    parser.add_argument("--json", metavar="OUT", help="also write the result JSON to this file (atomically)")


def main(args: argparse.Namespace) -> int:
    if args.limit is not None and args.limit < 1:
        raise ValueError(f"--limit={args.limit} must be at least 1")
    emit_json(ab_benchmark(InputRecording.load(args.inputs), args.mode, parse_overrides(args.set),
                           parse_overrides(args.baseline), args.limit), args.json)
    return 0


if __name__ == "__main__":  # pragma: no cover
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
