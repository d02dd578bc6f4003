"""Treiber's IDM, by hand: a_max = 1.5, b = 3 (2 sqrt(a b) = 4.243), s0 = 2 m, T = 1.5 s, delta = 4."""
import math

import numpy as np
import pytest

from motion.idm import desired_gap, idm_acceleration

A_MAX, B, S0, HEADWAY = 1.5, 3.0, 2.0, 1.5


def test_free_road():
    # 10 of 20 m/s, no leader: a_max (1 - 0.5^4).
    assert float(idm_acceleration(10.0, 20.0, math.inf, S0, A_MAX)) == pytest.approx(1.5 * (1 - 0.0625))


def test_behind_a_leader_at_the_same_speed():
    # s* = s0 + v T = 17 m at a gap of 34 m: the interaction term (17 / 34)^2 = 0.25.
    s_star = desired_gap(10.0, 0.0, S0, HEADWAY, A_MAX, B)
    assert float(s_star) == pytest.approx(17.0)
    assert float(idm_acceleration(10.0, 20.0, 34.0, s_star, A_MAX)) == pytest.approx(1.5 * (1 - 0.0625 - 0.25))


def test_desired_gap_behind_a_leader_pulling_away():
    # dv = -10 m/s: v T + v dv / (2 sqrt(a b)) = 15 - 100 / 4.243 = -8.57 m.
    dynamic = 15.0 - 100.0 / (2 * math.sqrt(A_MAX * B))
    assert dynamic < -S0  # so s0 + dynamic < 0 as well
    assert float(desired_gap(10.0, -10.0, S0, HEADWAY, A_MAX, B)) == pytest.approx(S0)  # dynamic part floored
    assert float(desired_gap(10.0, -10.0, S0, HEADWAY, A_MAX, B, floor_dynamic_part=False)) == 0.0
    assert float(desired_gap(10.0, -5.0, S0, HEADWAY, A_MAX, B, floor_dynamic_part=False)) == pytest.approx(
        S0 + 15.0 - 50.0 / (2 * math.sqrt(A_MAX * B)))


def test_broadcasts():
    a = idm_acceleration(np.array([0.0, 10.0]), 20.0, np.array([math.inf, 34.0]),
                         desired_gap(np.array([0.0, 10.0]), 0.0, S0, HEADWAY, A_MAX, B), A_MAX)
    np.testing.assert_allclose(a, [1.5, 1.5 * (1 - 0.0625 - 0.25)])

