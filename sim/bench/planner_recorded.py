"""Planner plan() times on inputs recorded from closed-loop episodes: robust vs contingency, tree solves vs sqpmethod.

    pioformer bench planner-recorded --record-from highway-30,intersection --inputs runs/bench/planner-inputs.npz
    pioformer bench planner-recorded --inputs runs/bench/planner-inputs.npz --json results/bench/planner-recorded.json

With --record-from, short episodes of each --policies policy (default pioformer-planner and
pioformer-contingency) run on each named scene (highway-30 and intersection are the loop
benchmark's, sim/bench/loop.py; any other name is a scenario of `pioformer scenarios`), and every
plan() call's input is recorded (PlannerPolicy.input_recording) and written to --inputs (.npz, no
pickle, planner/bench_inputs.py); then, or without --record-from on an existing --inputs file,
the recorded calls are replayed (planner/bench_replay.py): both planner modes in turns on every
call, warm-started as in the closed loop, and every contingency tree solve again by the project's
solver and by CasADi's sqpmethod. The JSON gives median and p95 per variant and the ratios.
"""
from __future__ import annotations

import argparse
import json
import os

from atomic_io import write_text_atomic
from cli_values import int_at_least
from sim.errors import ArgumentError

DEFAULT_POLICIES = ("pioformer-planner", "pioformer-contingency")
DEFAULT_SCENES = ("highway-30", "intersection")
#: Policy steps per recorded episode, and episodes per scene and policy (first seed --seed).
DEFAULT_STEPS = 60
DEFAULT_EPISODES = 1
DEFAULT_SEED = 1000


def _names(text: str, what: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ArgumentError(f"--{what} is empty; give comma-separated names")
    return names


def scene_of(name: str):
    """The scenario of a scene name: the loop benchmark's (highway-30, intersection) or a registered one."""
    from scenarios import ScenarioError, get_scenario
    from sim.bench.loop import bench_scenes

    scenes = bench_scenes()
    if name in scenes:
        return scenes[name]
    try:
        return get_scenario(name)
    except ScenarioError as exc:  # the registry's own message, with the bench's scenes added
        raise ArgumentError(f"--record-from: {exc}; or one of the loop bench's: {', '.join(scenes)}") from None


def record(scenes: tuple[str, ...], policies: tuple[str, ...], steps: int, episodes: int, seed: int, path: str):
    """Run the episodes and write their plan() inputs to `path`; the InputRecording."""
    from dataclasses import asdict, replace

    from planner.bench_inputs import InputRecording
    from planner.config import MODE_ROBUST
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode
    from sim.loop.policies.registry import build_policy
    from sim.scene.process import fix_threads

    fix_threads()
    scenarios = {name: scene_of(name) for name in scenes}  # unknown names fail before any episode
    recording = InputRecording(policy=",".join(policies))
    for name in policies:
        policy = build_policy(name)
        if not hasattr(policy, "input_recording"):
            raise ArgumentError(f"policy {name!r} does not plan with the CasADi planner; give planner-based policies "
                                f"(e.g. {', '.join(DEFAULT_POLICIES)})")
        if not recording.config:  # the first policy's configuration, robust (the replay sets each mode)
            recording.config = asdict(replace(policy.planner_config, mode=MODE_ROBUST))
        policy.input_recording = recording
        for scene, scenario in scenarios.items():
            for episode in range(episodes):
                run_episode(scenario, policy, seed + episode, EpisodeConfig(max_steps=TAKEOVER_STEP + steps))
    recording.save(path)
    return recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--inputs", required=True, metavar="FILE",
                        help="the recording of plan() inputs (.npz): written with --record-from, else read")
    parser.add_argument("--record-from", metavar="SCENES", default=None,
                        help=f"record first: comma-separated scenes (e.g. {','.join(DEFAULT_SCENES)}; highway-30 is "
                             "highway with 30 vehicles, others are `pioformer scenarios` names)")
    parser.add_argument("--policies", default=",".join(DEFAULT_POLICIES),
                        help=f"planner-based policies whose episodes are recorded (default {','.join(DEFAULT_POLICIES)})")
    parser.add_argument("--steps", type=int_at_least(1), default=DEFAULT_STEPS,
                        help=f"policy steps per recorded episode (default {DEFAULT_STEPS})")
    parser.add_argument("--episodes", type=int_at_least(1), default=DEFAULT_EPISODES,
                        help=f"episodes per scene and policy, seeds from --seed (default {DEFAULT_EPISODES})")
    parser.add_argument("--seed", type=int_at_least(0), default=DEFAULT_SEED,
                        help=f"first episode seed (default {DEFAULT_SEED}, away from the reported seeds)")
    parser.add_argument("--json", metavar="OUT", default=None, help="also write the result JSON to this file")
    parser.add_argument("--no-sqp", action="store_true", help="skip CasADi's sqpmethod on the tree problems")
    parser.add_argument("--limit", type=int_at_least(1), default=None, help="replay only the first N recorded calls")
    parser.add_argument("--record-only", action="store_true", help="record (with --record-from) and do not replay")


def main(args: argparse.Namespace) -> int:
    from planner.bench_inputs import InputRecording
    from planner.bench_replay import replay_benchmark

    if args.record_from is not None:
        recording = record(_names(args.record_from, "record-from"), _names(args.policies, "policies"), args.steps,
                           args.episodes, args.seed, args.inputs)
        print(f"recorded {len(recording.calls)} plan() calls of {recording.episodes} episodes to {args.inputs}")
        if args.record_only:
            return 0
    elif args.record_only:
        raise ArgumentError("--record-only needs --record-from SCENES")
    elif not os.path.isfile(args.inputs):
        raise ArgumentError(f"--inputs {args.inputs} does not exist; record it with --record-from SCENES")
    else:
        recording = InputRecording.load(args.inputs)
    result = replay_benchmark(recording, sqp=not args.no_sqp, limit=args.limit)
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        write_text_atomic(args.json, text + "\n")
    return 0
