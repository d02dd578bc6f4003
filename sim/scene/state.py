"""One vehicle's state at one step, as sim reads it from highway-env (no highway-env import here)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class VehicleState:
    """One vehicle at one step, as sim reads it from highway-env."""

    vehicle_id: int
    x: float
    y: float
    heading: float
    speed: float
    length: float
    width: float
    crashed: bool = False
    on_road: bool = True
