"""Angles in radians."""
from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi), elementwise (a float gives a 0-d array)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def unit_circle_angle(angle: np.ndarray | float) -> np.ndarray:
    """The direction of the unit vector (cos a, sin a): angle(s) a brought into (-pi, pi] through
    atan2, elementwise. Equal to `wrap_angle` but at +-pi and in the last bits (rounding through
    the sine and cosine)."""
    return np.arctan2(np.sin(angle), np.cos(angle))
