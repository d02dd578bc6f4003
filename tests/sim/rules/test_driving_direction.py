"""Driving-direction compliance: the distance of a step against its lane, and the windowed score."""
import numpy as np
import pytest

from sim.rules.driving_direction import against_direction_m, driving_direction_score


def test_a_step_against_the_best_aligned_lane():
    east, north = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    assert against_direction_m(np.array([-1.5, 0.0]), np.array([east])) == pytest.approx(1.5)
    assert against_direction_m(np.array([1.5, 0.0]), np.array([east])) == 0.0
    # Two lanes hold the ego: the step counts against the one it goes along best.
    assert against_direction_m(np.array([-1.0, 0.5]), np.array([east, north])) == 0.0


def test_the_worst_one_second_window_scores_one_half_or_zero():
    dt = 0.1
    assert driving_direction_score(np.full(30, 0.2), dt) == (1.0, pytest.approx(2.0))  # 10 steps x 0.2 m
    assert driving_direction_score(np.full(30, 0.4), dt) == (0.5, pytest.approx(4.0))
    assert driving_direction_score(np.full(30, 0.9), dt) == (0.0, pytest.approx(9.0))
    assert driving_direction_score(np.array([0.5, 0.5]), dt) == (1.0, 1.0)  # shorter than a window: the sum
