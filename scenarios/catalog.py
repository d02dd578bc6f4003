"""The named scenarios. Adding a scenario is adding one definition to `_DEFINITIONS`."""
from __future__ import annotations

from typing import Sequence

from .types import AGGRESSIVE_VEHICLE, DEFENSIVE_VEHICLE, InteractionLevel, Route, Scenario, ScenarioError, TrafficSettings

#: Mixed drivers of the dense scenes: shares of highway-env's Aggressive / Defensive vehicles
#: among the background traffic (the rest keeps IDM/MOBIL).
AGGRESSIVE_MIX: tuple[tuple[str, float], ...] = ((AGGRESSIVE_VEHICLE, 0.4), (DEFENSIVE_VEHICLE, 0.2))
MIXED_DRIVERS: tuple[tuple[str, float], ...] = ((AGGRESSIVE_VEHICLE, 0.25), (DEFENSIVE_VEHICLE, 0.25))

#: Traffic knobs of the dense scenes, tuned on agents per sample (README "Default dataset").
#: (Aggressive / Defensive drivers, highway-env's LinearVehicle, do not leave the busy crossing
#: cleanly: the intersection keeps IDM drivers.)
INTERSECTION_DENSE_VEHICLES = 20
INTERSECTION_DENSE_SPAWN = 0.2
ROUNDABOUT_DENSE_VEHICLES = 20
MERGE_DENSE_VEHICLES = 30
HIGHWAY_CUTIN_VEHICLES = 50
HIGHWAY_CUTIN_DENSITY = 3.5

_DEFINITIONS: tuple[Scenario, ...] = (
    Scenario(
        name="highway",
        env_id="highway-v0",
        description="sparse 4-lane motorway, occasional lane changes",
        level=InteractionLevel.SLIGHT,
        traffic=TrafficSettings(vehicles_count=20, vehicles_density=0.8, lanes_count=4),
        route=Route(start_lane=None, destination=None, description="keep driving along the motorway"),
        duration_s=20.0,
    ),
    Scenario(
        name="highway-dense",
        env_id="highway-v0",
        description="dense 4-lane motorway, frequent lane changes and braking",
        level=InteractionLevel.MODERATE,
        traffic=TrafficSettings(vehicles_count=40, vehicles_density=1.6, lanes_count=4),
        route=Route(start_lane=None, destination=None, description="keep driving along the motorway"),
        duration_s=20.0,
    ),
    Scenario(
        name="merge",
        env_id="merge-generic-v1",
        description="3-lane road with an on-ramp merging into the right lane",
        level=InteractionLevel.MODERATE,
        traffic=TrafficSettings(vehicles_count=15, lanes_count=3),
        route=Route(start_lane=("a", "b", 2), destination="d", description="right lane past the on-ramp"),
        duration_s=15.0,
    ),
    Scenario(
        name="roundabout",
        env_id="roundabout-generic-v1",
        description="2-lane roundabout, entering traffic yields to circulating traffic",
        level=InteractionLevel.STRONG,
        traffic=TrafficSettings(vehicles_count=10),
        route=Route(
            start_lane=("ser", "ses", 0),
            destination="nxs",
            description="enter from the south, leave at the north exit",
        ),
        duration_s=15.0,
        env_overrides={"roundabout_radius": 20, "roundabout_lanes": 2},
    ),
    Scenario(
        name="intersection",
        env_id="intersection-v2",
        description="4-way unsignalised crossing with turning traffic",
        level=InteractionLevel.STRONG,
        # spawn_probability is per 0.1 s env step: 0.06 keeps highway-env's default flow at 10 Hz.
        traffic=TrafficSettings(vehicles_count=10, spawn_probability=0.06),
        route=Route(
            start_lane=("o0", "ir0", 0),
            destination="o1",
            description="enter from the south, turn left to exit o1",
        ),
        duration_s=15.0,
    ),
    # Dense scenes: many vehicles interacting near the focal one.
    Scenario(
        name="intersection-dense",
        env_id="intersection-v2",
        description="busy 4-way unsignalised crossing, queues on every approach",
        level=InteractionLevel.STRONG,
        traffic=TrafficSettings(vehicles_count=INTERSECTION_DENSE_VEHICLES, spawn_probability=INTERSECTION_DENSE_SPAWN),
        route=Route(
            start_lane=("o0", "ir0", 0),
            destination="o1",
            description="enter from the south, turn left to exit o1",
        ),
        duration_s=15.0,
    ),
    Scenario(
        name="roundabout-dense",
        env_id="roundabout-generic-v1",
        description="crowded 2-lane roundabout, entering traffic yields, mixed drivers",
        level=InteractionLevel.STRONG,
        traffic=TrafficSettings(vehicles_count=ROUNDABOUT_DENSE_VEHICLES, behaviour_mix=MIXED_DRIVERS),
        route=Route(
            start_lane=("ser", "ses", 0),
            destination="nxs",
            description="enter from the south, leave at the north exit",
        ),
        duration_s=15.0,
        env_overrides={"roundabout_radius": 20, "roundabout_lanes": 2},
    ),
    Scenario(
        name="merge-dense",
        env_id="merge-generic-v1",
        # highway-env's merge has a single ramp vehicle: dense, but few turns or cut-ins.
        description="congested 3-lane road past an on-ramp, aggressive drivers",
        level=InteractionLevel.MODERATE,
        traffic=TrafficSettings(vehicles_count=MERGE_DENSE_VEHICLES, lanes_count=3, behaviour_mix=AGGRESSIVE_MIX),
        route=Route(start_lane=("a", "b", 2), destination="d", description="right lane past the on-ramp"),
        duration_s=15.0,
    ),
    Scenario(
        name="highway-cutin",
        env_id="highway-v0",
        description="dense 4-lane motorway, aggressive drivers cutting in",
        level=InteractionLevel.STRONG,
        traffic=TrafficSettings(vehicles_count=HIGHWAY_CUTIN_VEHICLES, vehicles_density=HIGHWAY_CUTIN_DENSITY,
                                lanes_count=4, behaviour_mix=AGGRESSIVE_MIX),
        route=Route(start_lane=None, destination=None, description="keep driving along the motorway"),
        duration_s=15.0,
    ),
)

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _DEFINITIONS}
if len(SCENARIOS) != len(_DEFINITIONS):
    raise RuntimeError("scenario names in scenarios/catalog.py must be unique")

