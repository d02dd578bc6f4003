"""`pioformer bench loop --planner-config`: the overrides are checked before any build, and reach the policy's planner."""
import argparse

import pytest

from sim.bench import loop
from sim.errors import PlannerOverrideError
from sim.loop.runner import build_policy_with_overrides, read_planner_overrides


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    loop.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_a_bad_override_fails_naming_the_field_before_any_build():
    with pytest.raises(PlannerOverrideError, match="safety_rows='sympy'"):
        loop.main(_args("--planner-config", '{"safety_rows": "sympy"}', "--steps", "1"))


def test_the_overrides_reach_the_policys_planner():
    small = '"max_neighbours": 2, "neighbour_capacities": [1, 1, 2]'  # a planner built in a second
    policy = build_policy_with_overrides("cv-planner", read_planner_overrides('{"safety_rows": "casadi", %s}' % small))
    assert policy.planner.config.safety_rows == "casadi" and policy.planner.config.max_neighbours == 2
    default = build_policy_with_overrides("cv-planner", read_planner_overrides("{%s}" % small))
    assert default.planner.config.safety_rows == "numpy"
