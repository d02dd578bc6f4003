"""The recording of plan() inputs (planner/bench_inputs.py) and the replay benchmark's summary
(planner/bench_replay.py): a file round trip without pickle, the recorded configuration rebuilt,
and the statistics and targets of a pass's rows; pure numpy, no problem build."""
from dataclasses import asdict, replace

import numpy as np
import pytest

from planner import PlannerConfig, PlanningInput
from planner.bench_inputs import InputRecording, config_from_dict
from planner.bench_replay import summarise
from planner.config import MODE_CONTINGENCY
from planner.errors import PlannerInputError


def _input(rng: np.random.Generator, neighbours: int, optional: bool, speed_limit) -> PlanningInput:
    return PlanningInput(
        ego_state=rng.normal(size=4), ego_size=(4.5, 1.9), reference_line=rng.normal(size=(12, 2)),
        speed_limit=speed_limit, neighbour_traj=rng.normal(size=(neighbours, 6, 30, 2)),
        neighbour_probs=np.full((neighbours, 6), 1 / 6), neighbour_size=np.full((neighbours, 2), 2.0),
        initial_traj=rng.normal(size=(30, 2)) if optional else None,
        previous_control=np.array([0.3, -0.01]) if optional else None,
        neighbour_heading=rng.normal(size=neighbours) if optional else None)


