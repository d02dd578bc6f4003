"""What to simulate: named highway-env scenes, their traffic, the ego route, the interaction level."""
from .catalog import DEFAULT_RUN_SCENARIOS, DEFAULT_SCENARIOS, SCENARIOS, format_table, get_scenario, parse_scenarios
from .types import FREQUENCY_HZ, InteractionLevel, Route, Scenario, ScenarioError, TrafficSettings

__all__ = [
    "DEFAULT_RUN_SCENARIOS", "DEFAULT_SCENARIOS", "SCENARIOS", "format_table", "get_scenario", "parse_scenarios",
    "FREQUENCY_HZ", "InteractionLevel", "Route", "Scenario", "ScenarioError", "TrafficSettings",
]
