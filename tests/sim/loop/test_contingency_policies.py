"""The contingency policies: registered and resolvable, oracle-in-modes' mode replacement on
hand-made arrays, what a contingency step records and how an episode row counts it, the
contingency experiment file; and (slow) one short episode of each on a highway scene."""
from types import SimpleNamespace

import numpy as np
import pytest

from predictor.prediction import Prediction
from sim.evaluation.experiment_file import load_experiment
from sim.evaluation.metrics import contingency_statistics
from sim.loop.policies.oracle_in_modes import nearest_mode, replace_nearest_modes
from sim.loop.policies.planner_based import CONTINGENCY_EVENT, contingency_event
from sim.loop.policies.registry import parse_policies, policy_entry

CONTINGENCY_POLICIES = ("pioformer-contingency", "ctn-contingency", "oracle-in-modes")
#: The policies of the contingency grid (results/contingency-grid/grid.sh).
GRID_POLICIES = ("pioformer-contingency", "ctn-contingency", "pioformer-planner", "cv-planner", "oracle-planner",
                 "oracle-in-modes", "pdm-closed", "idm")
EXPERIMENT = "sim/evaluation/experiments/contingency.toml"


def test_the_three_policies_are_registered_with_descriptions_and_their_predictors():
    entries = parse_policies(",".join(CONTINGENCY_POLICIES))
    assert [e.name for e in entries] == list(CONTINGENCY_POLICIES)
    assert all(len(e.description) > 20 for e in entries)
    assert policy_entry("pioformer-contingency").predictors == ("pioformer",)
    assert policy_entry("ctn-contingency").predictors == ("ctn",)
    assert policy_entry("oracle-in-modes").predictors == ("pioformer",)


def test_the_contingency_config_is_the_closed_loop_one_in_contingency_mode():
    from planner.config import MODE_CONTINGENCY, MODE_ROBUST
    from sim.loop.policies.closed_loop_config import contingency_planner_config, planner_config

    robust = planner_config({"max_neighbours": 6})
    tree = contingency_planner_config(robust)
    assert robust.mode == MODE_ROBUST and tree.mode == MODE_CONTINGENCY
    assert tree.max_neighbours == 6 and tree.weights == robust.weights and tree.acceleration_range == (-4.0, 2.0)


def _lines(ys, steps=4):
    """[K, T, 2] straight modes along x at lateral offsets `ys`."""
    x = np.arange(1, steps + 1, dtype=np.float64)
    return np.stack([np.stack([x, np.full(steps, y)], -1) for y in ys])


def test_nearest_mode_is_the_smallest_ade_not_the_smallest_final_error():
    truth = _lines([0.0])[0]
    near_all_along = _lines([0.5])[0]
    far_but_ends_on_truth = _lines([3.0])[0]
    far_but_ends_on_truth[-1] = truth[-1]  # ADE 2.25, FDE 0; the other: ADE 0.5, FDE 0.5
    assert nearest_mode(np.stack([far_but_ends_on_truth, near_all_along]), truth) == 1
    with pytest.raises(ValueError, match="same T"):
        nearest_mode(_lines([0.0, 1.0]), truth[:3])


def test_replace_nearest_modes_replaces_exactly_that_mode_and_keeps_the_probabilities():
    modes = np.stack([_lines([4.0, -1.0, 2.0]), _lines([0.0, 5.0, 9.0]), _lines([1.0, 2.0, 3.0])])  # [3, 3, 4, 2]
    probs = np.array([[0.5, 0.3, 0.2], [0.1, 0.6, 0.3], [0.2, 0.2, 0.6]])
    truth = np.stack([_lines([-1.2]), _lines([4.0]), _lines([0.0])])  # [3, 1, 4, 2]
    pred = Prediction(traj=modes.astype(np.float32), probs=probs.astype(np.float32), predicted=np.array([True] * 3))
    oracle = Prediction(traj=truth, probs=np.ones((3, 1)), predicted=np.array([True, True, False]))
    out, replaced = replace_nearest_modes(pred, oracle, ego_row=0)
    # row 0 is the ego (kept), row 1: mode 1 (y = 5) is nearest y = 4, row 2: the oracle has no forecast
    assert replaced.tolist() == [-1, 1, -1]
    expected = modes.copy()
    expected[1, 1] = truth[1, 0]
    np.testing.assert_array_equal(out.traj, expected.astype(np.float32))
    np.testing.assert_array_equal(out.probs, probs.astype(np.float32))
    np.testing.assert_array_equal(out.predicted, pred.predicted)
    assert out.traj.dtype == np.float32 and pred.traj[1, 1, 0, 1] == 5.0  # the input is not changed
    out, replaced = replace_nearest_modes(pred, oracle, ego_row=2)
    assert replaced.tolist() == [1, 1, -1]  # row 0: mode 1 (y = -1) nearest y = -1.2


