"""Angle wraps, by hand."""
import math

import numpy as np
import pytest

from motion.angles import unit_circle_angle, wrap_angle


@pytest.mark.parametrize("angle, wrapped", [(0.0, 0.0), (1.5 * math.pi, -0.5 * math.pi), (-1.5 * math.pi, 0.5 * math.pi),
                                            (7.0, 7.0 - 2 * math.pi), (math.pi, -math.pi)])
def test_wrap_angle_into_minus_pi_to_pi(angle, wrapped):
    assert float(wrap_angle(angle)) == pytest.approx(wrapped, abs=1e-12)


def test_unit_circle_angle_agrees_with_wrap_angle_off_the_boundary():
    angles = np.linspace(-20.0, 20.0, 401)
    np.testing.assert_allclose(unit_circle_angle(angles), wrap_angle(angles), atol=1e-12)
    assert float(unit_circle_angle(math.pi)) == pytest.approx(math.pi)  # the closed end: +pi, not -pi
