"""The named scenarios. Adding a scenario is adding one definition to `_DEFINITIONS`."""
from __future__ import annotations

from .types import InteractionLevel, Route, Scenario, ScenarioError, TrafficSettings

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
)

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _DEFINITIONS}
if len(SCENARIOS) != len(_DEFINITIONS):
    raise RuntimeError("scenario names in scenarios/catalog.py must be unique")

#: The scenarios `pioformer generate` and `pioformer run` use by default.
DEFAULT_SCENARIOS: tuple[str, ...] = tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called `name`; a clear error listing the known names otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ScenarioError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}"
        ) from None


def parse_scenarios(spec: str | None) -> list[Scenario]:
    """Parse a comma-separated list of names (or `all` / None for the defaults)."""
    if spec is None or spec.strip() in ("", "all"):
        return [SCENARIOS[n] for n in DEFAULT_SCENARIOS]
    names = [n.strip() for n in spec.split(",") if n.strip()]
    if not names:
        raise ScenarioError(f"--scenarios: no scenario names in {spec!r}; known: {', '.join(SCENARIOS)}")
    return [get_scenario(n) for n in names]


def format_table(scenarios: list[Scenario] | None = None) -> str:
    """The catalogue as a plain-text table (for `pioformer scenarios`)."""
    scenarios = scenarios if scenarios is not None else list(SCENARIOS.values())
    header = ("name", "env id", "level", "vehicles", "density", "spawn/step", "lanes", "duration", "route")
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
            f"{s.duration_s:g} s",
            s.route.description,
        ))
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)
