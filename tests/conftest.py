"""Shared test set-up: headless rendering, a fixed small thread count, deterministic torch, an
empty planner library cache (so no test silently runs a compiled library a developer built), and
each planner problem built once per test process."""
import functools
import os
import tempfile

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


@pytest.fixture(autouse=True, scope="session")
def one_planner_problem_build_per_config():
    """Every Planner builds its CasADi problems (seconds each); the tests build dozens of planners
    with the same few configurations. Within one test process each (config, neighbour slots)
    problem is built once and its Functions shared: they are pure, and every Planner still gets
    its own solver and warm starts. Tests of build_problem itself import it from
    planner.residuals and are unaffected."""
    import planner.planner as planner_module
    from planner.residuals import build_problem

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(planner_module, "build_problem", functools.lru_cache(maxsize=None)(build_problem))
        yield
