"""highway-env's kinematic bicycle, one step by hand; the numpy, float and CasADi forms agree."""
import math

import casadi as ca
import numpy as np
import pytest

from motion.bicycle import bicycle_rollout, bicycle_step, euler_update, slip_angle, steering_angle

DT, L = 0.1, 5.0


def test_straight_step():
    np.testing.assert_allclose(bicycle_step(np.array([0.0, 0.0, 0.0, 10.0]), 1.0, 0.0, DT, L), [1.0, 0.0, 0.0, 10.1])


def test_step_at_a_slip_angle_of_30_degrees():
    # beta = pi / 6: the velocity 30 degrees off the heading, the yaw rate v sin(beta) / (L / 2) = 2 rad/s.
    steer = steering_angle(math.pi / 6)
    assert float(slip_angle(steer)) == pytest.approx(math.pi / 6)
    step = bicycle_step(np.array([0.0, 0.0, 0.0, 10.0]), 0.0, steer, DT, L)
    np.testing.assert_allclose(step, [10 * math.cos(math.pi / 6) * DT, 10 * 0.5 * DT, 2.0 * DT, 10.0])


def test_speed_held_at_zero():
    assert bicycle_step(np.array([0.0, 0.0, 0.0, 1.0]), -20.0, 0.0, DT, L)[3] == 0.0


def test_rollout_is_repeated_steps_vectorised_or_not():
    rng = np.random.default_rng(0)
    controls = np.stack([rng.uniform(-4, 2, 30), rng.uniform(-0.3, 0.3, 30)], axis=1)
    state = np.array([1.0, 2.0, 0.3, 8.0])
    rolled = bicycle_rollout(state, controls, DT, L)
    for t in range(30):
        state = bicycle_step(state, controls[t, 0], controls[t, 1], DT, L)
        np.testing.assert_array_equal(rolled[t], state)
    # Many states at once: each row as on its own.
    many = bicycle_step(rolled[:5], controls[:5, 0], controls[:5, 1], DT, L)
    for i in range(5):
        np.testing.assert_array_equal(many[i], bicycle_step(rolled[i], controls[i, 0], controls[i, 1], DT, L))


def test_float_and_casadi_forms_give_the_numpy_update():
    args = (1.0, 2.0, 0.3, 8.0, -1.0, float(slip_angle(0.2)), DT, L)
    numpy_update = euler_update(*args)
    assert euler_update(*args, cos=math.cos, sin=math.sin) == pytest.approx(numpy_update, rel=1e-15)
    s = ca.SX.sym("s", 6)
    f = ca.Function("f", [s], [ca.vertcat(*euler_update(*(s[i] for i in range(6)), DT, L, cos=ca.cos, sin=ca.sin))])
    np.testing.assert_allclose(np.asarray(f(args[:6])).ravel(), numpy_update, rtol=1e-15)