#: The scenarios `pioformer generate` uses by default (the default dataset): every scene.
DEFAULT_SCENARIOS: tuple[str, ...] = tuple(SCENARIOS)
#: The scenarios the closed loop uses by default (`pioformer run`'s main job, `pioformer
#: compare`): the five original scenes, so the published closed-loop results keep their grid.
DEFAULT_RUN_SCENARIOS: tuple[str, ...] = ("highway", "highway-dense", "merge", "roundabout", "intersection")


def get_scenario(name: str) -> Scenario:
    """The scenario called `name`; a clear error listing the known names otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}"
        ) from None


def parse_scenarios(spec: str | None, default: Sequence[str] = DEFAULT_SCENARIOS) -> list[Scenario]:
    """Parse a comma-separated list of names; None or blank gives `default`, `all` every scenario."""
    if spec is None or not spec.strip():
        return [get_scenario(n) for n in default]
    if spec.strip() == "all":
        return list(SCENARIOS.values())
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise ScenarioError(f"--scenarios: no scenario names in {spec!r}; known: {', '.join(SCENARIOS)}")
    return [get_scenario(n) for n in names]


def _drivers(traffic: TrafficSettings) -> str:
    """'IDM' or e.g. 'IDM, 40% Aggressive, 20% Defensive' (behaviour class names without 'Vehicle')."""
    def short(path: str) -> str:
        return path.rsplit(".", 1)[-1].removesuffix("Vehicle")

    return ", ".join([short(traffic.behaviour_class)]
                     + [f"{100 * share:.0f}% {short(path)}" for path, share in traffic.behaviour_mix])


def format_table(scenarios: list[Scenario] | None = None) -> str:
    """The catalogue as a plain-text table (for `pioformer scenarios`)."""
    scenarios = scenarios if scenarios is not None else list(SCENARIOS.values())
    header = ("name", "env id", "level", "vehicles", "density", "spawn/step", "lanes", "drivers", "duration", "route")
    rows = []
    for s in scenarios:
        t = s.traffic
        rows.append((
            s.name,
            s.env_id,
            s.level.label,
            "-" if t.vehicles_count is None else str(t.vehicles_count),
            "-" if t.vehicles_density is None else f"{t.vehicles_density:g}",
            "-" if t.spawn_probability is None else f"{t.spawn_probability:g}",
            "-" if t.lanes_count is None else str(t.lanes_count),
            _drivers(t),
            f"{s.duration_s:g} s",
            s.route.description,
        ))
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)
