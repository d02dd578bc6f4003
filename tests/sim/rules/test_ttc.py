"""nuPlan's TTC rule on hand-computed closing cases: the metrics' sampled projection and its agent set."""
import numpy as np
import pytest

from sim.rules import ttc

SIZE = np.array([5.0, 2.0])


def test_ttc_of_a_stopped_car_ahead_on_the_sampled_grid():
    # 20 m/s towards a stopped car 30 m ahead: the 25 m bumper gap closes in 1.25 s -> 1.3 s on the 0.1 s grid.
    ego = np.array([0.0, 0.0, 0.0, 20.0])
    others = np.array([[30.0, 0.0, 0.0, 0.0]])
    # nuPlan's grid: np.arange(0.1, 3.0, 0.1) = 0.1 .. 2.9 s, 29 times.
    times = ttc.projection_times()
    assert len(times) == 29 and times[0] == pytest.approx(0.1) and times[-1] == pytest.approx(2.9)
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
    # Head-on 200 m away at 30 + 10 m/s: 195 m of bumper gap closes in 4.9 s, beyond the 2.9 s grid.
    far = np.array([[200.0, 0.0, np.pi, 30.0]])
    assert ttc.time_to_collision_at(moving, SIZE, far, sizes, times) == np.inf
    assert ttc.time_to_collision_at(moving, SIZE, np.zeros((0, 4)), np.zeros((0, 2)), times) == np.inf


def test_nuplans_agent_set_ahead_and_lateral_while_changing_lanes_or_in_a_junction():
    # Ego east at 10 m/s, rear axle at (-2.5, 0). A car at (6, 2.2) driving south-west into the ego's
    # path: from the rear axle atan(2.2 / 8.5) = 14.5 deg, ahead: counted always.
    ego, times, sizes = np.array([0.0, 0.0, 0.0, 10.0]), ttc.projection_times(), np.array([SIZE])
    cutting_in = np.array([[6.0, 2.2, -np.pi / 4, 6.0]])
    assert ttc.ttc_agents(ego, SIZE, cutting_in, lateral_too=False).tolist() == [True]
    assert ttc.time_to_collision_at(ego, SIZE, cutting_in, sizes, times) < np.inf
    # A car alongside at (0, 4), heading -30 deg at 10 m/s (towards the ego at 5 m/s sideways):
    # atan(4 / 2.5) = 58 deg from the rear axle, neither ahead nor behind. Counted only while the ego
    # changes lanes or is in a junction; its lowest corner (4 - 2.5 sin 30 - 1 cos 30 = 1.88) then
    # reaches the ego's side (y = 1) after 0.88 / 5 = 0.18 s -> 0.2 s on the grid.
    alongside = np.array([[0.0, 4.0, -np.pi / 6, 10.0]])
    assert ttc.ttc_agents(ego, SIZE, alongside, lateral_too=False).tolist() == [False]
    assert ttc.time_to_collision_at(ego, SIZE, alongside, sizes, times) == np.inf
    assert ttc.ttc_agents(ego, SIZE, alongside, lateral_too=True).tolist() == [True]
    assert ttc.time_to_collision_at(ego, SIZE, alongside, sizes, times, lateral_too=True) == pytest.approx(0.2)
    # Behind (beyond 150 deg from the rear axle) never counts, lateral or not.
    behind = np.array([[-12.0, 1.0, 0.0, 20.0]])  # (-9.5, 1): 174 deg
    assert ttc.ttc_agents(ego, SIZE, behind, lateral_too=True).tolist() == [False]
