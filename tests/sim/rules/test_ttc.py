"""nuPlan's TTC rule on hand-computed closing cases: the metrics' sampled projection and PDM's probes."""
import numpy as np
import pytest

from sim.rules import ttc

SIZE = np.array([5.0, 2.0])


def test_ttc_of_a_stopped_car_ahead_on_the_sampled_grid():
    # 20 m/s towards a stopped car 30 m ahead: the 25 m bumper gap closes in 1.25 s -> 1.3 s on the 0.1 s grid.
    ego = np.array([0.0, 0.0, 0.0, 20.0])
    others = np.array([[30.0, 0.0, 0.0, 0.0]])
    times = ttc.projection_times()
    assert len(times) == 31 and times[-1] == pytest.approx(3.0)
    assert ttc.time_to_collision_at(ego, SIZE, others, np.array([SIZE]), times) == pytest.approx(1.3)
    assert not ttc.ttc_within_bound(0.9) and ttc.ttc_within_bound(1.0)


def test_no_ttc_for_a_stopped_ego_a_car_behind_an_overlapping_one_or_a_far_one():
    times = ttc.projection_times()
    sizes = np.array([SIZE])
    stopped = np.array([0.0, 0.0, 0.0, 0.001])
    assert ttc.time_to_collision_at(stopped, SIZE, np.array([[6.0, 0.0, np.pi, 10.0]]), sizes, times) == np.inf
    moving = np.array([0.0, 0.0, 0.0, 10.0])
    faster_behind = np.array([[-20.0, 0.0, 0.0, 30.0]])
    assert ttc.time_to_collision_at(moving, SIZE, faster_behind, sizes, times) == np.inf
    overlapping = np.array([[3.0, 0.0, 0.0, 0.0]])
    assert ttc.time_to_collision_at(moving, SIZE, overlapping, sizes, times) == np.inf
    far = np.array([[200.0, 0.0, np.pi, 30.0]])  # beyond the relevance radius
    assert ttc.time_to_collision_at(moving, SIZE, far, sizes, times) == np.inf
    assert ttc.time_to_collision_at(moving, SIZE, np.zeros((0, 4)), np.zeros((0, 2)), times) == np.inf


def test_pdm_probes_flag_a_gap_that_closes_within_the_bound():
    # One proposal step at x = 0, 10 m/s; an agent stopped with its centre 12 m ahead (7 m of bumper gap):
    # at 0.95 s the ego's projection has moved 9.5 m, overlapping; 20 m ahead (15 m of gap) it does not.
    ego_xy, ego_psi, ego_v = np.zeros((1, 1, 2)), np.zeros((1, 1)), np.full((1, 1), 10.0)
    near = np.array([[[[12.0, 0.0]]]])  # [M 1, K 1, S 1, 2]
    far = np.array([[[[20.0, 0.0]]]])
    still = np.zeros((1, 1, 1, 2))
    for agent, expected in ((near, True), (far, False)):
        hit = ttc.ttc_violations(ego_xy, ego_psi, ego_v, (5.0, 2.0), agent, np.zeros((1, 1, 1)), np.array([SIZE]), still)
        assert hit.shape == (1, 1, 1) and bool(hit[0, 0, 0]) is expected
