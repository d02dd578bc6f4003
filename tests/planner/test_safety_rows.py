"""The safety rows in numpy (planner/safety_rows.py) against the same rows as CasADi instructions:
the hinge arguments and their gradients, the solver's cost, gradient and Gauss-Newton Hessian, the
per-term and per-branch costs, on small problems built both ways."""
from dataclasses import replace

import numpy as np
import pytest

from planner import PlannerConfig
from planner.config import SAFETY_ROWS_CASADI, SAFETY_ROWS_NUMPY, SolverSettings
from planner.contingency_problem import build_tree_problem
from planner.residuals import HINGE_TERMS, TERMS, build_problem
from planner.safety_rows import LastBinding
from planner.solver import ProjectedLevenbergMarquardt

#: 12 steps, 2 neighbours, 2 modes: built in about a second each way.
SMALL = replace(PlannerConfig(), horizon_steps=12, max_neighbours=2, num_modes=2, neighbour_capacities=())


def _params(layout, rng, zero_weight_slot: int | None = None) -> np.ndarray:
    """A parameter vector of `layout` with neighbours around the ego's path, unit directions and
    positive margins; the modes of `zero_weight_slot` weigh 0 (an empty slot)."""
    T, M, K = layout.steps, layout.neighbours, layout.modes
    heading = rng.uniform(-np.pi, np.pi, size=(M, K, T))
    sqrt_weight = rng.uniform(0.3, 1.0, size=(M, K))
    if zero_weight_slot is not None:
        sqrt_weight[zero_weight_slot] = 0.0
    steps = np.arange(1, T + 1)[:, None]
    return layout.pack(
        state0=np.array([0.0, 0.0, 0.05, 8.0]), previous_control=np.array([0.2, 0.0]), previous_valid=np.ones(1),
        ref_xy=np.hstack([0.8 * steps, np.zeros((T, 1))]), ref_heading=np.zeros(T), ref_curvature=np.full(T, 0.01),
        ref_speed=np.full(T, 10.0), ref_arclength=0.8 * steps[:, 0], ego_disc_offset=np.array([-1.5, 0.0, 1.5])[
            :layout.discs],
        nbr_pos=np.stack([0.8 * np.arange(1, T + 1) + rng.normal(0, 3, size=(M, K, T)),
                          rng.normal(0, 2, size=(M, K, T))], axis=-1),
        nbr_dir=np.stack([np.cos(heading), np.sin(heading)], axis=-1), nbr_sqrt_weight=sqrt_weight,
        nbr_margin=np.column_stack([rng.uniform(0.5, 2.0, M), rng.uniform(2.0, 3.0, M)]),
        yield_limit=np.full(T, 1e4), weights=rng.uniform(0.5, 2.0, len(TERMS)))


@pytest.fixture(scope="module")
def problems():
    return {rows: build_problem(replace(SMALL, safety_rows=rows)) for rows in (SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI)}


