"""What every closed-loop benchmark's JSON says of the machine, and how it is printed and written."""
from __future__ import annotations

import os
import platform


def machine_fields() -> dict:
    """The JSON's machine and code fields: one thread, the CPU, the code version, the packages."""
    from sim.loop.provenance import code_version, package_versions

    return {"threads": 1, "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "code_version": code_version(), "packages": package_versions()}


def emit(result: dict, load_before: float, json_path: str | None) -> None:
    """Add the load average before and after (and what it means for the figures), print the JSON
    and write it atomically to `json_path` when given."""
    from planner.bench_replay import emit_json, machine_load

    load = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    result["load_average_1min_before_after"] = load
    result["machine_load"] = machine_load(load, os.cpu_count() or 1)
    emit_json(result, json_path)
