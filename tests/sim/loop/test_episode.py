"""End-to-end closed-loop episodes on the real highway-env and the real CasADi planner (short)."""
import numpy as np
import pytest

from scenarios import DEFAULT_SCENARIOS, SCENARIOS
from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode
from sim.evaluation.metrics import episode_metrics
from sim.loop.policies.planner_based import FALLBACK_EXCEPTION, LaneChoice
from sim.loop.policies.registry import build_policy

#: Takeover after 20 states, then 8 planned steps: enough to exercise every part, fast.
SHORT = EpisodeConfig(max_steps=TAKEOVER_STEP + 8)


@pytest.fixture(scope="module")
def cv_runtime():
    return build_policy("cv-planner")  # builds the CasADi problem once (seconds)


@pytest.mark.parametrize("scenario", DEFAULT_SCENARIOS)
def test_short_cv_planner_episode(scenario, cv_runtime):
    log = run_episode(SCENARIOS[scenario], cv_runtime, seed=0, config=SHORT)
    assert log.meta["scenario"] == scenario and log.meta["policy"] == "cv-planner"
    steps = log.num_steps
    assert steps >= TAKEOVER_STEP + 2
    active = log["policy_active"]
    assert not active[:TAKEOVER_STEP].any() and active[TAKEOVER_STEP:].all()
    decided = np.flatnonzero(np.isfinite(log["ego_control"][:, 0]))
    assert decided.min() == TAKEOVER_STEP and len(decided) == steps - 1 - TAKEOVER_STEP
    assert np.isfinite(log["plan_states"][decided]).all()
    assert (log["plan_fallback"][decided] >= 0).all()
    assert set(np.unique(log["pred_step"])) == set(decided)  # every planned step logged its predictions
    assert (log["pred_vehicle"][log["pred_step"] == TAKEOVER_STEP] == log.ego).any()
    assert np.isfinite(log["time_plan"][decided]).all() and np.isfinite(log["time_sim"][decided]).all()
    ego = log["state"][:, log.ego]
    assert np.isfinite(ego).all() and log["present"][:, log.ego].all()
    m = episode_metrics(log)
    assert m["policy_steps"] == steps - TAKEOVER_STEP
    assert m["progress_m"] is not None and m["progress_m"] > 0
    assert all(not (isinstance(v, float) and np.isnan(v)) for v in m.values())


def test_same_seed_same_episode(cv_runtime):
    a = run_episode(SCENARIOS["highway"], cv_runtime, seed=3, config=SHORT)
    b = run_episode(SCENARIOS["highway"], cv_runtime, seed=3, config=SHORT)
    np.testing.assert_array_equal(a["state"], b["state"])
    np.testing.assert_array_equal(a["ego_control"], b["ego_control"])


def test_idm_policy_logs_its_own_controls():
    log = run_episode(SCENARIOS["merge"], build_policy("idm"), seed=0, config=SHORT)
    assert log["policy_active"][TAKEOVER_STEP:].all()
    assert (log["plan_fallback"] == -1).all() and log["pred_step"].size == 0
    assert np.isfinite(log["ego_control"][TAKEOVER_STEP:-1]).all()
    # The realised motion: highway-env's bicycle integrates once per 0.1 s step, so the logged
    # acceleration and yaw rate are the ego's speed and heading differences (float32 states), and
    # with no clamp reached, the acceleration its IDM applied.
    ego, realised = log["state"][:, log.ego].astype(np.float64), log["ego_realised"].astype(np.float64)
    assert np.isnan(realised[-1]).all() and np.isfinite(realised[:-1]).all()
    np.testing.assert_allclose(realised[:-1, 0], np.diff(ego[:, 3]) / 0.1, atol=1e-3)
    np.testing.assert_allclose(realised[:-1, 1], np.diff(np.unwrap(ego[:, 2])) / 0.1, atol=1e-3)
    moving = ego[TAKEOVER_STEP:-1, 3] > 1.0
    np.testing.assert_allclose(realised[TAKEOVER_STEP:-1, 0][moving],
                               log["ego_control"][TAKEOVER_STEP:-1, 0][moving], atol=1e-3)
    assert episode_metrics(log)["comfort_source"] == "realised_acceleration"


class _FailingPlanner:
    """The real planner, except that chosen calls raise (a solver crash mid-episode)."""

    def __init__(self, planner, fail_calls):
        self.planner, self.fail_calls, self.calls = planner, set(fail_calls), 0

    def reset(self, *a, **k):
        return self.planner.reset(*a, **k)

    def plan(self, inp, warm_start_key="default"):
        self.calls += 1
        if self.calls in self.fail_calls:
            raise RuntimeError("injected solver failure")
        return self.planner.plan(inp, warm_start_key=warm_start_key)


def test_solver_failure_continues_on_the_fallback_and_is_counted(cv_runtime):
    from sim.loop.policies.planner_based import PlannerPolicy

    failing = PlannerPolicy("cv-planner", "", cv_runtime.forecaster, cv_runtime.planner_config,
                            lane_choice=LaneChoice(enabled=False))
    failing.planner = _FailingPlanner(cv_runtime.planner, {3, 4})
    log = run_episode(SCENARIOS["highway"], failing, seed=1, config=EpisodeConfig(max_steps=TAKEOVER_STEP + 8))
    assert log.num_steps == TAKEOVER_STEP + 9  # the episode ran to its end
    errors = [e for e in log.meta["events"] if e["kind"] == "solver_error"]
    assert [e["step"] for e in errors] == [TAKEOVER_STEP + 2, TAKEOVER_STEP + 3]
    m = episode_metrics(log)
    assert m["solver_errors"] == 2
    assert m["planner_fallback_reasons"].get(FALLBACK_EXCEPTION) == 2 and m["planner_fallbacks"] >= 2
    assert np.isfinite(log["ego_control"][TAKEOVER_STEP:-1]).all()


class _FallbackPlanner(_FailingPlanner):
    """The real planner, its plan on the given calls relabelled as a fallback."""

    def plan(self, inp, warm_start_key="default"):
        from dataclasses import replace

        self.calls += 1
        plan = self.planner.plan(inp, warm_start_key=warm_start_key)
        if self.calls in self.fail_calls:
            plan = replace(plan, fallback="brake_in_lane", fallback_reason="injected: every start overlaps")
        return plan


def test_a_planner_fallback_is_logged_with_its_reason(cv_runtime):
    from sim.loop.policies.planner_based import PlannerPolicy

    policy = PlannerPolicy("cv-planner", "", cv_runtime.forecaster, cv_runtime.planner_config,
                           lane_choice=LaneChoice(enabled=False))
    policy.planner = _FallbackPlanner(cv_runtime.planner, {2})
    log = run_episode(SCENARIOS["highway"], policy, seed=1, config=EpisodeConfig(max_steps=TAKEOVER_STEP + 4))
    events = [e for e in log.meta["events"] if e["kind"] == "planner_fallback"]
    assert [(e["fallback"], e["reason"]) for e in events] == [("brake_in_lane", "injected: every start overlaps")]
    assert events[0]["step"] == log.meta["takeover_step"] + 1
