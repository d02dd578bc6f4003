"""The optional compiled backend: cache keys, backend choice, and (slow) compiled == interpreted."""
import numpy as np
import pytest

from planner import Planner, PlannerConfig, SolverSettings
from planner.compiled import (cached_library, compile_functions, find_compiler, generate_code,
                              with_compiled_functions)
from planner.config import CostWeights
from planner.random_inputs import random_input
from planner.residuals import build_problem

#: A problem small enough to compile in about a second (the default one takes minutes).
TINY = dict(horizon_steps=30, max_neighbours=1, num_modes=2)


def test_one_library_serves_every_weighting_but_not_another_problem_size():
    base = generate_code(build_problem(PlannerConfig(**TINY)), "gcc")
    reweighted = generate_code(build_problem(PlannerConfig(**TINY, weights=CostWeights(safety=3.0, jerk=2.0))), "gcc")
    bigger = generate_code(build_problem(PlannerConfig(**{**TINY, "max_neighbours": 2})), "gcc")
    assert base == reweighted  # the weights are parameters, not constants baked into the code
    assert bigger.key != base.key
    assert generate_code(build_problem(PlannerConfig(**TINY)), "clang").key != base.key


def test_auto_without_a_cached_library_interprets_and_never_compiles(tmp_path):
    cfg = PlannerConfig(**TINY, solver=SolverSettings(backend="auto", cache_dir=str(tmp_path)))
    planner = Planner(cfg)
    assert planner.backend == "interpreted" and planner.library is None
    assert cached_library(planner.problem, tmp_path) is None
    assert list(tmp_path.iterdir()) == []


def test_unknown_backend_is_rejected():
    with pytest.raises(ValueError, match="solver.backend"):
        PlannerConfig(solver=SolverSettings(backend="jit"))


@pytest.mark.slow
@pytest.mark.skipif(find_compiler() is None, reason="no C compiler")
def test_compiled_functions_equal_interpreted_and_plan_the_same(tmp_path):
    problem = build_problem(PlannerConfig(**TINY))
    library, seconds = compile_functions(problem, tmp_path)
    assert seconds > 0 and compile_functions(problem, tmp_path) == (library, 0.0)  # cached the second time
    compiled = with_compiled_functions(problem, library)
    rng = np.random.default_rng(0)
    auto = Planner(PlannerConfig(**TINY, solver=SolverSettings(cache_dir=str(tmp_path))))
    plain = Planner(PlannerConfig(**TINY, solver=SolverSettings(backend="interpreted")))
    assert auto.backend == "compiled" and plain.backend == "interpreted"
    for curved in (False, True):
        inp = random_input(rng, curved=curved, neighbours=1, modes=2)
        inst = plain.build_instance(inp)
        u = inst.initial.reshape(-1)
        for a, b in zip(problem.gauss_newton_pieces(u, inst.params), compiled.gauss_newton_pieces(u, inst.params)):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-12)
        p_auto, p_plain = auto.plan(inp), plain.plan(inp)
        np.testing.assert_allclose(p_auto.controls, p_plain.controls, atol=1e-9)
        assert p_auto.status == p_plain.status


def test_planner_compile_builds_every_layout_the_planner_solves_on(monkeypatch, capsys):
    """Each slot layout and each pair layout (the robust plan's), without compiling here."""
    import argparse

    import planner.compiled as compiled
    from planner.neighbour_pairs import pair_capacities

    built = []
    monkeypatch.setattr(compiled, "compile_functions",
                        lambda problem, cache: (built.append(problem.layout), ("lib.so", 0.0))[1])
    assert compiled.main(argparse.Namespace(cache_dir=None, max_neighbours=2)) == 0
    cfg = PlannerConfig(max_neighbours=2)
    assert [(lay.neighbours, lay.modes) for lay in built] == (
        [(slots, cfg.num_modes) for slots in cfg.problem_sizes] + [(pairs, 1) for pairs in pair_capacities(cfg)])
    assert '"pairs"' in capsys.readouterr().out
