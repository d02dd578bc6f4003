"""Shared test set-up: headless rendering, a fixed small thread count, deterministic torch, an
empty planner library cache (so no test silently runs a compiled library a developer built),
each planner problem built once per test run, and, with pytest-xdist's worker processes, one
BLAS thread per worker and the test files that build the same problems in the same worker."""
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ["PIOFORMER_SIM_CACHE"] = tempfile.mkdtemp(prefix="pioformer-sim-test-cache-")

try:  # torch is optional for the scenario/planner tests
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

#: Names the directory in which pytest-xdist's workers share their planner problem builds.
SHARED_PROBLEMS_ENV = "PIOFORMER_SIM_TEST_PROBLEMS"


def pytest_configure(config):
    """With worker processes (pytest-xdist's -n, 2 by default: the machine's 2 cores), one BLAS
    thread each: two workers of two threads on two cores wait on each other's spinning threads
    (a scipy test took 8x longer). Set before the workers start, so their numpy starts with it."""
    if config.getoption("numprocesses", default=None):
        os.environ["OMP_NUM_THREADS"] = os.environ["OPENBLAS_NUM_THREADS"] = "1"
        if not hasattr(config, "workerinput"):  # the controller: one directory for the run's workers
            os.environ[SHARED_PROBLEMS_ENV] = tempfile.mkdtemp(prefix="pioformer-sim-test-problems-")
            config.shared_problems_dir = os.environ[SHARED_PROBLEMS_ENV]


def pytest_unconfigure(config):
    """The controller removes the run's shared problem builds (tens of MB each)."""
    directory = getattr(config, "shared_problems_dir", None)
    if directory is not None:
        shutil.rmtree(directory, ignore_errors=True)


#: Test files that build the same planner problems (seconds each), run in one worker process so
#: that each problem is built once: a group name per file; every other file is a group of its own.
SHARED_PROBLEM_BUILDS = {
    "tests/planner/test_planner.py": "default-planner-config",
    "tests/planner/test_planner_behaviour.py": "default-planner-config",
    "tests/sim/evaluation/test_episode_open_loop_planning.py": "default-planner-config",
    "tests/sim/loop/test_episode.py": "closed-loop-policies",
    "tests/sim/loop/test_takeover.py": "closed-loop-policies",
    "tests/sim/cli/test_run.py": "closed-loop-policies",
    "tests/sim/loop/test_policy_registry.py": "closed-loop-policies",
    "tests/sim/evaluation/test_experiment_file.py": "closed-loop-policies",
}


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist's --dist loadgroup: each file in one worker (its module fixtures built
    once), the files of SHARED_PROBLEM_BUILDS by group."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    root = config.rootpath
    for item in items:
        path = item.path.relative_to(root).as_posix() if item.path.is_relative_to(root) else str(item.path)
        item.add_marker(pytest.mark.xdist_group(SHARED_PROBLEM_BUILDS.get(path, path)))


#: PlannerConfig fields the symbolic problem is not built from: the solver settings, the cost
#: weights (a parameter block of the problem, planner.residuals.weight_vector), which neighbours
#: fill the slots and how many slots a planner keeps (build_problem is given its slots), and the
#: planner's mode (the contingency tree is a problem of its own, planner/contingency_problem.py).
NOT_IN_THE_PROBLEM = ("solver", "weights", "max_neighbours", "neighbour_capacities", "safety_selection",
                      "dipp_corridor_half_width", "mode", "contingency")


def _problem_key(config, neighbours):
    """What a planner problem is built from: the config less NOT_IN_THE_PROBLEM, and its slots."""
    from dataclasses import replace

    from planner.config import PlannerConfig

    defaults = PlannerConfig()
    slots = config.max_neighbours if neighbours is None else neighbours
    return replace(config, **{name: getattr(defaults, name) for name in NOT_IN_THE_PROBLEM}), slots


@pytest.fixture(autouse=True, scope="session")
def one_planner_problem_build_per_config():
    """Every Planner builds its CasADi problems (seconds each); the tests build dozens of planners
    with a few problem configurations. Each (problem configuration, neighbour slots) is built once
    per test run (tests/problem_build_cache.py: under pytest-xdist the worker processes share the
    builds through files) and its Functions shared: they are pure, and every Planner still gets its
    own solver settings, weights and warm starts. The planner modules that call build_problem get
    the shared builds; tests of build_problem itself import it from planner.residuals and are
    unaffected."""
    import sys

    import planner  # noqa: F401 - loads the modules that build problems
    from planner.residuals import build_problem
    from tests.problem_build_cache import ProblemBuildCache

    shared = os.environ.get(SHARED_PROBLEMS_ENV) if os.environ.get("PYTEST_XDIST_WORKER") else None
    shared_build_problem = ProblemBuildCache(build_problem, _problem_key, None if shared is None else Path(shared))

    callers = [m for name, m in list(sys.modules.items())
               if (name == "planner" or name.startswith("planner.")) and name != "planner.residuals"
               and getattr(m, "build_problem", None) is build_problem]
    assert callers, "no planner module calls planner.residuals.build_problem: update this fixture"
    with pytest.MonkeyPatch.context() as patch:
        for module in callers:
            patch.setattr(module, "build_problem", shared_build_problem)
        yield
