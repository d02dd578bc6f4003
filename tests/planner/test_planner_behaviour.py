"""The planner's behaviour suite: closed loop on scripted conflicts, real CasADi, exact predictions.

Every situation (planner/conflict_scenarios.py) is avoidable by braking at -4 m/s^2 from the
first cycle; with PlannerConfig() and with the closed loop's configuration the planner must keep
the driven ego and every plan clear of the neighbours, never stop in an emergency, stay within
1.5 m of its lane centre, keep finite controls inside the normal bounds and never reverse.
"""
import numpy as np
import pytest

from planner.conflict_scenarios import scenarios, unavoidable_stopped_car
from planner.fallbacks import FALLBACK_EMERGENCY

from .closed_loop_drive import drive

CYCLES = 25
MAX_LATERAL = 1.5  #: [m] from the lane centre (no situation here asks for a lane change)
MIN_SPEED = -0.05  #: [m/s]
CASES = [s for curved in (False, True) for s in scenarios(curved)]
#: Kept out of the default run, per configuration: PlannerConfig() drives every situation type on
#: the straight there, the closed loop's configuration on the arc, so a straight and an arc case of
#: every type stays in it; the slow suite drives every case with both.
SLOW_CASES = {"default": {s.name for s in scenarios(True)}, "closed_loop": {s.name for s in scenarios(False)}}


def _param(scenario, config):
    marks = [pytest.mark.slow] if scenario.name in SLOW_CASES[config] else []
    return pytest.param(scenario, id=scenario.name, marks=marks)


def _assert_safe_drive(result, config):
    lo, hi = config.acceleration_range
    (dlo, dhi) = config.steering_range
    u = np.array(result.controls)
    assert not result.driven_overlap, f"driven ego overlaps a neighbour at cycles {result.driven_overlap}"
    assert not result.plan_overlap, f"plans overlap predictions at (cycle, step, vehicle) {result.plan_overlap[:5]}"
    fallbacks = [p.fallback for p in result.plans]
    assert FALLBACK_EMERGENCY not in fallbacks, [p.fallback_reason for p in result.plans if p.fallback]
    assert all(p.safety_check_passed for p in result.plans)
    assert result.max_lateral <= MAX_LATERAL, result.max_lateral
    assert np.all(np.isfinite(u))
    assert np.all(u[:, 0] >= lo - 1e-9) and np.all(u[:, 0] <= hi + 1e-9), (u[:, 0].min(), u[:, 0].max())
    assert np.all(u[:, 1] >= dlo - 1e-9) and np.all(u[:, 1] <= dhi + 1e-9)
    for p in result.plans:
        assert np.all(p.controls[:, 0] >= lo - 1e-9) and np.all(p.controls[:, 0] <= hi + 1e-9)
    assert np.array(result.states)[:, 3].min() >= MIN_SPEED


@pytest.mark.parametrize("scenario", [_param(s, "default") for s in CASES])
def test_default_config_avoids_the_conflict(default_config_planner, scenario):
    result = drive(default_config_planner, scenario, CYCLES)
    _assert_safe_drive(result, default_config_planner.config)


@pytest.mark.parametrize("scenario", [_param(s, "closed_loop") for s in CASES])
def test_closed_loop_config_avoids_the_conflict(closed_loop_planner, scenario):
    result = drive(closed_loop_planner, scenario, CYCLES)
    _assert_safe_drive(result, closed_loop_planner.config)


def test_unavoidable_stopped_car_ends_in_the_emergency_stop(default_config_planner):
    scenario = unavoidable_stopped_car()
    result = drive(default_config_planner, scenario, 3)
    first = result.plans[0]
    assert first.fallback == FALLBACK_EMERGENCY and not first.success and not first.safety_check_passed
    assert "emergency stop" in first.fallback_reason and "overlaps" in first.fallback_reason
    cfg = default_config_planner.config
    assert first.controls[0, 0] == pytest.approx(cfg.emergency_deceleration)
    assert np.all(first.controls[:, 0] >= cfg.emergency_deceleration - 1e-9)
    assert first.states[:, 3].min() >= 0.0
