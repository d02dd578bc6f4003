"""The planner end to end: optimality against scipy, the cost terms' effects, degenerate inputs, fallbacks."""
import argparse
import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from planner import Planner, PlannerConfig, PlanningInput, SolverSettings
from planner.config import SAFETY_DIPP_CLOSEST_AHEAD
from planner.fallbacks import (FALLBACK_BRAKE, FALLBACK_CAR_FOLLOWING, FALLBACK_EMERGENCY, FALLBACK_INITIAL,
                               FALLBACK_LOWEST_IMPACT, FALLBACK_PREVIOUS)
from planner.problem import residual_jacobian, residual_vector, total_cost
from planner.random_inputs import Lane, next_cycle, random_input
from planner.residuals import TERMS
from planner.solver import (CONVERGED_COST, CONVERGED_GRADIENT, CONVERGED_STATUSES, NON_FINITE,
                            ProjectedLevenbergMarquardt, SolveResult, projected_gradient, stationarity)

T, K = 30, 6
#: Smaller neighbour count than the default 10 keeps the scipy reference fast; same code paths.
TEST_NEIGHBOURS = 4


@pytest.fixture(scope="module")
def planner():
    return Planner(PlannerConfig(max_neighbours=TEST_NEIGHBOURS))


def _input(state, lane=None, neighbours=(), speed_limit=15.0, **kw):
    """Neighbours as (s0, lateral, speed) along the lane, K identical modes unless given as arrays."""
    lane = lane or Lane(None)
    t = 0.1 * np.arange(1, T + 1)
    traj = np.zeros((len(neighbours), K, T, 2))
    for j, (s0, l0, v) in enumerate(neighbours):
        traj[j] = lane.point(s0 + v * t, l0)[None]
    m = len(neighbours)
    fields = dict(ego_state=np.asarray(state, float), ego_size=(5.0, 2.0), reference_line=lane.centre_line(),
                  speed_limit=speed_limit, neighbour_traj=traj, neighbour_probs=np.full((m, K), 1.0 / K),
                  neighbour_size=np.tile([5.0, 2.0], (m, 1)))
    fields.update(kw)
    return PlanningInput(**fields)


def _check_plan(plan, min_speed=-0.05, config=PlannerConfig()):
    """Shapes, finite values, no reversing, controls inside the bounds of the plan's mode (the normal
    range, or the emergency deceleration for the emergency stop)."""
    assert plan.controls.shape == (T, 2) and plan.states.shape == (T, 4)
    assert np.all(np.isfinite(plan.controls)) and np.all(np.isfinite(plan.states))
    assert np.isfinite(plan.total_cost) and set(plan.costs) == set(TERMS)
    assert plan.states[:, 3].min() >= min_speed
    lowest = config.emergency_deceleration if plan.fallback == FALLBACK_EMERGENCY else config.acceleration_range[0]
    assert np.all(plan.controls[:, 0] >= lowest - 1e-12)
    assert np.all(plan.controls[:, 0] <= config.acceleration_range[1] + 1e-12)
    assert np.all(np.abs(plan.controls[:, 1]) <= np.pi / 4 + 1e-12)
    if plan.success:
        assert plan.fallback is None and plan.status in CONVERGED_STATUSES and plan.fallback_reason is None
        assert plan.safety_check_passed and plan.min_clearance > 0
    else:
        assert plan.fallback_reason  # a fallback, or an accepted plan that did not converge
        assert plan.fallback is not None or plan.status not in CONVERGED_STATUSES


