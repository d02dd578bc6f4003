"""Planner building blocks: highway-env's bicycle, the lane reference, inverse kinematics, config checks."""
import math

import casadi as ca
import numpy as np
import pytest

from motion.polyline import polyline_arclength
from planner.config import ConflictSettings, CostWeights, PlannerConfig, SafetyMargins, SolverSettings
from planner.errors import PlannerConfigError
from planner.dynamics import rollout, rollout_symbolic
from planner.initial_plan import braking_in_lane, inverse_kinematics
from planner.random_inputs import Lane
from planner.reference import CentreLine, lane_reference, reference_speed, speed_limit_at

DT, L = 0.1, 5.0
LOWER, UPPER = (-5.0, -math.pi / 4), (5.0, math.pi / 4)


def _random_controls(rng, steps=30):
    return np.stack([rng.uniform(-4, 4, steps), rng.uniform(-0.6, 0.6, steps)], axis=1)


def test_rollout_matches_highway_env_integration():
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("highway_env")
    env = gym.make("highway-v0", config={
        "action": {"type": "ContinuousAction"}, "simulation_frequency": 10, "policy_frequency": 10,
        "vehicles_count": 1, "duration": 100})
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    u.road.vehicles = [ego]  # nothing to collide with
    acc_range, steer_range = u.action_type.acceleration_range, u.action_type.steering_range
    assert tuple(acc_range) == (-5, 5) and np.allclose(steer_range, (-math.pi / 4, math.pi / 4))
    assert ego.LENGTH == L
    rng = np.random.default_rng(3)
    controls = _random_controls(rng)
    state0 = np.array([*ego.position, ego.heading, ego.speed], dtype=float)
    sim_states = []
    for a, delta in controls:
        action = np.array([np.interp(a, acc_range, [-1, 1]), np.interp(delta, steer_range, [-1, 1])])
        env.step(action)
        sim_states.append([*ego.position, ego.heading, ego.speed])
    env.close()
    ours = rollout(state0, controls, DT, L)
    np.testing.assert_allclose(ours[:, :2], np.array(sim_states)[:, :2], atol=1e-6, rtol=0)
    np.testing.assert_allclose(ours[:, 2:], np.array(sim_states)[:, 2:], atol=1e-9, rtol=0)


def test_symbolic_rollout_equals_numpy_rollout():
    rng = np.random.default_rng(0)
    controls = _random_controls(rng)
    state0 = np.array([3.0, -2.0, 0.4, 12.0])
    x0, U = ca.SX.sym("x0", 4), ca.SX.sym("U", 30, 2)
    f = ca.Function("r", [x0, U], [ca.horzcat(*rollout_symbolic(x0, U, DT, L)).T])
    np.testing.assert_allclose(np.array(f(state0, controls)), rollout(state0, controls, DT, L), atol=1e-12)


@pytest.mark.parametrize("radius", [None, 9.0, 30.0])
def test_lane_reference_is_exact_on_lines_and_arcs(radius):
    lane = Lane(radius)
    line = lane.centre_line()
    s = np.linspace(0.0, 40.0 if radius is None else 25.0, 9)
    offsets = np.linspace(-1.5, 1.5, 9)
    ref = lane_reference(line, lane.point(s, offsets))
    np.testing.assert_allclose(ref.lateral, offsets, atol=1e-9)
    np.testing.assert_allclose(ref.points, lane.point(s), atol=1e-9)
    np.testing.assert_allclose(ref.heading, lane.heading(s), atol=1e-9)
    np.testing.assert_allclose(ref.curvature, 0.0 if radius is None else 1.0 / radius, atol=1e-9)
    # A line prepared once (the planner projects on it about eight times a plan) gives the same bits.
    prepared = lane_reference(CentreLine.of(line), lane.point(s, offsets))
    for name in ("points", "heading", "curvature", "arclength", "lateral"):
        assert np.array_equal(getattr(prepared, name), getattr(ref, name)), name


def test_reference_speed_is_capped_by_curvature():
    # A 10 m/s limit on a 9 m turn must not ask for 11 m/s^2 of lateral acceleration.
    v = reference_speed(np.array([10.0, 10.0]), np.array([1 / 9.0, 0.0]), max_lateral_acceleration=3.0)
    assert v[0] == pytest.approx(math.sqrt(27.0)) and v[1] == 10.0
    assert v[0] ** 2 / 9.0 == pytest.approx(3.0)