def _plan(covered=None, fallback=None, reason=None, assignments=((0, 1), (1, 1), (0, 1), (0, 1)), hard=()):
    tree = None
    if covered is not None:
        scenarios = SimpleNamespace(covered=covered, neighbours=np.array([3, 5]), assignments=np.array(assignments))
        tree = SimpleNamespace(scenarios=scenarios, hard_braking_branches=hard)
    return SimpleNamespace(contingency=tree, fallback=fallback, fallback_reason=reason)


def test_a_contingency_step_records_what_its_tree_covered_or_that_it_fell_back():
    kind, fields = contingency_event(_plan(0.83, hard=(2,)), "robust_plan")
    assert kind == CONTINGENCY_EVENT
    assert fields == {"tree": True, "covered": 0.83, "branched": 2, "scenarios": 2, "hard_braking_branches": 1}
    assert contingency_event(_plan(fallback="robust_plan"), "robust_plan") == (
        CONTINGENCY_EVENT, {"tree": False, "fallback": "robust_plan"})
    assert contingency_event(_plan(), "robust_plan") is None  # nothing to branch on: the robust plan, no tree
    # the robust plan itself fell back: after a failed tree (its reasons first) or with no tree at all
    assert contingency_event(_plan(fallback="lowest_impact", reason="contingency warm: branch 0 overlaps ..."),
                             "robust_plan") == (CONTINGENCY_EVENT, {"tree": False, "fallback": "lowest_impact"})
    assert contingency_event(_plan(fallback="emergency_stop", reason="every start overlaps"), "robust_plan") is None


def test_an_episode_row_counts_the_trees_their_covered_probability_and_their_fallbacks():
    events = [{"step": 20, "kind": CONTINGENCY_EVENT, "tree": True, "covered": 0.9},
              {"step": 21, "kind": "planner_fallback", "fallback": "robust_plan"},
              {"step": 21, "kind": CONTINGENCY_EVENT, "tree": False, "fallback": "robust_plan"},
              {"step": 22, "kind": CONTINGENCY_EVENT, "tree": True, "covered": 0.6}]
    assert contingency_statistics(events) == {"contingency_steps": 2, "contingency_covered_mean": pytest.approx(0.75),
                                              "contingency_robust_fallbacks": 1}
    assert contingency_statistics([]) == {"contingency_steps": 0, "contingency_covered_mean": None,
                                          "contingency_robust_fallbacks": 0}


def test_the_contingency_experiment_file_names_its_primary_floor_ceiling_and_the_grid():
    experiment = load_experiment(EXPERIMENT)
    assert (experiment.primary, experiment.floor, experiment.ceiling) == ("pioformer-contingency", "cv-planner",
                                                                         "oracle-planner")
    assert set(experiment.policies) == set(GRID_POLICIES)
    assert {t.metric for t in experiment.targets} == {"headroom.ego_collision", "headroom.progress_m", "cls",
                                                      "at_fault_collision", "comfortable"}
    versus = {t.versus for t in experiment.targets if t.metric == "cls"}
    assert versus == {"oracle-planner", "ctn-contingency", "pdm-closed"}


#: Takeover, then 2 s of planned steps: trees, their starts and the warm start all exercised.
SLOW_STEPS = 20


@pytest.mark.slow
@pytest.mark.parametrize("name", CONTINGENCY_POLICIES)
def test_a_short_episode_of_each_contingency_policy_runs_to_its_end(name):
    from scenarios import SCENARIOS
    from sim.evaluation.metrics import episode_metrics
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode
    from sim.loop.policies.registry import build_policy

    log = run_episode(SCENARIOS["highway-dense"], build_policy(name), seed=100000,
                      config=EpisodeConfig(max_steps=TAKEOVER_STEP + SLOW_STEPS))
    m = episode_metrics(log)
    assert m["planned_steps"] >= SLOW_STEPS - 1 and m["solver_errors"] == 0
    # three neighbours conflict from takeover on: a tree every step, each covering a few per cent
    assert 0 < m["contingency_steps"] + m["contingency_robust_fallbacks"] <= m["planned_steps"]
    assert m["contingency_steps"] > 0 and 0.0 < m["contingency_covered_mean"] <= 1.0
    assert not m["ego_collision"] and m["mean_speed_mps"] > 10.0
