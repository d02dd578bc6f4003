"""Re-running a finished episode from its seed: its log where the run did not keep it.

A grid committed as episodes.jsonl alone (results/compare-100) still gets its report's GIFs on a
fresh machine (sim/evaluation/report.py): episodes are deterministic for a seed, so the re-run is
the lost log wherever the code, the checkpoint and the planner configuration are the episode's.
"""
from __future__ import annotations

import json
from typing import Any, Mapping

from scenarios import SCENARIOS
from sim.evaluation.metrics import episode_metrics
from sim.loop.episode_log import EpisodeLog
from sim.loop.runner import EpisodeTask, simulate_task
from sim.scene.traffic_mode import DEFAULT_TRAFFIC

#: Line fields a re-simulated episode must reproduce (resimulate_episode), with their tolerance.
REPRODUCED_FIELDS: dict[str, float] = {"steps": 0.0, "progress_m": 1e-6, "ego_collision": 0.0}


class NotReproduced(RuntimeError):
    """A re-simulated episode differs from its line: other code, checkpoint or planner overrides."""


def resimulate_episode(line: Mapping[str, Any]) -> EpisodeLog:
    """The log of a finished episode of episodes.jsonl (its line), re-run from its seed; NotReproduced
    names what differs from the line (REPRODUCED_FIELDS, the checkpoint, the planner configuration:
    the re-run uses no planner overrides)."""
    provenance = line.get("provenance") or {}
    max_steps = (provenance.get("episode_config") or {}).get("max_steps")
    task = EpisodeTask(line["scenario"], line["policy"], int(line["seed"]), max_steps,
                       traffic=str(line.get("traffic") or DEFAULT_TRAFFIC))
    log = simulate_task(task, SCENARIOS[task.scenario])
    metrics = episode_metrics(log)
    differ = [f"{name} {line.get(name)!r} -> {metrics.get(name)!r}" for name, tol in REPRODUCED_FIELDS.items()
              if name in line and not _close(line[name], metrics.get(name), tol)]
    for name in ("checkpoint_sha256", "planner_config"):
        if provenance.get(name) is not None and (json.dumps(provenance[name], sort_keys=True)
                                                 != json.dumps(log.meta.get(name), sort_keys=True)):
            differ.append(f"{name} differs")
    if differ:
        raise NotReproduced(f"{task.key} re-simulated from its seed differs from its line: {'; '.join(differ)}")
    return log


def _close(a: Any, b: Any, tol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
        return a == b
    return abs(a - b) <= tol
