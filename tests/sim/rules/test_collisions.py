"""nuPlan's collision rules on hand-built contacts: the type table in its order, fault, energy,
and nuPlan's angles from the rear axle."""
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
    # nuPlan's is_agent_behind, from highway-env's rear axle (half a length, 2.5 m, behind the centre,
    # at x = -2.5): a centre at (-6, 0.5) is at atan2(0.5, -3.5) = 171.9 degrees, behind (> 150).
    assert rules.collision_type(MOVING, np.array([-6.0, 0.5, 0.0, 12.0]), SIZE, SIZE) == rules.ACTIVE_REAR
    # The old half-plane rule called a centre 2.6 m behind the ego's centre (0.1 m behind the rear
    # axle) a rear collision; from the rear axle (-2.6, 1.5) is at atan2(1.5, -0.1) = 93.8 degrees:
    # beside, not behind. Its box (x -5.1..-0.1, y 0.5..2.5) misses the front edge: lateral.
    assert rules.collision_type(MOVING, np.array([-2.6, 1.5, 0.0, 12.0]), SIZE, SIZE) == rules.ACTIVE_LATERAL
    # (-4, 1.9) seen from the rear axle: atan2(1.9, -1.5) = 128.3 degrees < 150, so a side touch too.
    assert rules.collision_type(MOVING, np.array([-4.0, 1.9, 0.0, 12.0]), SIZE, SIZE) == rules.ACTIVE_LATERAL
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


def test_nuplans_ahead_and_behind_angles_from_the_rear_axle():
    # Ego at the origin heading east, its rear axle 2.5 m behind the centre, at (-2.5, 0).
    axle = rules.rear_axle_xy(np.zeros(2), 0.0, 2.5)
    assert axle.tolist() == [-2.5, 0.0]
    others = np.array([[10.0, 5.0],   # (12.5, 5) from the axle: atan(5 / 12.5) = 21.8 deg -> ahead
                       [10.0, 8.0],   # atan(8 / 12.5) = 32.6 deg -> neither
                       [-10.0, 3.0],  # (-7.5, 3): 180 - 21.8 = 158.2 deg -> behind
                       [-10.0, 5.0],  # (-7.5, 5): 180 - 33.7 = 146.3 deg -> neither
                       [-2.5, 0.0]])  # on the axle: nuPlan's angle is undefined, neither
    np.testing.assert_allclose(np.degrees(rules.agent_relative_angle(axle, 0.0, others[:4])),
                               [21.801, 32.619, 158.199, 146.310], atol=1e-3)
    assert rules.is_agent_ahead(axle, 0.0, others).tolist() == [True, False, False, False, False]
    assert rules.is_agent_behind(axle, 0.0, others).tolist() == [False, False, True, False, False]
    # Heading north (90 deg), the rear axle at (0, -2.5): (1, 5) is atan(1 / 7.5) = 7.6 deg off, ahead.
    north = rules.rear_axle_xy(np.zeros(2), np.pi / 2, 2.5)
    np.testing.assert_allclose(north, [0.0, -2.5], atol=1e-12)
    assert bool(rules.is_agent_ahead(north, np.pi / 2, np.array([1.0, 5.0])))
    # Batched over proposals and steps [P, S]: the axle is found per state.
    assert rules.rear_axle_xy(np.zeros((2, 3, 2)), np.zeros((2, 3)), 1.0).shape == (2, 3, 2)