# Random problems compared with scipy: a few by default, 20 in the slow suite (the same first ones).
@pytest.mark.parametrize("n", [6, pytest.param(20, marks=pytest.mark.slow)])
def test_solver_matches_scipy_least_squares_on_the_same_residuals(planner, n):
    rng = np.random.default_rng(7)
    tol = planner.config.solver.stationarity_tolerance
    ok, valid = 0, 0
    for i in range(n):
        inst = planner.build_instance(random_input(rng, curved=i % 2 == 1, neighbours=TEST_NEIGHBOURS))
        u0 = inst.initial.reshape(-1)
        r0 = residual_vector(u0, inst)
        assert r0.shape == (sum(inst.problem.layout.term_sizes.values()),)
        assert total_cost(u0, inst) == pytest.approx(0.5 * r0 @ r0)
        ref = least_squares(residual_vector, u0, jac=residual_jacobian, bounds=(inst.lower, inst.upper),
                            args=(inst,), method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
        ref_cost = total_cost(ref.x, inst)
        if ref.status <= 0:  # scipy itself did not converge: no reference on this problem
            continue
        valid += 1
        start = np.clip(ref.x + rng.normal(0, 0.02, ref.x.shape), inst.lower, inst.upper)
        ours = inst.solver.solve(start, inst.params)
        cost, g, H = inst.solver.evaluate(ours.controls, inst.params)
        pg = projected_gradient(ours.controls, g, inst.lower, inst.upper)
        assert np.max(np.abs(pg)) == pytest.approx(ours.projected_gradient)
        same = ours.cost <= ref_cost * (1 + 1e-3)
        # converged: at a stationary point, or where the cost stopped falling (cost_convergence_tolerance)
        stationary = ours.status == CONVERGED_COST or (ours.converged and stationarity(pg, H, cost) <= tol)
        ok += bool(same and stationary)
    assert valid >= 0.8 * n
    assert ok >= 0.95 * valid, f"only {ok}/{valid} within 1e-3 of scipy where converged"


def test_a_solve_whose_cost_stopped_falling_ends_converged_near_the_stationary_point(default_planner):
    """The third random input's solve takes 35 iterations to the gradient test, but its cost stops
    falling (by at most 1e-5 of it over ten steps) well before: the cost test ends it sooner (24
    iterations), at a cost within 1e-6 of the stationary one; switched off, the solve runs on to
    the gradient test."""
    rng = np.random.default_rng(0)
    inst = [default_planner.build_instance(random_input(rng, curved=i % 2 == 1)) for i in range(3)][-1]
    u0 = inst.initial.reshape(-1)
    settings = default_planner.config.solver
    results = {tol: ProjectedLevenbergMarquardt(inst.problem, inst.lower, inst.upper,
                                                replace(settings, cost_convergence_tolerance=tol)).solve(u0, inst.params)
               for tol in (settings.cost_convergence_tolerance, 0.0)}
    by_cost, by_gradient = results[settings.cost_convergence_tolerance], results[0.0]
    assert by_cost.status == CONVERGED_COST and by_cost.converged
    assert by_gradient.status == CONVERGED_GRADIENT
    assert settings.cost_convergence_window <= by_cost.iterations < by_gradient.iterations
    assert by_gradient.cost <= by_cost.cost <= by_gradient.cost * (1 + 1e-6)


def test_condensed_gauss_newton_equals_jacobian_products(planner):
    inst = planner.build_instance(random_input(np.random.default_rng(0), curved=True, neighbours=TEST_NEIGHBOURS))
    u = inst.initial.reshape(-1) + np.random.default_rng(1).normal(0, 0.05, 2 * T)
    J, r = residual_jacobian(u, inst), residual_vector(u, inst)
    cost, g, H = inst.solver.evaluate(u, inst.params)
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-9, atol=1e-9 * np.abs(H).max())
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-9, atol=1e-9 * np.abs(g).max())
    assert cost == pytest.approx(0.5 * r @ r)