def test_speed_limit_per_point_is_interpolated_and_validated():
    line = Lane(None).centre_line()
    limits = np.linspace(10, 20, len(line))
    s = polyline_arclength(line)
    np.testing.assert_allclose(speed_limit_at(line, limits, s[[0, 5]] + 1.0), np.interp(s[[0, 5]] + 1.0, s, limits))
    with pytest.raises(ValueError, match="speed_limit"):
        speed_limit_at(line, limits[:-1], s)
    with pytest.raises(ValueError, match="speed_limit"):
        speed_limit_at(line, -1.0, s)


def test_inverse_kinematics_recovers_noisy_trajectories():
    rng = np.random.default_rng(1)
    lane = Lane(40.0)
    t = DT * np.arange(1, 31)
    state0 = np.array([0.0, 0.0, 0.0, 12.0])
    truth = lane.point(12.0 * t + 0.5 * t ** 2)
    noisy = truth + rng.normal(0, 0.05, truth.shape)
    controls = inverse_kinematics(state0, noisy, DT, L, LOWER, UPPER)
    at_bounds = np.isclose(np.abs(controls), [5.0, math.pi / 4]).sum()
    assert at_bounds == 0
    replay = rollout(state0, controls, DT, L)[:, :2]
    assert np.max(np.linalg.norm(replay - truth, axis=1)) < 0.5
    assert np.max(np.abs(controls[:, 0])) < 3.0  # the truth accelerates at 1 m/s^2


def test_inverse_kinematics_of_standing_still_holds_heading():
    state0 = np.array([5.0, 1.0, 0.3, 0.0])
    controls = inverse_kinematics(state0, np.tile(state0[:2], (30, 1)) + 1e-4, DT, L, LOWER, UPPER)
    assert np.all(np.isfinite(controls))
    states = rollout(state0, controls, DT, L)
    assert np.allclose(states[:, 2], 0.3) and states[:, 3].min() >= 0 and states[:, 3].max() < 0.05


def test_braking_in_lane_stops_without_reversing_and_follows_the_lane():
    lane = Lane(30.0)
    line = lane.centre_line()
    state0 = np.array([0.0, 0.0, 0.0, 15.0])
    controls = braking_in_lane(state0, line, polyline_arclength(line), 20.0, 30, DT, L, LOWER, UPPER)
    states = rollout(state0, controls, DT, L)
    assert states[:, 3].min() >= 0 and states[-1, 3] == pytest.approx(0.0, abs=1e-9)
    assert np.max(np.abs(lane_reference(line, states[:, :2]).lateral)) < 0.5


@pytest.mark.parametrize("kwargs, field", [
    ({"horizon_steps": 0}, "horizon_steps"),
    ({"acceleration_range": (5.0, -5.0)}, "acceleration_range"),
    ({"steering_range": (0.5, -0.5)}, "steering_range"),
    ({"steering_range": (-2.0, 2.0)}, "steering_range"),
    ({"step_s": 0.0}, "step_s"),
    ({"weights": CostWeights(jerk=-1.0)}, "weights.jerk"),
    ({"weights": CostWeights(safety=float("nan"))}, "weights.safety"),
    ({"weights": CostWeights(nonnegative_speed=10.0)}, "nonnegative_speed"),
    ({"margins": SafetyMargins(smoothing=0.0)}, "margins.smoothing"),
    ({"solver": SolverSettings(max_iterations=0)}, "solver.max_iterations"),
    ({"solver": SolverSettings(cost_convergence_tolerance=-1e-5)}, "solver.cost_convergence_tolerance"),
    ({"solver": SolverSettings(cost_convergence_tolerance=float("nan"))}, "solver.cost_convergence_tolerance"),
    ({"solver": SolverSettings(cost_convergence_window=0)}, "solver.cost_convergence_window"),
    ({"safety_selection": "nearest"}, "safety_selection"),
    ({"emergency_deceleration": -3.0}, "emergency_deceleration"),
    ({"max_jerk": 0.0}, "max_jerk"),
    ({"starts": ("initial", "magic")}, "starts"),
    ({"starts": ()}, "starts"),
    ({"margins": SafetyMargins(ego_discs=0)}, "margins.ego_discs"),
    ({"margins": SafetyMargins(footprint_buffer=-1.0)}, "margins.footprint_buffer"),
    ({"conflicts": ConflictSettings(mode_probability_threshold=0.0)}, "conflicts.mode_probability_threshold"),
    ({"conflicts": ConflictSettings(time_gap=float("nan"))}, "conflicts.time_gap"),
])
def test_bad_config_is_rejected_with_the_field_named(kwargs, field):
    with pytest.raises(PlannerConfigError, match=field.replace(".", r"\.")) as err:
        PlannerConfig(**kwargs)
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)


