"""The plan check's box geometry: hand-computed clearances, and the pruned check against testing every pair."""
import numpy as np
import pytest

from motion.boxes import box_clearance, box_corners
from planner.safety_check import check_plan


def _box(x, y, heading, length=5.0, width=2.0):
    return box_corners(np.array([x, y], float), np.array(heading, float), np.array(length), np.array(width))


@pytest.mark.parametrize("other, expected", [
    ((7.0, 0.0, 0.0), 2.0),  # in line, 7 m between centres of two 5 m cars: 2 m gap
    ((4.0, 0.0, 0.0), -1.0),  # in line, 1 m overlap
    ((0.0, 3.0, 0.0), 1.0),  # side by side, 1 m gap
    ((4.5, 0.0, np.pi / 2), 1.0),  # standing across, its side 4.5 - 1 = 3.5 m from the centre: 1 m gap
    ((3.0, 0.0, np.pi / 2), -0.5),  # across and into the ego's front by 0.5 m
])
def test_box_clearance_by_hand(other, expected):
    assert float(box_clearance(_box(0, 0, 0), _box(*other))) == pytest.approx(expected, abs=1e-9)


def test_pruned_check_equals_every_pair_tested():
    """Exact where it matters: the same overlaps, the same smallest clearance as testing all pairs."""
    rng = np.random.default_rng(0)
    T, C = 30, 40
    outcomes = []
    for trial in range(20):
        t = np.arange(T) * 0.1
        speed = rng.uniform(0, 15)
        states = np.stack([speed * t, np.zeros(T), np.zeros(T), np.full(T, speed)], axis=1)
        if trial % 2:  # dense and crossing: overlaps
            start = rng.uniform([-20, -8], [40, 8], size=(C, 1, 2))
            velocity = rng.uniform(-10, 10, size=(C, 1, 2))
        else:  # traffic in the lanes beside: mostly clear
            start = np.concatenate([rng.uniform(-30, 60, (C, 1, 1)),
                                    rng.choice([-1, 1], (C, 1, 1)) * rng.uniform(3.0, 10.0, (C, 1, 1))], axis=2)
            velocity = np.concatenate([rng.uniform(speed - 3, speed + 3, (C, 1, 1)), np.zeros((C, 1, 1))], axis=2)
        centres = start + velocity * t[None, :, None]
        headings = np.repeat(rng.uniform(-np.pi, np.pi, size=(C, 1)), T, axis=1)
        sizes = rng.uniform([3.5, 1.6], [6.0, 2.2], size=(C, 2))
        result = check_plan(states, (5.0, 2.0), centres, headings, sizes, np.arange(C), np.zeros(C, int))
        ego = box_corners(states[:, :2], states[:, 2], np.full(T, 5.0), np.full(T, 2.0))
        other = box_corners(centres, headings, np.repeat(sizes[:, :1], T, axis=1), np.repeat(sizes[:, 1:], T, axis=1))
        every = box_clearance(np.broadcast_to(ego, other.shape), other)  # [C, T]
        assert result.min_clearance == pytest.approx(float(every.min()), abs=1e-12), trial
        assert result.passed == bool((every > 0).all())
        hit_rows = np.flatnonzero((every <= 0).any(axis=1))
        assert [c for c, _ in result.overlapping] == hit_rows.tolist()
        if not result.passed:
            assert result.first_overlap_step == int(np.flatnonzero((every <= 0).any(axis=0))[0])
        outcomes.append(result.passed)
    assert 3 <= sum(outcomes) <= 17  # both kinds of outcome are compared
