"""The first plan after the IDM warm-up, on a case the closed loop got wrong (tuning seed, no dataset uses it).

Intersection seed 90003: at takeover highway-env's IDM is accelerating at 3.2 m/s^2 (beyond the
planner's 2.0) towards a crossing car the planner yields to from its first step. Pricing the jump
from that control, and a yield asking for braking the jerk bound does not allow, made the plan
steer at full lock and swerve 1.7 m off its lane to lose arc length instead of braking
(pioformer-planner; cv-planner here, 1.9 m before the fix, so the case does not depend on
the shipped weights).
"""
import numpy as np
import pytest

from planner import Planner
from planner.reference import lane_reference
from scenarios import SCENARIOS
from sim.loop import episode
from sim.loop.policy import Observation
from sim.loop.policies.registry import build_policy
from sim.scene.env import SceneEnv

SEED = 90003
MAX_LATERAL = 0.3  #: [m] of the first plan from its reference line: braking, not swerving


def test_takeover_towards_a_crossing_car_brakes_in_lane(monkeypatch):
    plans = []
    plan = Planner.plan

    def keep(self, inp, warm_start_key="default"):
        out = plan(self, inp, warm_start_key)
        plans.append((inp, out))
        return out

    monkeypatch.setattr(Planner, "plan", keep)
    policy = build_policy("cv-planner")
    env = SceneEnv(SCENARIOS["intersection"], SEED)
    env.reset()
    env.make_ego_idm()
    route = env.ego_route()
    for _ in range(episode.TAKEOVER_STEP):
        env.step(None)
    applied = env.ego_applied_control()
    assert applied[0] > policy.planner_config.acceleration_range[1]  # the case: IDM beyond the planner's bound
    episode._take_over(env, policy, route)
    decision = policy.act(Observation(env=env, step=episode.TAKEOVER_STEP, previous_control=applied))
    inp, first = plans[0]
    assert any(c.decision == "yield" and c.first_step == 0 for c in first.conflicts)
    lateral = lane_reference(inp.reference_line, first.states[:, :2]).lateral
    assert np.abs(lateral).max() <= MAX_LATERAL, np.abs(lateral).max()
    assert abs(decision.control[1]) < 0.05  # no steering at full lock (pi / 4)
    assert first.controls[0, 0] == pytest.approx(min(applied[0], 2.0), abs=0.5)  # braking builds up from it


#: A highway seed whose warm-up ego is still in a MOBIL lane change at TAKEOVER_STEP (measured).
MID_LANE_CHANGE_SEED = 100004


def test_the_policy_takes_over_once_the_warm_up_ego_has_settled_in_its_lane():
    rule = episode.TakeoverRule()
    env = SceneEnv(SCENARIOS["highway"], MID_LANE_CHANGE_SEED)
    env.reset()
    env.make_ego_idm()
    settled = []
    for _ in range(episode.TAKEOVER_STEP + rule.max_delay_steps):
        env.step(None)
        settled.append(rule.settled(env))
    env.close()
    expected = episode.TAKEOVER_STEP + settled[episode.TAKEOVER_STEP - 1:].index(True)
    assert expected > episode.TAKEOVER_STEP  # the rule does delay this seed

    policy = build_policy("idm")
    log = episode.run_episode(SCENARIOS["highway"], policy, MID_LANE_CHANGE_SEED,
                              episode.EpisodeConfig(max_steps=expected + 3))
    assert log.meta["takeover_step"] == expected
    active = log["policy_active"]
    assert not active[:expected].any() and active[expected:].all()
    # Without the rule, the takeover is at TAKEOVER_STEP whatever the ego does.
    at_once = episode.EpisodeConfig(max_steps=episode.TAKEOVER_STEP + 3,
                                    takeover=episode.TakeoverRule(max_delay_steps=0))
    log = episode.run_episode(SCENARIOS["highway"], policy, MID_LANE_CHANGE_SEED, at_once)
    assert log.meta["takeover_step"] == episode.TAKEOVER_STEP
