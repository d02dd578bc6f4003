"""nuPlan's collision rules on hand-built contacts: the type table in its order, fault, energy,
and the at-fault overlaps of forecast trajectories."""
import numpy as np
import pytest

from sim.rules import collisions as rules

SIZE = np.array([5.0, 2.0])
MOVING = np.array([0.0, 0.0, 0.0, 10.0])  # x, y, psi, v


def test_collision_type_order_and_fault_table():
    assert rules.collision_type(np.array([0.0, 0.0, 0.0, 0.04]), MOVING, SIZE, SIZE) == rules.STOPPED_EGO
    # Ego stopped beats other stopped; a reversing other (negative speed) is not stopped.
    assert rules.collision_type(np.array([0.0, 0.0, 0.0, 0.0]), np.zeros(4), SIZE, SIZE) == rules.STOPPED_EGO
    assert rules.collision_type(MOVING, np.array([4.0, 0.0, 0.0, 0.05]), SIZE, SIZE) == rules.STOPPED_TRACK
    assert rules.collision_type(MOVING, np.array([4.0, 0.0, 0.0, -3.0]), SIZE, SIZE) == rules.ACTIVE_FRONT
    # The other's centre 2.6 m behind the ego's: behind highway-env's rear axle (half a length, 2.5 m).
    assert rules.collision_type(MOVING, np.array([-2.6, 1.5, 0.0, 12.0]), SIZE, SIZE) == rules.ACTIVE_REAR
    # Alongside, 1.9 m to the side and 1 m back: touches the ego's side, not its front edge.
    assert rules.collision_type(MOVING, np.array([-1.0, 1.9, 0.0, 12.0]), SIZE, SIZE) == rules.ACTIVE_LATERAL
    assert rules.at_fault(rules.ACTIVE_LATERAL, straddling=False, off_drivable=True) is True
    assert rules.at_fault(rules.ACTIVE_LATERAL, straddling=False, off_drivable=False) is False
    assert rules.at_fault(rules.STOPPED_EGO, straddling=True, off_drivable=True) is False
    assert rules.at_fault(rules.STOPPED_TRACK, straddling=False, off_drivable=False) is True
    with pytest.raises(ValueError, match="collision type 'side' is unknown"):
        rules.at_fault("side", False, False)


def test_longitudinal_offset_and_rear_axle():
    # Heading 90 degrees (along +y): a point at (0, -3) is 3 m behind.
    assert rules.longitudinal_offset(np.array([0.0, -3.0]), np.pi / 2) == pytest.approx(-3.0)
    assert bool(rules.behind_rear_axle(-3.0, 2.5)) and not bool(rules.behind_rear_axle(-2.5, 2.5))
    assert rules.is_stopped(np.array([0.05, -0.05, 0.051])).tolist() == [True, True, False]


def test_delta_v_is_the_mass_weighted_closing_speed():
    # Equal masses: half the relative speed; head-on 10 and 10 m/s close at 20 m/s.
    assert rules.ego_delta_v(np.array([0, 0, 0.0, 20.0]), np.array([0, 0, 0.0, 10.0])) == pytest.approx(5.0)
    assert rules.ego_delta_v(np.array([0, 0, 0.0, 10.0]), np.array([0, 0, np.pi, 10.0])) == pytest.approx(10.0)
    # At right angles: sqrt(3^2 + 4^2) / 2.
    assert rules.ego_delta_v(np.array([0, 0, 0.0, 3.0]), np.array([0, 0, np.pi / 2, 4.0])) == pytest.approx(2.5)


def test_at_fault_overlaps_blames_the_moving_ego_not_a_hit_from_behind():
    # Two ego proposals over 2 steps along +x at 10 m/s: the first ends 3 m behind a car at x = 8
    # (bumpers overlapping by 2 m at its last step), the second stopped at x = 0.
    ego_xy = np.array([[[0.0, 0.0], [5.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])  # [P 2, S 2, 2]
    ego_psi = np.zeros((2, 2))
    ego_v = np.array([[10.0, 10.0], [0.0, 0.0]])
    ahead = np.array([[8.0, 0.0], [8.0, 0.0]])  # [S, 2]
    behind = np.array([[-8.0, 0.0], [-3.0, 0.0]])  # reaches the second proposal's rear at its last step
    agent_xy = np.stack([ahead, behind])[:, None]  # [M 2, K 1, S 2, 2]
    agent_psi = np.zeros((2, 1, 2))
    out = rules.at_fault_overlaps(ego_xy, ego_psi, ego_v, (5.0, 2.0), agent_xy, agent_psi, np.array([SIZE, SIZE]))
    assert out.shape == (2, 2, 1, 2)
    assert out[0, 0, 0].tolist() == [False, True]  # the moving ego runs into the car ahead
    assert not out[0, 1].any()  # the car behind never reaches the moving ego
    assert not out[1].any()  # the stopped ego is never at fault, though hit from behind
    empty = rules.at_fault_overlaps(ego_xy, ego_psi, ego_v, (5.0, 2.0), np.zeros((0, 1, 2, 2)), np.zeros((0, 1, 2)),
                                    np.zeros((0, 2)))
    assert empty.shape == (2, 0, 1, 2)
