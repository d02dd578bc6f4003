"""Angles in radians."""
from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi), elementwise (a float gives a 0-d array)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
