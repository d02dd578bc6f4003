"""Typed scenario definitions: what to simulate, independent of how it is simulated.

A `Scenario` names a highway-env scene, the traffic in it, the ego's route and the
interaction level it is designed for. `sim` turns it into a live environment; nothing
here imports highway-env, so the catalogue can be listed and validated anywhere.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Mapping


class ScenarioError(ValueError):
    """A scenario name or definition that breaks the catalogue's contract."""


#: Simulation and policy frequency [Hz]; one env step is one 0.1 s sample step.
FREQUENCY_HZ = 10
#: Default IDM/MOBIL behaviour of background traffic.
IDM_VEHICLE = "highway_env.vehicle.behavior.IDMVehicle"
AGGRESSIVE_VEHICLE = "highway_env.vehicle.behavior.AggressiveVehicle"
DEFENSIVE_VEHICLE = "highway_env.vehicle.behavior.DefensiveVehicle"


class InteractionLevel(IntEnum):
    """Interaction label of a sample or scenario (paper Sec. 5.2.2)."""

    SLIGHT = 0
    MODERATE = 1
    STRONG = 2

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def parse(cls, value: "str | int | InteractionLevel") -> "InteractionLevel":
        if isinstance(value, str):
            try:
                return cls[value.upper()]
            except KeyError:
                raise ScenarioError(
                    f"unknown interaction level {value!r}: use one of "
                    + ", ".join(level.label for level in cls)
                ) from None
        return cls(int(value))


@dataclass(frozen=True)
class TrafficSettings:
    """Background traffic, every vehicle driven by highway-env's own behaviour model.

    Fields left as None keep highway-env's default for that scene.
    """

    vehicles_count: int | None = None
    vehicles_density: float | None = None
    lanes_count: int | None = None
    #: Intersection only: probability of a spawn per 0.1 s env step.
    spawn_probability: float | None = None
    behaviour_class: str = IDM_VEHICLE
    #: Mixed drivers: (dotted class path, share) pairs; that share of the background vehicles
    #: (a seeded draw per vehicle, the first time it is seen) drives with that class instead
    #: of `behaviour_class`. Shares are in [0, 1] and sum to at most 1.
    behaviour_mix: tuple[tuple[str, float], ...] = ()

    def validate(self, scenario: str) -> None:
        for name in ("vehicles_count", "lanes_count"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ScenarioError(f"scenario {scenario!r}: traffic.{name} must be >= 0, got {value}")
        if self.vehicles_density is not None and self.vehicles_density <= 0:
            raise ScenarioError(
                f"scenario {scenario!r}: traffic.vehicles_density must be > 0, got {self.vehicles_density}"
            )
        if self.spawn_probability is not None and not 0.0 <= self.spawn_probability <= 1.0:
            raise ScenarioError(
                f"scenario {scenario!r}: traffic.spawn_probability must be in [0, 1], "
                f"got {self.spawn_probability}"
            )
        for path in (self.behaviour_class, *(p for p, _ in self.behaviour_mix)):
            if "." not in path:
                raise ScenarioError(
                    f"scenario {scenario!r}: traffic behaviour classes must be dotted class paths "
                    f"such as {IDM_VEHICLE!r}, got {path!r}"
                )
        shares = [share for _, share in self.behaviour_mix]
        if any(not 0.0 <= share <= 1.0 for share in shares) or sum(shares) > 1.0 + 1e-9:
            raise ScenarioError(
                f"scenario {scenario!r}: traffic.behaviour_mix shares must lie in [0, 1] and sum to "
                f"at most 1, got {shares}"
            )


@dataclass(frozen=True)
class Route:
    """The ego's route through the scene's road network.

    `start_lane` is a highway-env lane index `(from, to, id)`; None keeps the scene's own
    start. `destination` is the road-network node the ego drives to (e.g. the intersection
    exit "o1", the roundabout exit "nxs"); None means "follow the road" (highway, merge).
    """

    start_lane: tuple[str, str, int] | None = None
    destination: str | None = None
    description: str = "follow the road"


@dataclass(frozen=True)
class Scenario:
    """One named scene: a highway-env id, its traffic, the ego route and the level it targets."""

    name: str
    env_id: str
    description: str
    level: InteractionLevel
    traffic: TrafficSettings = field(default_factory=TrafficSettings)
    route: Route = field(default_factory=Route)
    #: Episode length [s] at FREQUENCY_HZ.
    duration_s: float = 20.0
    #: Extra highway-env config keys for this scene (e.g. roundabout radius).
    env_overrides: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.name or any(ch.isspace() for ch in self.name):
            raise ScenarioError(f"scenario name must be a non-empty word, got {self.name!r}")
        if self.duration_s <= 0:
            raise ScenarioError(f"scenario {self.name!r}: duration_s must be > 0, got {self.duration_s}")
        self.traffic.validate(self.name)

    @property
    def steps(self) -> int:
        """Number of 0.1 s env steps in one episode."""
        return int(round(self.duration_s * FREQUENCY_HZ))

    def env_config(self) -> dict[str, Any]:
        """The highway-env config for this scenario at 10 Hz with a continuous-action ego.

        The reward is not used; the Kinematics observation is kept only because every scene
        needs one (`sim` reads `road.vehicles` directly).
        """
        config: dict[str, Any] = {
            "simulation_frequency": FREQUENCY_HZ,
            "policy_frequency": FREQUENCY_HZ,
            "duration": self.duration_s,
            "observation": {"type": "Kinematics"},
            "action": {
                "type": "ContinuousAction",
                "dynamical": False,
                "speed_range": [0, 40],
            },
            "other_vehicles_type": self.traffic.behaviour_class,
            "offroad_terminal": False,
        }
        traffic_keys = {
            "vehicles_count": self.traffic.vehicles_count,
            "vehicles_density": self.traffic.vehicles_density,
            "lanes_count": self.traffic.lanes_count,
            "spawn_probability": self.traffic.spawn_probability,
        }
        if self.env_id.startswith("intersection"):
            # The intersection names its count "initial_vehicle_count".
            traffic_keys["initial_vehicle_count"] = traffic_keys.pop("vehicles_count")
            if self.route.destination is not None:
                config["destination"] = self.route.destination
        config.update({k: v for k, v in traffic_keys.items() if v is not None})
        config.update(dict(self.env_overrides))
        return config

    def summary(self) -> dict[str, Any]:
        """A JSON-able description (for manifests and provenance)."""
        return {
            "name": self.name,
            "env_id": self.env_id,
            "description": self.description,
            "level": self.level.label,
            "duration_s": self.duration_s,
            "traffic": {
                "vehicles_count": self.traffic.vehicles_count,
                "vehicles_density": self.traffic.vehicles_density,
                "lanes_count": self.traffic.lanes_count,
                "spawn_probability": self.traffic.spawn_probability,
                "behaviour_class": self.traffic.behaviour_class,
                "behaviour_mix": [[path, share] for path, share in self.traffic.behaviour_mix],
            },
            "route": {
                "start_lane": list(self.route.start_lane) if self.route.start_lane else None,
                "destination": self.route.destination,
                "description": self.route.description,
            },
            "env_overrides": dict(self.env_overrides),
        }
