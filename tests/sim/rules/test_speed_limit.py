"""Speed-limit compliance: the metrics' time integral of the excess, hand-computed."""
import numpy as np
import pytest

from sim.rules.speed_limit import MAX_OVERSPEED_MPS, speed_limit_compliance


def test_the_episode_integral_of_the_excess():
    dt = 0.1
    limit = np.full(10, 20.0)
    assert speed_limit_compliance(np.full(10, 19.0), limit, dt) == 1.0
    # 1 m/s over the limit for half of the steps: 1 - 0.5 / 2.23.
    speed = np.concatenate([np.full(5, 21.0), np.full(5, 20.0)])
    assert speed_limit_compliance(speed, limit, dt) == pytest.approx(1.0 - 0.5 / MAX_OVERSPEED_MPS)
    assert speed_limit_compliance(np.full(10, 30.0), limit, dt) == 0.0
    assert speed_limit_compliance(np.full(10, 30.0), np.full(10, np.nan), dt) is None

