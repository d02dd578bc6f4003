"""The CLS progress reference: free flow along the route at the lanes' speed limits (hand-computed
cases), and CLS measured against it on every seed whatever the grid holds."""
import numpy as np
import pytest

from sim.evaluation.progress_reference import FREE_FLOW, free_flow_progress
from sim.evaluation.score import BEST_ON_SEED, MIN_REFERENCE_PROGRESS_M, add_scores, progress_ratio

DT = 0.1
LINE = np.arange(0.0, 1001.0)  # a 1 km route, a point a metre


def test_at_the_limit_from_the_start_it_covers_limit_times_duration():
    assert free_flow_progress(LINE, np.full(LINE.shape, 10.0), 5.0, 10.0, 13.0, DT) == pytest.approx(130.0)


def test_from_rest_it_speeds_up_at_the_comfort_bound():
    # 2.4 m/s^2 from 0 to the 12 m/s limit takes 5 s and 30 m; 3 s more at 12 m/s: 66 m.
    got = free_flow_progress(LINE, np.full(LINE.shape, 12.0), 0.0, 0.0, 8.0, DT, acceleration=2.4)
    assert got == pytest.approx(66.0, abs=1e-6)


def test_it_slows_for_a_lower_limit_ahead_and_drops_to_it_at_once_above_it():
    limit = np.where(LINE < 100.0, 20.0, 5.0)
    # Braking at 4 m/s^2 from 20 to 5 m/s takes 46.875 m, so it brakes from 53.1 m on and passes
    # 100 m at 5 m/s; the step at 100 m is met, never overshot.
    got = free_flow_progress(LINE, limit, 0.0, 20.0, 10.0, DT, deceleration=4.0)
    braking_s, braking_m = 15.0 / 4.0, 46.875
    cruise_s = (100.0 - braking_m) / 20.0
    expected = 100.0 + 5.0 * (10.0 - cruise_s - braking_s)
    assert got == pytest.approx(expected, abs=0.5)
    # 15 m/s where the limit is 5: 5 m/s from the first step on.
    assert free_flow_progress(LINE, np.full(LINE.shape, 5.0), 0.0, 15.0, 2.0, DT) == pytest.approx(10.0)


def test_it_stops_at_the_route_end():
    short = np.arange(0.0, 41.0)
    assert free_flow_progress(short, np.full(short.shape, 10.0), 10.0, 10.0, 13.0, DT) == pytest.approx(30.0)
    assert free_flow_progress(short, np.full(short.shape, 10.0), 40.0, 10.0, 13.0, DT) == 0.0


def _row(policy, seed, progress, reference=None, **extra):
    row = {"scenario": "roundabout", "seed": seed, "policy": policy, "progress_m": progress,
           "at_fault_collision": False, "drivable_area_ok": True, "driving_direction_score": 1.0, "ttc_ok": True,
           "speed_limit_compliance": 1.0, "comfortable": True}
    if reference is not None:
        row["reference_progress_m"] = reference
    return row | extra


def test_cls_progress_is_measured_against_the_seeds_free_flow_whatever_the_grid_holds():
    # idm crashed early on seed 0 (20 m): it no longer lifts the others' ratio; seed 1 has no idm at all.
    rows = add_scores([_row("idm", 0, 20.0, 100.0), _row("cv-planner", 0, 60.0, 100.0),
                       _row("cv-planner", 1, 45.0, 90.0)], reference="idm")
    got = {(r["policy"], r["seed"]): (r["cls_progress_ratio"], r["cls_reference"]) for r in rows}
    assert got == {("idm", 0): (0.2, FREE_FLOW), ("cv-planner", 0): (0.6, FREE_FLOW), ("cv-planner", 1): (0.5, FREE_FLOW)}
    # The same row scores the same alone (the reference does not depend on the grid).
    alone = add_scores([_row("cv-planner", 0, 60.0, 100.0)], reference="idm")[0]
    assert alone["cls"] == next(r for r in rows if (r["policy"], r["seed"]) == ("cv-planner", 0))["cls"]


def test_a_collision_keeps_its_progress_up_to_it_and_the_minimum_reference_is_nuplans_2m():
    crashed = add_scores([_row("cv-planner", 0, 15.0, 100.0, at_fault_collision=True)])[0]
    assert crashed["cls_progress_ratio"] == pytest.approx(0.15) and crashed["cls"] == 0.0
    assert MIN_REFERENCE_PROGRESS_M == 2.0
    assert progress_ratio(0.0, 1.9) == 1.0 and progress_ratio(1.0, 2.0) == 0.5


def test_rows_without_a_free_flow_reference_are_measured_as_before():
    rows = add_scores([_row("idm", 0, 80.0), _row("cv-planner", 0, 40.0), _row("cv-planner", 1, 30.0)], "idm")
    got = {(r["policy"], r["seed"]): (r["cls_progress_ratio"], r["cls_reference"]) for r in rows}
    assert got == {("idm", 0): (1.0, "idm"), ("cv-planner", 0): (0.5, "idm"), ("cv-planner", 1): (1.0, BEST_ON_SEED)}


def test_an_episode_row_carries_its_seeds_free_flow_reference():
    from sim.evaluation.metrics import episode_metrics
    from tests.sim.episode_fixtures import build_log

    # The ego at 10 m/s on a 20 m/s lane; it takes over at step 10 of 51, so 4 s are left: free flow
    # speeds up at 2.4 m/s^2 (to 19.6 m/s, under the limit): 10 x 4 + 2.4 x 4^2 / 2 = 59.2 m.
    t = np.arange(51) * DT
    ego = np.column_stack([10.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 10.0)])
    row = episode_metrics(build_log({0: ego}, warmup_steps=10, speed_limit=20.0))
    assert row["reference_progress_m"] == pytest.approx(59.2, abs=0.05)
    assert row["progress_m"] == pytest.approx(40.0, abs=0.05)