def test_the_numpy_rows_are_the_casadi_rows_and_their_gradients(problems):
    numpy_problem, casadi_problem = problems[SAFETY_ROWS_NUMPY], problems[SAFETY_ROWS_CASADI]
    layout = casadi_problem.layout
    T = layout.steps
    safety = slice(T, T + layout.term_sizes["safety"])  # HINGE_TERMS order: v >= 0, safety, yield
    assert list(HINGE_TERMS) == ["nonnegative_speed", "safety", "yield_gap"]
    rng = np.random.default_rng(0)
    for _ in range(5):
        params = _params(layout, rng)
        u = rng.normal(0, [1.0, 0.05] * T)
        out = [np.array(o) for o in casadi_problem.gauss_newton_pieces(u, params)]
        z_casadi, gz_casadi, states = out[6].ravel()[safety], out[7][:, safety], out[8].ravel()
        bound = numpy_problem.safety_rows.bind(params)
        assert len(bound) == layout.term_sizes["safety"]  # every row weighs > 0 here
        z, gz = bound.arguments(states)
        np.testing.assert_allclose(z, z_casadi, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(gz, gz_casadi, rtol=1e-11, atol=1e-13)
        assert np.any(z > 0) and np.any(z < 0)  # both sides of the hinge were compared


def test_the_closed_form_gradient_holds_beyond_the_capsule_ends():
    """dz/dS_t by central differences, with the discs both beside the axis and past its ends."""
    problem = build_problem(replace(SMALL, max_neighbours=1, num_modes=1, horizon_steps=4))
    layout = problem.layout
    rng = np.random.default_rng(1)
    params = _params(layout, rng)
    bound = problem.safety_rows.bind(params)
    for _ in range(20):
        states = np.column_stack([rng.normal(0, 4, 4), rng.normal(0, 3, 4), rng.uniform(-3, 3, 4), np.full(4, 5.0)])
        z, gz = bound.arguments(states.ravel())
        for i in range(3):  # x, y, psi; the rows do not depend on v
            h = np.zeros_like(states)
            h[:, i] = 1e-6
            numeric = (bound.arguments((states + h).ravel())[0] - bound.arguments((states - h).ravel())[0]) / 2e-6
            np.testing.assert_allclose(gz[i], numeric, rtol=1e-5, atol=1e-7)
        assert np.all(gz[3] == 0.0)


def test_the_solver_sees_the_same_problem_either_way_and_drops_rows_of_weight_zero(problems):
    layout = problems[SAFETY_ROWS_CASADI].layout
    T = layout.steps
    lower, upper = np.tile([-5.0, -0.7], T), np.tile([5.0, 0.7], T)
    solvers = {rows: ProjectedLevenbergMarquardt(p, lower, upper, SolverSettings()) for rows, p in problems.items()}
    rng = np.random.default_rng(2)
    params = _params(layout, rng, zero_weight_slot=1)
    assert len(problems[SAFETY_ROWS_NUMPY].safety_rows.bind(params)) == layout.term_sizes["safety"] // 2
    for _ in range(5):
        u = rng.normal(0, [1.0, 0.05] * T)
        (c_n, g_n, H_n), (c_c, g_c, H_c) = (solvers[rows].evaluate(u, params)
                                            for rows in (SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI))
        assert c_n == pytest.approx(c_c, rel=1e-13)
        np.testing.assert_allclose(g_n, g_c, rtol=1e-10, atol=1e-12 * np.max(np.abs(g_c)))
        np.testing.assert_allclose(H_n, H_c, rtol=1e-10, atol=1e-12 * np.max(np.abs(H_c)))
        assert solvers[SAFETY_ROWS_NUMPY].cost(u, params) == pytest.approx(c_c, rel=1e-13)
        assert solvers[SAFETY_ROWS_NUMPY].cost(u, params) == pytest.approx(
            float(problems[SAFETY_ROWS_NUMPY].cost(u, params)), rel=1e-13)  # the every-row reference
        np.testing.assert_allclose(solvers[SAFETY_ROWS_NUMPY].term_costs(u, params),
                                   solvers[SAFETY_ROWS_CASADI].term_costs(u, params), rtol=1e-12, atol=1e-14)
    results = [solvers[rows].solve(np.zeros(2 * T), params) for rows in (SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI)]
    assert results[0].status == results[1].status
    np.testing.assert_allclose(results[0].controls, results[1].controls, atol=1e-8)


def test_the_rows_are_gathered_again_when_and_only_when_the_parameters_change(problems):
    problem = problems[SAFETY_ROWS_NUMPY]
    layout = problem.layout
    T = layout.steps
    rng = np.random.default_rng(4)
    first, second = _params(layout, rng), _params(layout, rng, zero_weight_slot=0)
    binding = LastBinding(problem.safety_rows)
    bound = binding(first)
    assert binding(first.copy()) is bound
    assert binding(second) is not bound and len(binding(second)) < len(bound)
    # A solver asked about one vector, then another, answers as a fresh solver of each.
    lower, upper = np.tile([-5.0, -0.7], T), np.tile([5.0, 0.7], T)
    shared = ProjectedLevenbergMarquardt(problem, lower, upper, SolverSettings())
    u = rng.normal(0, [1.0, 0.05] * T)
    for params in (first, second, first):
        fresh = ProjectedLevenbergMarquardt(problem, lower, upper, SolverSettings())
        for got, want in zip(shared.evaluate(u, params), fresh.evaluate(u, params)):
            np.testing.assert_array_equal(got, want)


def test_a_trees_branch_and_term_costs_are_the_same_either_way():
    config = replace(SMALL, horizon_steps=10)
    trees = {rows: build_tree_problem(replace(config, safety_rows=rows), pairs=2, branches=2)
             for rows in (SAFETY_ROWS_NUMPY, SAFETY_ROWS_CASADI)}
    layout = trees[SAFETY_ROWS_CASADI].layout
    rng = np.random.default_rng(3)
    params = layout.pack([_params(layout.branch, rng) for _ in range(layout.branches)], _params(layout.shared, rng))
    n = layout.num_controls
    lower, upper = np.full(n, -5.0), np.full(n, 5.0)
    solvers = {rows: ProjectedLevenbergMarquardt(t.functions, lower, upper, SolverSettings())
               for rows, t in trees.items()}
    for _ in range(3):
        u = rng.normal(0, 0.5, n)
        np.testing.assert_allclose(trees[SAFETY_ROWS_NUMPY].branch_cost_values(u, params),
                                   trees[SAFETY_ROWS_CASADI].branch_cost_values(u, params), rtol=1e-12)
        np.testing.assert_allclose(trees[SAFETY_ROWS_NUMPY].branch_cost_values(u, params),
                                   np.array(trees[SAFETY_ROWS_NUMPY].branch_costs(u, params)).ravel(), rtol=1e-12)
        np.testing.assert_allclose(solvers[SAFETY_ROWS_NUMPY].term_costs(u, params),
                                   solvers[SAFETY_ROWS_CASADI].term_costs(u, params), rtol=1e-12, atol=1e-14)
        c_n, g_n, _ = solvers[SAFETY_ROWS_NUMPY].evaluate(u, params)
        c_c, g_c, _ = solvers[SAFETY_ROWS_CASADI].evaluate(u, params)
        assert c_n == pytest.approx(c_c, rel=1e-13)
        np.testing.assert_allclose(g_n, g_c, rtol=1e-10, atol=1e-12 * np.max(np.abs(g_c)))


def test_an_unknown_safety_rows_value_is_refused_by_name():
    from planner.config import PlannerConfigError

    with pytest.raises(PlannerConfigError, match="safety_rows='sympy'"):
        replace(SMALL, safety_rows="sympy")