def test_safety_cost_moves_the_plan_away_from_a_neighbour_predicted_on_it(planner):
    # A slow car in the ego's lane, 25 m ahead: constant velocity would hit it.
    inp = _input([0, 0, 0, 12.0], neighbours=[(25.0, 0.0, 3.0)], speed_limit=12.0)
    free = _input([0, 0, 0, 12.0], speed_limit=12.0)
    planner.reset()
    with_nbr = planner.plan(inp, warm_start_key="test_safety")
    planner.reset()
    without = planner.plan(free, warm_start_key="test_safety")
    _check_plan(with_nbr)
    assert with_nbr.success and without.success
    nbr = inp.neighbour_traj[0, 0]
    gap_with = np.linalg.norm(with_nbr.states[:, :2] - nbr, axis=1).min()
    gap_without = np.linalg.norm(without.states[:, :2] - nbr, axis=1).min()
    assert gap_without < 2.0 and gap_with > gap_without + 3.0
    inst = planner.build_instance(inp, warm_start_key="never_used")
    initial_safety = float(inst.problem.term_costs(inst.initial.reshape(-1), inst.params)[TERMS.index("safety")])
    assert with_nbr.costs["safety"] < 0.05 * initial_safety


@pytest.mark.parametrize("radius", [None, 30.0])
def test_lane_cost_brings_an_offset_ego_back_to_the_centre(planner, radius):
    lane = Lane(radius)
    start = lane.point(np.array(0.0), 1.5)
    planner.reset()
    plan = planner.plan(_input([start[0], start[1], 0.0, 10.0], lane=lane, speed_limit=10.0))
    _check_plan(plan)
    assert plan.success
    from planner.reference import lane_reference
    lateral = lane_reference(lane.centre_line(), plan.states[:, :2]).lateral
    assert abs(lateral[-1]) < 0.2 and abs(lateral[-1]) < 0.2 * 1.5
    assert np.all(np.abs(lateral) <= 1.5 + 0.1)


def test_zero_probability_mode_has_no_effect(planner):
    lane = Lane(None)
    base = _input([0, 0, 0, 10.0], neighbours=[(30.0, 0.5, 4.0), (-15.0, 4.0, 12.0)])
    traj = base.neighbour_traj.copy()
    probs = base.neighbour_probs.copy()
    # Mode 5 of neighbour 0 drives right through the ego's path, with probability 0.
    traj[0, 5] = lane.point(2.0 + 10.0 * 0.1 * np.arange(1, T + 1), 0.0)
    probs[0] = [0.2, 0.2, 0.2, 0.2, 0.2, 0.0]
    with_mode = replace(base, neighbour_traj=traj, neighbour_probs=probs)
    without = replace(base, neighbour_traj=base.neighbour_traj.copy(), neighbour_probs=probs)
    planner.reset()
    a = planner.plan(with_mode, warm_start_key="zero_prob")
    planner.reset()
    b = planner.plan(without, warm_start_key="zero_prob")
    assert a.success and b.success
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-12)
    assert a.total_cost == pytest.approx(b.total_cost, rel=1e-12)


def test_non_finite_predictions_are_dropped_and_renormalised(planner):
    inp = _input([0, 0, 0, 10.0], neighbours=[(30.0, 0.0, 5.0), (20.0, 4.0, 10.0), (-20.0, -4.0, 12.0)])
    traj = inp.neighbour_traj.copy()
    traj[0, :3, 7] = np.nan  # half the modes of neighbour 0
    traj[1, :, 3] = np.inf  # every mode of neighbour 1
    probs = inp.neighbour_probs.copy()
    probs[2, 0] = np.nan
    bad = replace(inp, neighbour_traj=traj, neighbour_probs=probs)
    planner.reset()
    plan = planner.plan(bad)
    _check_plan(plan)
    assert plan.success
    assert any("dropped" in n for n in plan.notes) and any("no valid mode" in n for n in plan.notes)
    # Same plan as with neighbour 1 removed and the NaN modes of neighbour 0 replaced by its valid ones.
    clean_traj = np.delete(inp.neighbour_traj, 1, axis=0)
    clean = replace(inp, neighbour_traj=clean_traj, neighbour_probs=np.delete(probs, 1, axis=0),
                    neighbour_size=np.delete(inp.neighbour_size, 1, axis=0))
    clean.neighbour_probs[0, :3] = 0.0
    clean.neighbour_probs[1, 0] = 0.0
    planner.reset()
    ref = planner.plan(clean)
    np.testing.assert_allclose(plan.controls, ref.controls, atol=1e-9)


