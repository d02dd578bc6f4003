"""Every plan the planner returns, fallbacks included, has controls inside the bounds
of its mode and is the rollout of those controls through the planner's bicycle; bad input raises the
planner's own error (a ValueError) naming the field."""
from dataclasses import replace

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from planner.dynamics import rollout
from planner.errors import PlannerInputError
from planner.fallbacks import FALLBACK_EMERGENCY
from planner.random_inputs import Lane, random_input

T, K = 30, 6
#: Random inputs (every third with its degenerate variants) in the slow suite; the default suite
#: runs the first FAST_RANDOM_CASES of them.
RANDOM_CASES = 24
FAST_RANDOM_CASES = 9


@pytest.fixture(scope="module")
def small_planner():
    return Planner(PlannerConfig(max_neighbours=3))


def _assert_in_mode_bounds(planner, inp, plan):
    cfg = planner.config
    lo = cfg.emergency_deceleration if plan.fallback == FALLBACK_EMERGENCY else cfg.acceleration_range[0]
    a, delta = plan.controls[:, 0], plan.controls[:, 1]
    assert np.all(np.isfinite(plan.controls)), plan.fallback
    assert np.all(a >= lo - 1e-12) and np.all(a <= cfg.acceleration_range[1] + 1e-12), (plan.fallback, a.min(), a.max())
    assert np.all(delta >= cfg.steering_range[0] - 1e-12) and np.all(delta <= cfg.steering_range[1] + 1e-12)
    np.testing.assert_allclose(plan.states, rollout(np.asarray(inp.ego_state, float), plan.controls, cfg.step_s,
                                                    cfg.wheelbase), atol=1e-9)
    if plan.success:
        assert plan.safety_check_passed and plan.fallback is None


def _degenerate(rng, base):
    """Inputs that are valid but extreme: negative or huge speeds, neighbours on the ego, NaN modes."""
    state = np.asarray(base.ego_state, float)
    traj = np.asarray(base.neighbour_traj, float).copy()
    on_ego = np.tile(state[:2], (1, K, T, 1))
    cases = {
        "reversing_slowly": replace(base, ego_state=state * [1, 1, 1, 0] + [0, 0, 0, -0.5]),
        "reversing_fast": replace(base, ego_state=state * [1, 1, 1, 0] + [0, 0, 0, -20.0]),
        "standing": replace(base, ego_state=state * [1, 1, 1, 0]),
        "very_fast": replace(base, ego_state=state * [1, 1, 1, 0] + [0, 0, 0, 45.0]),
        "neighbour_on_ego": replace(base, neighbour_traj=np.concatenate([traj[:-1], on_ego]),),
        "nan_modes": replace(base, neighbour_traj=np.where(rng.random(traj.shape[:2])[..., None, None] < 0.5,
                                                           np.nan, traj)),
        "no_neighbours": replace(base, neighbour_traj=np.zeros((0, K, T, 2)), neighbour_probs=np.zeros((0, K)),
                                 neighbour_size=np.zeros((0, 2))),
        "previous_control_out_of_range": replace(base, previous_control=np.array([-30.0, 2.0])),
        "initial_traj_far_away": replace(base, initial_traj=np.full((T, 2), 1e4)),
    }
    return cases


@pytest.mark.parametrize("cases", [FAST_RANDOM_CASES, pytest.param(RANDOM_CASES, marks=pytest.mark.slow)])
def test_random_and_degenerate_inputs_give_plans_inside_their_bounds(small_planner, cases):
    rng = np.random.default_rng(2024)
    seen_emergency = False
    for n in range(cases):
        base = random_input(rng, curved=n % 2 == 1, neighbours=4)
        inputs = {"random": base}
        if n % 3 == 0:
            inputs.update(_degenerate(rng, base))
        for name, inp in inputs.items():
            small_planner.reset()
            plan = small_planner.plan(inp)
            _assert_in_mode_bounds(small_planner, inp, plan)
            assert plan.states[:, 3].min() >= min(small_planner.config.min_plan_speed, inp.ego_state[3]) - 1e-9, name
            seen_emergency |= plan.fallback == FALLBACK_EMERGENCY
            # the next cycle, warm, from the plan's first state
            nxt = replace(inp, ego_state=plan.states[0], previous_control=plan.controls[0])
            _assert_in_mode_bounds(small_planner, nxt, small_planner.plan(nxt))
    assert seen_emergency  # the random mix has unavoidable overlaps: the emergency stop was exercised


def test_negative_speed_fallbacks_stay_in_bounds(small_planner):
    """From a negative speed (-0.5 m/s would ask the inverse-kinematics fallback for -v/dt = 5 m/s^2
    against a bound of 2) every fallback recovers towards rest inside the bounds."""
    lane = Lane(None)
    for v0 in (-0.5, -3.0, -25.0):
        inp = random_input(np.random.default_rng(1), curved=False, neighbours=2)
        inp = replace(inp, ego_state=np.array([0.0, 0.0, 0.0, v0]), reference_line=lane.centre_line())
        small_planner.reset()
        plan = small_planner.plan(inp)
        _assert_in_mode_bounds(small_planner, inp, plan)
        speeds = plan.states[:, 3]
        assert np.all(np.diff(np.concatenate([[v0], speeds])) >= -1e-9)  # never faster backwards


@pytest.mark.parametrize("field, value", [
    ("ego_state", "fast"),
    ("ego_state", np.array([0.0, 0.0, 0.0, None], dtype=object)),
    ("neighbour_traj", np.array([["a"]], dtype=object)),
    ("neighbour_probs", "uniform"),
    ("neighbour_size", [[5.0, "wide"]]),
    ("reference_line", [["x", "y"], [1, 2]]),
    ("speed_limit", "fast"),
    ("initial_traj", "straight"),
    ("previous_control", ["brake", 0.0]),
    ("neighbour_heading", np.array([object()])),
])
def test_malformed_input_raises_the_planners_error_naming_the_field(small_planner, field, value):
    inp = replace(random_input(np.random.default_rng(0), curved=False, neighbours=1), **{field: value})
    with pytest.raises(PlannerInputError, match=field) as err:
        small_planner.plan(inp)
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)
