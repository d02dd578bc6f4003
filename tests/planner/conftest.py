"""Planner test fixtures: the closed loop's planner configuration, and planners built once per session
(each build takes seconds)."""
import pytest

from planner import Planner, PlannerConfig, SolverSettings


def _closed_loop_planner_config():
    """The closed loop's PlannerConfig (defaults + sim's CLOSED_LOOP_PLANNER_OVERRIDES): one import to change."""
    try:
        from sim.loop.policies.closed_loop_config import planner_config
    except ImportError:
        from sim.policies import planner_config
    return planner_config()


@pytest.fixture(scope="session")
def closed_loop_config():
    return _closed_loop_planner_config()


@pytest.fixture(scope="session")
def default_config_planner():
    """Planner(PlannerConfig()) with the interpreted Functions (no compiled library is ever used in tests)."""
    return Planner(PlannerConfig(solver=SolverSettings(backend="interpreted")))


@pytest.fixture(scope="session")
def closed_loop_planner(closed_loop_config):
    from dataclasses import replace

    return Planner(replace(closed_loop_config, solver=replace(closed_loop_config.solver, backend="interpreted")))