def test_neighbour_exactly_on_the_plan_gives_a_finite_plan(planner):
    # The neighbour's prediction is the ego's own constant-velocity path (distance 0 at every step).
    state = np.array([0.0, 0.0, 0.0, 10.0])
    t = 0.1 * np.arange(1, T + 1)
    on_plan = np.stack([10.0 * t, 0 * t], axis=1)
    inp = _input(state, neighbour_traj=np.tile(on_plan, (1, K, 1, 1)), neighbour_probs=np.full((1, K), 1 / K),
                 neighbour_size=np.array([[5.0, 2.0]]))
    planner.reset()
    plan = planner.plan(inp)
    _check_plan(plan)
    assert plan.status in CONVERGED_STATUSES or plan.fallback is not None


def test_zero_speed_behind_a_close_lead_car_does_not_reverse(planner):
    # Standing, a stopped car 6 m ahead (inside the safety margin), speed limit 0: the optimum
    # of a soft v >= 0 would reverse (a weight of 10 does).
    inp = _input([0, 0, 0, 0.0], neighbours=[(6.0, 0.0, 0.0)], speed_limit=0.0)
    planner.reset()
    plan = planner.plan(inp)
    _check_plan(plan)
    assert plan.success
    assert plan.states[:, 3].min() >= -0.05 and np.abs(plan.states[-1, :2]).max() < 0.5


def test_speed_limit_per_point_with_repeated_line_points(planner):
    line = Lane(None).centre_line()
    line = np.vstack([line[:5], line[4:5], line[5:]])  # one repeated point
    limits = np.full(len(line), 8.0)
    inp = _input([0, 0, 0, 8.0], reference_line=line, speed_limit=limits)
    planner.reset()
    plan = planner.plan(inp)
    _check_plan(plan)
    assert plan.success and abs(plan.states[-1, 3] - 8.0) < 0.5


def test_no_neighbours(planner):
    inp = _input([0, 0.5, 0, 8.0], neighbour_traj=np.zeros((0, K, T, 2)), neighbour_probs=np.zeros((0, K)),
                 neighbour_size=np.zeros((0, 2)))
    planner.reset()
    plan = planner.plan(inp)
    _check_plan(plan)
    assert plan.success and plan.costs["safety"] == 0.0


def test_warm_start_per_key_and_reset(planner):
    rng = np.random.default_rng(5)
    inp = random_input(rng, curved=False, neighbours=TEST_NEIGHBOURS)
    planner.reset()
    first = planner.plan(inp, warm_start_key="ego_lane")
    assert first.start != "warm" and "warm" not in planner.build_instance(inp, warm_start_key="never_used").starts
    nxt = next_cycle(inp, first, rng)
    assert planner.warm_start("ego_lane") is not None and planner.warm_start("left") is None
    assert "warm" not in planner.build_instance(nxt, warm_start_key="left").starts
    assert "warm" in planner.build_instance(nxt, warm_start_key="ego_lane").starts
    other = planner.plan(nxt, warm_start_key="left")
    assert other.start != "warm"
    warm = planner.plan(nxt, warm_start_key="ego_lane")
    assert warm.success and warm.iterations <= first.iterations + 5
    np.testing.assert_allclose(planner.warm_start("ego_lane")[:-1], warm.controls[1:])
    planner.reset("ego_lane")
    assert planner.warm_start("ego_lane") is None and planner.warm_start("left") is not None
    planner.reset()
    assert planner.warm_start("left") is None


def test_unconverged_but_improved_solution_is_used_and_not_a_success():
    weak = Planner(PlannerConfig(max_neighbours=2, solver=SolverSettings(max_iterations=1)))
    inp = _input([0, 0.0, 0, 12.0], neighbours=[(25.0, 0.0, 3.0)], speed_limit=12.0)
    plan = weak.plan(inp)
    _check_plan(plan)
    assert not plan.success and plan.fallback is None and plan.status == "max_iterations"
    assert "converge" in plan.fallback_reason


