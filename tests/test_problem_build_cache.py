"""The test run's shared planner problem builds (tests/problem_build_cache.py): a problem loaded
from another process's file computes what the built one computes, bit for bit, its lazily built
Functions included, and a problem is built once per directory."""
from dataclasses import replace

import numpy as np
import pytest

from planner import PlannerConfig
from planner.config import SAFETY_ROWS
from planner.residuals import build_problem
from tests.problem_build_cache import ProblemBuildCache

#: A small problem (12 steps, 1 neighbour, 2 modes): built in about a second.
SMALL = replace(PlannerConfig(), horizon_steps=12, max_neighbours=1, num_modes=2)


def _outputs(function, *args):
    out = function(*args)
    return [np.array(o) for o in (out if isinstance(out, (list, tuple)) else [out])]


@pytest.mark.parametrize("safety_rows", SAFETY_ROWS)
def test_a_loaded_problem_computes_what_the_built_one_does(tmp_path, safety_rows):
    builds = []

    def counting_build(config, neighbours=None):
        builds.append(neighbours)
        return build_problem(config, neighbours)

    config = replace(SMALL, safety_rows=safety_rows)
    built = ProblemBuildCache(counting_build, lambda c, n: (c, n), tmp_path)(config, 1)
    loaded = ProblemBuildCache(counting_build, lambda c, n: (c, n), tmp_path)(config, 1)  # another process's view
    assert builds == [1] and loaded is not built
    rng = np.random.default_rng(0)
    U, P = rng.normal(size=built.layout.num_controls), rng.normal(size=built.layout.size)
    for name in ("residual", "gauss_newton_pieces", "cost", "term_costs", "states", "casadi_cost",
                 "casadi_term_costs", "jacobian", "gauss_newton"):
        for a, b in zip(_outputs(getattr(built, name), U, P), _outputs(getattr(loaded, name), U, P)):
            np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(built.hinge_steps, loaded.hinge_steps)
    np.testing.assert_array_equal(built.hinge_signs, loaded.hinge_signs)


def test_without_a_directory_each_problem_is_built_once_in_the_process():
    builds = []
    cache = ProblemBuildCache(lambda config, neighbours=None: builds.append(neighbours) or object(),
                              lambda c, n: (c, n), None)
    assert cache(SMALL, 1) is cache(SMALL, 1) and cache(SMALL, None) is not cache(SMALL, 1)
    assert builds == [1, None]


def test_the_fields_left_out_of_the_key_do_not_change_the_problem():
    """conftest's key leaves out the fields build_problem does not read: changing them all gives
    the same Functions, serialised byte for byte."""
    from planner.config import SAFETY_DIPP_CLOSEST_AHEAD, CostWeights, SolverSettings
    from tests.conftest import NOT_IN_THE_PROBLEM

    other = replace(SMALL, solver=SolverSettings(max_iterations=3), weights=CostWeights(speed=7.0),
                    max_neighbours=3, neighbour_capacities=(2,), safety_selection=SAFETY_DIPP_CLOSEST_AHEAD,
                    dipp_corridor_half_width=SMALL.dipp_corridor_half_width + 1.0, mode="contingency")
    assert {f for f in NOT_IN_THE_PROBLEM if getattr(other, f) != getattr(SMALL, f)} == set(NOT_IN_THE_PROBLEM) - {
        "contingency"}
    a, b = build_problem(SMALL, 1), build_problem(other, 1)
    for name in ("residual", "gauss_newton_pieces", "cost", "term_costs", "states", "casadi_cost", "casadi_term_costs"):
        assert getattr(a, name).serialize() == getattr(b, name).serialize(), name