def _assert_same(a: PlanningInput, b: PlanningInput) -> None:
    for name in ("ego_state", "reference_line", "neighbour_traj", "neighbour_probs", "neighbour_size",
                 "initial_traj", "previous_control", "neighbour_heading", "speed_limit"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
    assert a.ego_size == b.ego_size


def test_a_recording_reads_back_call_for_call_without_pickle(tmp_path):
    rng = np.random.default_rng(0)
    recording = InputRecording(policy="pioformer-planner", config=asdict(PlannerConfig()))
    recording.start_episode("highway-30")
    first = _input(rng, 3, True, 25.0)
    recording.add(first, "default")
    recording.add(_input(rng, 0, False, np.linspace(20, 30, 12)), "1|2|0")
    recording.start_episode("intersection")
    recording.add(_input(rng, 1, True, 13.9), "default")
    first.ego_state[:] = 0.0  # the recording holds copies
    path = tmp_path / "inputs.npz"
    recording.save(str(path))
    with np.load(path, allow_pickle=False) as data:  # readable without pickle
        assert "meta" in data.files
    back = InputRecording.load(str(path))
    assert back.policy == "pioformer-planner" and back.episodes == 2
    assert [(c.episode, c.key, c.scene) for c in back.calls] == [
        (0, "default", "highway-30"), (0, "1|2|0", "highway-30"), (1, "default", "intersection")]
    for a, b in zip(recording.calls, back.calls):
        _assert_same(a.inp, b.inp)
    assert isinstance(back.calls[0].inp.speed_limit, float)
    assert back.planner_config() == PlannerConfig()


def test_the_recorded_configuration_is_rebuilt_field_for_field():
    config = replace(PlannerConfig(), mode=MODE_CONTINGENCY, neighbour_capacities=(2, 5),
                     contingency=replace(PlannerConfig().contingency, scenarios=3))
    assert config_from_dict(asdict(config)) == config
    with pytest.raises(PlannerInputError, match="'no_such_field' is not a field of PlannerConfig"):
        config_from_dict({"no_such_field": 1})


def test_a_file_that_is_not_a_recording_is_refused_by_name(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(2))
    with pytest.raises(PlannerInputError, match="not a recording of plan\\(\\) inputs"):
        InputRecording.load(str(path))


def test_summary_gives_medians_ratios_and_targets():
    n = 20
    rows = {"robust": [0.010] * (n - 3) + [0.050] * 3, "contingency": [0.020] * (n // 2) + [0.080] * (n // 2),
            "tree": [False] * (n // 2) + [True] * (n // 2), "tree_solved": [False] * (n // 2) + [True] * (n // 2),
            "ours_tree": [{"time_s": 0.02, "iterations": 5, "cost": 1.0}] * 4,
            "sqp_tree": [{"time_s": 0.10, "iterations": 9, "cost": 1.0, "status": "Solve_Succeeded"}] * 4,
            "robust_controls": [np.zeros((30, 2))] * n, "contingency_controls": [np.ones((30, 2))] * n}
    out = summarise(rows)
    assert out["robust_plan"]["median_ms"] == 10.0 and out["robust_plan"]["plans"] == n
    assert out["contingency_plan_tree_solved"]["median_ms"] == 80.0
    assert out["contingency_plan_no_tree"]["median_ms"] == 20.0
    assert out["ratios"]["tree_solve_ours_over_sqp_median"] == 0.2
    assert out["targets"] == {"robust_median_le_12ms": True, "robust_p95_le_40ms": False,
                              "contingency_median_le_25ms": False, "tree_solve_le_half_sqp": True}
    assert out["controls_sha256"]["robust"] != out["controls_sha256"]["contingency"]


@pytest.mark.slow
def test_the_replay_times_both_modes_and_the_tree_solves_on_a_small_recording():
    from planner.bench_modes import CLOSED_LOOP_MODE_THRESHOLD, two_futures
    from planner.bench_replay import replay_benchmark
    from planner.conflict_scenarios import scenarios
    from planner.config import SolverSettings

    config = replace(PlannerConfig(solver=SolverSettings(backend="interpreted")),
                     conflicts=replace(PlannerConfig().conflicts, mode_probability_threshold=CLOSED_LOOP_MODE_THRESHOLD))
    recording = InputRecording(policy="scripted", config=asdict(config))
    for sc in scenarios(False)[:2]:  # a lead braking, a stopped car: one neighbour whose two futures split
        recording.start_episode(sc.name)
        state = sc.ego_state()
        for step in range(2):
            recording.add(two_futures(sc.planning_input(state, 0.1 * step)), "default")
    out = replay_benchmark(recording)
    assert out["calls"] == 4 and out["episodes"] == 2
    assert out["robust_plan"]["plans"] == 4 and out["contingency_plan"]["plans"] == 4
    assert set(out["targets"]) >= {"robust_median_le_12ms", "contingency_median_le_25ms"}
    if out["plans_tree_solved_fraction"]:
        assert out["tree_solve_sqp"]["plans"] == out["tree_solve_ours"]["plans"] > 0
    again = replay_benchmark(recording, sqp=False)
    assert again["controls_sha256"] == out["controls_sha256"]  # the same plans every replay


def test_the_ab_benchmark_reads_its_overrides_and_measures_how_far_plans_lie_apart():
    from planner.bench_ab import parse_overrides, plan_differences, summary, with_overrides

    assert parse_overrides(["safety_rows=casadi", "max_neighbours=4", "reproject=False"]) == {
        "safety_rows": "casadi", "max_neighbours": 4, "reproject": False}
    nested = parse_overrides(["solver.backend=compiled", "solver.max_iterations=5"])
    assert nested == {"solver": {"backend": "compiled", "max_iterations": 5}}
    config = with_overrides(PlannerConfig(), nested)
    assert config.solver.backend == "compiled" and config.solver.max_iterations == 5
    assert config.solver.hinge_model == PlannerConfig().solver.hinge_model
    with pytest.raises(ValueError, match="'safety=casadi'.*PlannerConfig field"):
        parse_overrides(["safety=casadi"])
    with pytest.raises(ValueError, match="SECTION.FIELD"):
        parse_overrides(["solver.speed=3"])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse_overrides(["safety_rows"])
    a = [np.zeros((3, 2)), np.ones((3, 2))]
    b = [np.zeros((3, 2)), np.ones((3, 2)) + np.array([[0.0, 0.0], [0.0, 2e-7], [0.0, 0.0]])]
    d = plan_differences(a, b)
    assert d["fraction_bitwise_same"] == 0.5 and d["fraction_within_1e-6"] == 1.0
    assert d["max_control_difference_max"] == pytest.approx(2e-7)
    assert summary([0.001, 0.003], a)["controls_sha256"] == summary([0.002, 0.002], a)["controls_sha256"]
    assert summary([0.001, 0.003], a)["controls_sha256"] != summary([0.001, 0.003], b)["controls_sha256"]
    assert summary([0.001, 0.003], a)["median_ms"] == pytest.approx(2.0)
