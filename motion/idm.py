"""Treiber's Intelligent Driver Model (Treiber, Hennecke and Helbing 2000): one acceleration.

    a = a_max (1 - (v / v0)^delta - (s* / s)^2)
    s* = s0 + v T + v dv / (2 sqrt(a_max b))

with v the speed, v0 the desired speed, s the gap to the leader (bumper to bumper, or to
whatever the follower must stay behind), dv = v - v_leader the approach rate, a_max the
maximum acceleration, b the comfortable deceleration, s0 the standstill gap, T the time
headway and delta the acceleration exponent. The functions work on floats and broadcast on
numpy arrays; callers floor v0 and s where they may reach 0 and pass s = inf for no leader
(the interaction term is then 0).
"""
from __future__ import annotations

import numpy as np

#: Treiber's acceleration exponent delta.
IDM_EXPONENT = 4.0


def desired_gap(speed, approach_rate, min_gap: float, time_headway: float, max_acceleration: float,
                comfortable_deceleration: float, floor_dynamic_part: bool = True):
    """s* [m]. With `floor_dynamic_part` (Treiber and Kesting, "Traffic Flow Dynamics", 2013) the
    dynamic part v T + v dv / (2 sqrt(a_max b)) is floored at 0, so s* >= s0 behind a leader that
    pulls away; without it (the 2000 paper) s* itself is floored at 0, so a leader pulling away
    fast lowers the interaction below the standstill gap's."""
    braking = 2.0 * np.sqrt(max_acceleration * comfortable_deceleration)
    if floor_dynamic_part:
        return min_gap + np.maximum(0.0, speed * time_headway + speed * approach_rate / braking)
    return np.maximum(min_gap + speed * time_headway + speed * approach_rate / braking, 0.0)


def idm_acceleration(speed, desired_speed, gap, desired_gap_m, max_acceleration: float,
                     exponent: float = IDM_EXPONENT):
    """a [m/s^2] = a_max (1 - (v / v0)^delta - (s* / s)^2), with s* = `desired_gap_m` (`desired_gap`)."""
    free = 1.0 - (speed / desired_speed) ** exponent
    interaction = (desired_gap_m / gap) ** 2
    return max_acceleration * (free - interaction)
