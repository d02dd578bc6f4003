"""The open-loop planning check (paper Sec. 5.4.3) on a hand-built sample, real planner."""
import numpy as np
import pytest

from predictor.baselines import ConstantVelocityPredictor
from predictor.sample import HISTORY_STEPS, TOTAL_STEPS, validate_sample
from sim.evaluation.open_loop_planning import evaluate_sample, reference_from_segments, summarise


def _road(length=400.0, seg=2.0, lanes=(0.0, 4.0), speed=20.0):
    xs = np.arange(-50.0, length, seg)
    start = np.concatenate([np.stack([xs, np.full_like(xs, y)], 1) for y in lanes])
    vec = np.tile([seg, 0.0], (len(start), 1))
    attr = np.zeros((len(start), 5), np.float32)
    attr[:, 3] = speed
    return start.astype(np.float32), vec.astype(np.float32), attr


def _sample(lead_gap=30.0, speed=20.0):
    t = (np.arange(TOTAL_STEPS) - (HISTORY_STEPS - 1)) * 0.1
    focal = np.stack([speed * t, 0 * t], 1)
    lead = np.stack([lead_gap + speed * t, 0 * t], 1)
    beside = np.stack([5.0 + speed * t, 4.0 + 0 * t], 1)
    start, vec, attr = _road(speed=speed)
    s = {"agent_pos": np.stack([focal, lead, beside]).astype(np.float32),
         "agent_heading": np.zeros((3, TOTAL_STEPS), np.float32), "agent_valid": np.ones((3, TOTAL_STEPS), bool),
         "agent_size": np.full((3, 2), [5.0, 2.0], np.float32), "agent_type": np.zeros(3, np.int64),
         "agent_id": np.arange(3), "focal": np.int64(0), "ego": np.int64(-1), "lane_start": start,
         "lane_vec": vec, "lane_attr": attr, "level": np.int64(0), "scene": "test", "seed": np.int64(0), "t0": np.int64(0)}
    validate_sample(s)
    return s


def test_reference_line_follows_the_vehicles_lane():
    start, vec, attr = _road()
    ref = reference_from_segments(start, vec, attr, np.array([10.3, 3.6]), 0.0, None, 100.0)
    assert ref is not None
    points, speed = ref
    assert np.allclose(points[:, 1], 4.0) and points[-1, 0] >= 110.0 and points[0, 0] <= 10.3
    assert np.all(np.diff(points[:, 0]) > 0) and np.all(speed == 20.0)
    # Facing the wrong way or far from any lane: no reference line.
    assert reference_from_segments(start, vec, attr, np.array([10.0, 0.0]), np.pi, None, 100.0) is None
    assert reference_from_segments(start, vec, attr, np.array([10.0, 20.0]), 0.0, None, 100.0) is None


@pytest.fixture(scope="module")
def planner():
    from planner import Planner, PlannerConfig

    return Planner(PlannerConfig())


def test_plan_follows_the_true_future_when_traffic_flows(planner):
    row = evaluate_sample(_sample(), ConstantVelocityPredictor(), planner)
    assert row["top_fde_m"] == pytest.approx(0.0, abs=1e-3)  # constant velocity is exact here
    assert row["plan_fde_m"] < 3.0  # at the speed limit, in lane: the plan stays near the truth
    assert row["plan_min_distance_m"] > 0 and not row["plan_conflict"]
    summary = summarise([row])
    assert summary["samples"] == 1 and summary["plan_conflict"]["value"] == 0.0