def test_failed_solve_falls_back_and_is_not_a_success(monkeypatch):
    """Every solve fails: the fallbacks are tried in order and only one that passes the safety check
    is returned: not the inverse-kinematics plan, which drives into the slow car ahead, but the
    car-following plan that brakes for it."""
    fallible = Planner(PlannerConfig(max_neighbours=2))
    inp = _input([0, 0.0, 0, 12.0], neighbours=[(25.0, 0.0, 3.0)], speed_limit=12.0)

    def broken_solve(self, u0, params, lower=None, upper=None):
        return SolveResult(controls=np.full_like(u0, np.nan), cost=np.nan, start_cost=np.nan, iterations=0,
                           status=NON_FINITE, projected_gradient=np.nan, solve_time_s=0.0)

    monkeypatch.setattr(ProjectedLevenbergMarquardt, "solve", broken_solve)  # every problem's solver
    plan = fallible.plan(inp)
    _check_plan(plan)
    assert not plan.success and plan.fallback == FALLBACK_CAR_FOLLOWING and "non-finite" in plan.fallback_reason
    assert "initial_clipped overlaps" in plan.fallback_reason and plan.safety_check_passed
    nxt = replace(inp, ego_state=plan.states[0])
    plan2 = fallible.plan(nxt)
    _check_plan(plan2)
    assert not plan2.success and plan2.fallback == FALLBACK_PREVIOUS and plan2.safety_check_passed
    np.testing.assert_allclose(plan2.controls[:-1], plan.controls[1:])
    # Without a neighbour the inverse-kinematics plan is safe and comes first.
    fallible.reset()
    free = fallible.plan(replace(inp, neighbour_traj=np.zeros((0, K, T, 2)), neighbour_probs=np.zeros((0, K)),
                                 neighbour_size=np.zeros((0, 2))))
    assert free.fallback == FALLBACK_INITIAL and free.safety_check_passed


def test_emergency_stop_when_every_plan_overlaps():
    """A stopped car 8 m ahead (centre to centre) of an ego at 15 m/s: no plan in the normal range
    avoids it, so the emergency stop at emergency_deceleration is returned, as its own fallback."""
    cfg = PlannerConfig(max_neighbours=2)
    planner = Planner(cfg)
    plan = planner.plan(_input([0, 0, 0, 15.0], neighbours=[(8.0, 0.0, 0.0)], speed_limit=15.0))
    _check_plan(plan)
    assert plan.fallback == FALLBACK_EMERGENCY and not plan.success and not plan.safety_check_passed
    assert plan.min_clearance <= 0 and "emergency stop" in plan.fallback_reason
    assert plan.controls[0, 0] == cfg.emergency_deceleration and plan.states[-1, 3] == pytest.approx(0.0)
    assert FALLBACK_BRAKE not in plan.fallback_reason or "brake_in_lane overlaps" in plan.fallback_reason


def test_a_car_predicted_to_run_into_a_stopped_ego_gets_no_emergency_stop():
    """A car crossing from the right reaches the standing ego's centre at 0.8 s: no plan avoids
    it and braking harder cannot lower the impact speed (0 m/s), so the lowest-impact plan within
    the normal bounds is driven, flagged as overlapping, instead of an emergency stop."""
    cfg = PlannerConfig(max_neighbours=2)
    t = 0.1 * np.arange(1, T + 1)
    crossing = np.stack([np.zeros(T), -6.4 + 8.0 * t], axis=1)  # [T, 2]
    inp = _input([0, 0, 0, 0.0], neighbour_traj=np.repeat(crossing[None, None], K, axis=1),
                 neighbour_probs=np.full((1, K), 1.0 / K), neighbour_size=np.array([[5.0, 2.0]]),
                 neighbour_heading=np.array([np.pi / 2]))
    plan = Planner(cfg).plan(inp)
    _check_plan(plan)
    assert plan.fallback == FALLBACK_LOWEST_IMPACT and not plan.success and not plan.safety_check_passed
    assert "emergency stop would lower the predicted impact speed only to 8.00" in plan.fallback_reason
    assert plan.controls[:, 0].min() >= cfg.acceleration_range[0] - 1e-12