def test_default_bounds_are_comfortable_inside_highway_env_continuous_action():
    """Normal plans brake no harder than -4 m/s^2 (nuPlan's -4.05) and accelerate no
    more than nuPlan's 2.40; highway-env's (-5, 5) still contains them; the emergency stop brakes beyond."""
    cfg = PlannerConfig()
    assert cfg.control_lower == (-4.0, -math.pi / 4) and cfg.control_upper == (2.4, math.pi / 4)
    assert -5.0 <= cfg.control_lower[0] and cfg.control_upper[0] <= 5.0
    assert cfg.emergency_deceleration == -8.0 and cfg.max_jerk == 4.13
    assert cfg.step_s == 0.1 and cfg.wheelbase == 5.0 and cfg.weights.nonnegative_speed >= 1e3


def test_stopping_profile_builds_up_braking_at_the_jerk_bound():
    """From +2 m/s^2 at 4.13 m/s^3: 1.587, 1.174, ... down to -4, then held until rest (hand values)."""
    from planner.initial_plan import stopping_accelerations

    a = stopping_accelerations(10.0, 30, 0.1, -4.0, 2.0, start=2.0, max_jerk=4.13)
    ramp = 2.0 - 0.413 * np.arange(1, 15)
    np.testing.assert_allclose(a[:14], ramp, atol=1e-12)
    assert a[14] == -4.0 and np.all(a[14:] >= -4.0 - 1e-12)
    v = 10.0 + 0.1 * np.cumsum(a)
    assert v.min() >= -1e-12
    plain = stopping_accelerations(10.0, 30, 0.1, -4.0, 2.0)
    assert plain[0] == -4.0  # without a start: the bound at once


def _yaw_accelerations(state0, controls, previous_steering=0.0):
    """[T] yaw acceleration [rad/s^2] of controls [T, 2] from state0, the first against previous_steering."""
    from motion.bicycle import slip_angle

    speeds = np.concatenate([[state0[3]], rollout(state0, controls, DT, L)[:-1, 3]])  # at each step's start
    yaw_rate = speeds * np.sin(slip_angle(controls[:, 1])) / (0.5 * L)
    previous = state0[3] * np.sin(slip_angle(previous_steering)) / (0.5 * L)
    return np.diff(np.concatenate([[previous], yaw_rate])) / DT


@pytest.mark.parametrize("radius", [None, 30.0])
@pytest.mark.parametrize("speed", [3.0, 8.0])
@pytest.mark.parametrize("offset, heading", [(0.6, 0.0), (0.3, 0.3), (-0.5, -0.2)])
def test_lane_keeping_closes_an_offset_within_nuplans_yaw_acceleration(radius, speed, offset, heading):
    """Plans along the centre line (car following, braking, the emergency stop) steer back onto the
    line smoothly: the yaw acceleration within nuPlan's 1.93 rad/s^2 from the steering applied last
    step (the old one-step aim reversed the steering by 0.6 rad in a step at the roundabout), the
    offset below 0.15 m after 3 s, the overshoot of a 0.3 rad heading error (which the bound lets turn
    only so fast) below 1 m, the steering never at its bound."""
    from planner.initial_plan import along_line

    lane = Lane(radius)
    line = lane.centre_line()
    start = lane.point(np.array([0.0]), offset)[0]
    state0 = np.array([start[0], start[1], float(lane.heading(np.array([0.0]))[0]) + heading, speed])
    controls = along_line(state0, line, polyline_arclength(line), 20.0, np.zeros(30), DT, L, LOWER, UPPER,
                          max_yaw_acceleration=1.93, previous_steering=0.0)
    lateral = lane_reference(line, rollout(state0, controls, DT, L)[:, :2]).lateral
    assert np.max(np.abs(_yaw_accelerations(state0, controls))) <= 1.93 + 1e-9
    assert abs(lateral[-1]) < 0.15 and np.max(np.abs(lateral)) < 1.0
    assert np.max(np.abs(controls[:, 1])) < 0.7  # the bound is pi / 4


def test_the_emergency_stop_keeps_the_yaw_acceleration_bound_from_the_applied_steering():
    """Braking at -8 m/s^2 from a turned wheel: the wheel is brought back no faster than the bound allows."""
    lane = Lane(None)
    line = lane.centre_line()
    state0 = np.array([0.0, 0.2, 0.0, 10.0])
    controls = braking_in_lane(state0, line, polyline_arclength(line), 20.0, 30, DT, L, LOWER, UPPER,
                               deceleration=-8.0, max_yaw_acceleration=1.93, previous_steering=0.3)
    assert np.max(np.abs(_yaw_accelerations(state0, controls, previous_steering=0.3))) <= 1.93 + 1e-9
    assert controls[0, 1] > 0.2  # not snapped straight in one step
