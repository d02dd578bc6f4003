"""The traffic modes of a scene, and the check of a requested one (no simulator import: the CLI
and the run directory check modes before any scene is built).

* "default": every background vehicle drives with highway-env's own behaviour models;
* "reactive": background vehicles follow their routes with IDM and brake for anything in their
  path ahead, the ego included (sim/scene/reactive_traffic.py).
"""
from __future__ import annotations

from sim.errors import ArgumentError

DEFAULT_TRAFFIC = "default"
REACTIVE_TRAFFIC = "reactive"
TRAFFIC_MODES: tuple[str, ...] = (DEFAULT_TRAFFIC, REACTIVE_TRAFFIC)
#: What each mode means, for error messages, help texts and reports.
TRAFFIC_MODE_MEANINGS = {
    DEFAULT_TRAFFIC: "highway-env's own behaviour models",
    REACTIVE_TRAFFIC: "IDM along each vehicle's route, braking for anything in its path, the ego included",
}


def check_traffic_mode(value: str, field: str = "--traffic") -> str:
    """`value` if it is a traffic mode; otherwise an ArgumentError naming `field` (left out where
    the caller names it, as argparse does), what was found and the choices."""
    if value not in TRAFFIC_MODES:
        choices = "; ".join(f"{m} ({TRAFFIC_MODE_MEANINGS[m]})" for m in TRAFFIC_MODES)
        named = f"{field} {value!r}" if field else repr(value)
        raise ArgumentError(f"{named} is not a traffic mode; use one of: {choices}")
    return value