def test_the_impact_speed_is_the_closing_speed_so_braking_for_a_car_cutting_in_from_behind_is_worse():
    """A car beside the ego's rear half (3 m behind its centre, 22 m/s against the ego's 20) cuts
    into its lane at 1 m/s. Braking at the emergency deceleration lowers the ego's own speed at
    contact, but raises the closing speed, which is what the emergency decision compares (the
    merge's after-run seed 100002 had braked at -5 m/s^2 for 6 steps in such a situation)."""
    planner = Planner(PlannerConfig(max_neighbours=2))
    t = 0.1 * np.arange(1, T + 1)
    cut_in = np.stack([-3.0 + 22.0 * t, 2.5 - 1.0 * t], axis=1)  # [T, 2]
    inp = _input([0, 0, 0, 20.0], neighbour_traj=np.repeat(cut_in[None, None], K, axis=1),
                 neighbour_probs=np.full((1, K), 1.0 / K), neighbour_size=np.array([[5.0, 2.0]]),
                 neighbour_heading=np.array([np.arctan2(-1.0, 22.0)]), speed_limit=25.0)
    inst = planner.build_instance(inp)
    impact = {}
    for name, accel in (("accelerate", 2.0), ("brake", -8.0)):
        controls = np.stack([np.full(T, accel), np.zeros(T)], axis=1)
        check = planner._check(inst, controls)
        assert not check.passed and check.first_overlapping
        v = 20.0 + accel * 0.1 * (check.first_overlap_step + 1)  # the ego's speed there (states[t]: after t + 1 steps)
        impact[name] = planner._impact_speed(inst, controls, check)
        assert impact[name] == pytest.approx(np.hypot(22.0 - v, 1.0), abs=0.05)
    assert impact["brake"] > impact["accelerate"] + 3.0


def test_a_faster_car_converging_from_behind_is_left_to_the_safety_cost_not_the_check():
    """A car 8 m behind and 4 m to the right of a slow ego (3 m/s), at 8 m/s on a path converging
    at 0.5 rad, off the ego's line at the start (as a car following it round a roundabout's ring):
    its predicted contact is from behind the ego's rear, where braking only makes it worse. It is
    ignored by the check (before: every plan overlapped and the lowest-impact fallback was driven),
    and the plan accelerates away from it."""
    t = 0.1 * np.arange(1, T + 1)
    heading, speed = 0.5, 8.0
    path = np.stack([-8.0 + speed * np.cos(heading) * t, -4.0 + speed * np.sin(heading) * t], axis=1)  # [T, 2]
    inp = _input([0, 0, 0, 3.0], neighbour_traj=np.repeat(path[None, None], K, axis=1),
                 neighbour_probs=np.full((1, K), 1.0 / K), neighbour_size=np.array([[5.0, 2.0]]),
                 neighbour_heading=np.array([heading]), speed_limit=10.0)
    plan = Planner(PlannerConfig(max_neighbours=2)).plan(inp)
    _check_plan(plan)
    assert plan.success and plan.fallback is None and plan.safety_check_passed
    assert plan.controls[:10, 0].min() > 0.0


def test_dipp_selection_keeps_only_the_closest_neighbour_ahead_on_its_top_mode():
    dipp = Planner(PlannerConfig(max_neighbours=3, safety_selection=SAFETY_DIPP_CLOSEST_AHEAD))
    inp = _input([0, 0, 0, 10.0], neighbours=[(-12.0, 0.0, 10.0), (40.0, 0.0, 5.0), (20.0, 0.3, 5.0), (10.0, 4.0, 9.0)])
    inp.neighbour_probs[2] = [0.1, 0.5, 0.1, 0.1, 0.1, 0.1]
    inst = dipp.build_instance(inp)
    assert len(inst.slots) == 1
    j, w = inst.slots[0]
    assert j == 2 and w.tolist() == [0, 1, 0, 0, 0, 0]
    _check_plan(dipp.plan(inp))


