"""A minimal closed loop around a `Policy` for the policy tests: what run_episode does, less the log.

reset -> the ego on highway-env's IDM for the 2 s of history -> from the takeover step the
policy's decisions (controls through the continuous action, or highway-env's IDM ego when the
policy does not drive it) until `steps` policy steps ran or the ego crashed / left the road.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.loop.policy import Decision, Observation, Policy, context_from_env
from sim.scene.env import SceneEnv
from sim.scene.route import EgoRoute

TAKEOVER_STEP = 19


def start(scenario, seed: int, policy: Policy) -> SceneEnv:
    """A SceneEnv at the takeover step with `policy` reset on it."""
    env = SceneEnv(scenario, seed)
    env.reset()
    env.make_ego_idm()
    route = EgoRoute(env.road.network, env.ego.lane_index, scenario.route.destination)
    for _ in range(TAKEOVER_STEP):
        env.step(None)
    env.warm_up_control = env.ego_applied_control()  # what highway-env's IDM ego applied last
    if policy.drives_ego:
        env.make_ego_controlled()
    policy.reset(context_from_env(env, route))
    return env


@dataclass
class Drive:
    env: SceneEnv
    decisions: list[Decision] = field(default_factory=list)
    step_times: list[float] = field(default_factory=list)  #: wall seconds per act() call
    cpu_s: float = 0.0  #: process CPU seconds in act() calls, all steps together
    crashed: bool = False


def drive(scenario, seed: int, policy: Policy, steps: int) -> Drive:
    import time

    env = start(scenario, seed, policy)
    out = Drive(env)
    bounds = env.control_bounds()
    previous = env.warm_up_control
    for _ in range(steps):
        obs = Observation(env=env, step=env.step_index, previous_control=previous)
        t0, c0 = time.perf_counter(), time.process_time()
        decision = policy.act(obs)
        out.step_times.append(time.perf_counter() - t0)
        out.cpu_s += time.process_time() - c0
        out.decisions.append(decision)
        if decision.control is None:
            env.step(None)
            previous = env.ego_applied_control()
        else:
            action = bounds.to_normalised(*map(float, decision.control))
            previous = np.array(bounds.to_physical(action))
            env.step(action)
        if env.ego.crashed or not env.ego.on_road:
            out.crashed = bool(env.ego.crashed)
            break
    return out