def test_more_neighbours_than_slots_keeps_the_closest(planner):
    far = [(60.0 + 10 * i, 4.0, 10.0) for i in range(TEST_NEIGHBOURS)]
    inp = _input([0, 0, 0, 10.0], neighbours=far + [(15.0, 0.0, 5.0)])
    inst = planner.build_instance(inp, warm_start_key="never_used")
    kept = [j for j, _ in inst.slots]
    assert len(kept) == TEST_NEIGHBOURS and TEST_NEIGHBOURS in kept


def test_a_step_is_solved_on_the_smallest_problem_and_empty_slots_change_nothing(planner):
    """Two neighbours: solved on the 2-slot problem, with the same plan (to round-off) as on a
    planner that only has the 4-slot one (its two empty slots weigh nothing)."""
    only_largest = Planner(replace(planner.config, neighbour_capacities=()))
    assert only_largest.config.problem_sizes == (TEST_NEIGHBOURS,) and planner.config.problem_sizes == (2, TEST_NEIGHBOURS)
    inp = _input([0, 0.3, 0, 12.0], neighbours=[(22.0, 0.0, 4.0), (35.0, -3.5, 12.0)], speed_limit=14.0)
    small, large = planner.build_instance(inp, "sized"), only_largest.build_instance(inp)
    assert small.problem.layout.neighbours == 2 and large.problem.layout.neighbours == TEST_NEIGHBOURS
    planner.reset("sized")
    a, b = planner.plan(inp, "sized"), only_largest.plan(inp)
    assert a.success and b.success and a.start == b.start and a.status == b.status
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-7)
    assert a.total_cost == pytest.approx(b.total_cost, rel=1e-9, abs=1e-12)
    for name in TERMS:
        assert a.costs[name] == pytest.approx(b.costs[name], rel=1e-9, abs=1e-12), name


def test_problem_sizes_from_the_configuration():
    cfg = PlannerConfig(max_neighbours=5, neighbour_capacities=(4, 2, 8))
    assert cfg.problem_sizes == (2, 4, 5)
    assert [cfg.problem_size_for(n) for n in (0, 1, 2, 3, 4, 5, 9)] == [2, 2, 2, 4, 4, 5, 5]
    with pytest.raises(ValueError, match="neighbour_capacities"):
        PlannerConfig(neighbour_capacities=(0, 2))


@pytest.mark.parametrize("change, field", [
    ({"ego_state": np.array([0.0, 0.0, np.nan, 1.0])}, "ego_state"),
    ({"ego_state": np.zeros(3)}, "ego_state"),
    ({"ego_size": (5.0, -2.0)}, "ego_size"),
    ({"reference_line": np.zeros((1, 2))}, "reference_line"),
    ({"reference_line": np.full((5, 2), np.nan)}, "reference_line"),
    ({"neighbour_traj": np.zeros((1, K, 10, 2))}, "neighbour_traj"),
    ({"neighbour_probs": np.zeros((2, K))}, "neighbour_probs"),
    ({"neighbour_size": np.zeros((1, 3))}, "neighbour_size"),
    ({"initial_traj": np.zeros((5, 2))}, "initial_traj"),
    ({"previous_control": np.array([np.inf, 0.0])}, "previous_control"),
])
def test_bad_inputs_are_rejected_with_the_field_named(planner, change, field):
    inp = replace(_input([0, 0, 0, 10.0], neighbours=[(20.0, 0.0, 5.0)]), **change)
    with pytest.raises(ValueError, match=field):
        planner.plan(inp, warm_start_key="bad_input")


@pytest.fixture(scope="module")
def default_planner(default_config_planner):
    return default_config_planner


def test_default_planner_on_ten_neighbours_and_curves(default_planner):
    rng = np.random.default_rng(11)
    for curved in (False, True):
        inp = random_input(rng, curved=curved)
        default_planner.reset()
        plan = default_planner.plan(inp)
        _check_plan(plan)
        assert plan.success
        nxt = next_cycle(inp, plan, rng)
        assert "warm" in default_planner.build_instance(nxt).starts
        plan2 = default_planner.plan(nxt)
        _check_plan(plan2)
        assert plan2.success


@pytest.mark.slow
def test_warm_solves_near_the_steering_bound_do_not_crawl(default_planner):
    """The benchmark's first 40 warm problems (seed 0): with steps clipped at the bounds two of
    them crawled into the 60-iteration cap; fixing near-bound controls on their bound converges
    every one (iterations are deterministic, so this is no timing test)."""
    rng = np.random.default_rng(0)
    iterations = []
    for n in range(40):
        inp = random_input(rng, curved=n % 2 == 1)
        default_planner.reset()
        cold = default_planner.plan(inp)
        # one solve from the warm start on its own problem (plan() may solve several starts)
        inst = default_planner.build_instance(next_cycle(inp, cold, rng))
        warm_start = inst.starts["warm"]
        warm = inst.solver.solve(warm_start.controls.reshape(-1), warm_start.params)
        assert warm.status in CONVERGED_STATUSES, (n, warm.status)
        iterations.append(warm.iterations)
    assert max(iterations) <= 45 and np.percentile(iterations, 95) <= 35


@pytest.mark.slow
def test_bench_command_writes_json(tmp_path):
    from planner import bench

    out = tmp_path / "bench.json"
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.main(parser.parse_args(["--instances", "2", "--no-reference", "--json", str(out)])) == 0
    result = json.loads(out.read_text())
    assert result["instances"] == 2 and result["straight"] == 1 and result["curved"] == 1
    for key in ("plan_cold", "plan_warm", "ours_cold", "ours_warm", "sqp_cold", "sqp_warm"):
        assert result["results"][key]["time_ms"]["median"] > 0
    with pytest.raises(ValueError, match="instances"):
        bench.main(parser.parse_args(["--instances", "1"]))


def test_the_yaw_acceleration_limit_prices_only_steering_changes_beyond_nuplans_bound(planner):
    """The yaw_acceleration_limit term against a hand computation: steady steering costs nothing, a
    0.05 -> 0.3 rad step at 10 m/s (5.1 rad/s^2) costs w softplus(|yaw acceleration| - 1.93)."""
    from motion.bicycle import slip_angle
    from planner.residuals import YAW_ACCELERATION_LIMIT_SOFTNESS as soft

    inp = _input([0, 0, 0, 10.0], previous_control=np.array([0.0, 0.05]))
    inst = planner.build_instance(inp, warm_start_key="yaw_limit")
    steering = np.where(np.arange(T) < 10, 0.05, 0.3)
    U = np.stack([np.zeros(T), steering], axis=1)
    yaw_accel = 10.0 * np.diff(np.sin(slip_angle(np.concatenate([[0.05], steering])))) / 2.5 / 0.1
    z = np.sqrt(yaw_accel ** 2 + soft ** 2) - planner.config.max_yaw_acceleration
    residual = planner.config.weights.yaw_acceleration_limit * (np.maximum(z, 0) + soft * np.log1p(np.exp(-np.abs(z) / soft)))
    cost = float(inst.problem.term_costs(U.reshape(-1), inst.params)[TERMS.index("yaw_acceleration_limit")])
    assert yaw_accel[10] == pytest.approx(5.1, abs=0.05) and cost == pytest.approx(0.5 * np.sum(residual ** 2), rel=1e-9)
    steady = np.stack([np.zeros(T), np.full(T, 0.05)], axis=1)
    assert float(inst.problem.term_costs(steady.reshape(-1), inst.params)[TERMS.index("yaw_acceleration_limit")]) < 1e-12
