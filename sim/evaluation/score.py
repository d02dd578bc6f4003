"""nuPlan-style closed-loop score (CLS) of each episode, in [0, 1] (reports show x100); nuPlan's
nuplan.planning.metrics.aggregator.weighted_average_metric_aggregator combines the same terms.

    CLS = (no at-fault collision) x (drivable area) x (driving direction) x (making progress)
          x (5 TTC + 5 progress + 4 speed limit + 2 comfort) / 16

- no at-fault collision: 0 with one, else 1 (sim/rules/collisions.py);
- drivable area: 0 if a corner of the ego left it, else 1; driving direction: 1 / 0.5 / 0
  (sim/evaluation/metrics.py);
- progress ratio: the ego's progress along its route over the reference's on the same
  scenario and seed, clipped to [0, 1] (1 when the reference is shorter than
  MIN_REFERENCE_PROGRESS_M, nuPlan's 2 m); making progress: ratio >= MAKING_PROGRESS_RATIO;
- TTC: 1 if the min TTC stayed above 0.95 s; speed limit: nuPlan's compliance score;
  comfort: 1 if all six checks pass.

There is no human expert here. The reference is the free-flow progress along the route at the
lanes' speed limits from the seed's takeover state (sim/evaluation/progress_reference.py; the
episode row's `reference_progress_m`): it exists for every seed whatever the grid holds, never
crashes and is the same for every policy on a seed. An episode that ended in a collision keeps
its progress up to the collision. Rows without it (written before it existed, or from logs
without lane speed limits) are measured as they were: against the `reference` policy on the
same scenario and seed when the run has it, else the policy with the most progress on that seed.
Each row says which (`cls_reference`).
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

from sim.evaluation.aggregate import pairing_key
from sim.evaluation.progress_reference import FREE_FLOW

#: Said when the reference policy did not run the seed.
BEST_ON_SEED = "most progress on the seed"
#: nuPlan's "ego is making progress" threshold on the progress ratio.
MAKING_PROGRESS_RATIO = 0.2
#: A reference that moved less than this cannot be fallen behind [m] (nuPlan's minimum progress).
MIN_REFERENCE_PROGRESS_M = 2.0
#: Weights of the averaged terms (nuPlan).
WEIGHTS = {"ttc": 5.0, "progress": 5.0, "speed_limit": 4.0, "comfort": 2.0}
#: Row fields the score needs besides progress.
NEEDED = ("at_fault_collision", "drivable_area_ok", "driving_direction_score", "ttc_ok",
          "speed_limit_compliance", "comfortable", "progress_m")


def progress_ratio(progress: float, reference: float) -> float:
    if reference < MIN_REFERENCE_PROGRESS_M:
        return 1.0
    return float(min(1.0, max(0.0, progress / reference)))


def closed_loop_score(row: Mapping[str, Any], reference_progress: float) -> dict[str, Any]:
    """The CLS of one episode and its parts; `cls` None if a needed metric is missing."""
    if any(row.get(k) is None for k in NEEDED):
        return {"cls": None, "cls_progress_ratio": None}
    ratio = progress_ratio(float(row["progress_m"]), reference_progress)
    multiplier = ((0.0 if row["at_fault_collision"] else 1.0) * (1.0 if row["drivable_area_ok"] else 0.0)
                  * float(row["driving_direction_score"]) * (1.0 if ratio >= MAKING_PROGRESS_RATIO else 0.0))
    terms = {"ttc": 1.0 if row["ttc_ok"] else 0.0, "progress": ratio,
             "speed_limit": float(row["speed_limit_compliance"]), "comfort": 1.0 if row["comfortable"] else 0.0}
    weighted = sum(WEIGHTS[k] * v for k, v in terms.items()) / sum(WEIGHTS.values())
    return {"cls": multiplier * weighted, "cls_progress_ratio": ratio}


def add_scores(rows: Iterable[Mapping[str, Any]], reference: str | None = None) -> list[dict[str, Any]]:
    """Copies of the rows with `cls`, `cls_progress_ratio` and `cls_reference` (what progress was
    measured against: the row's free-flow reference, FREE_FLOW; for rows without one, the `reference`
    policy on the same scenario and seed, or without it the policy with the most progress on that seed)."""
    rows = [dict(r) for r in rows]
    by_episode: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:  # the same episode (scenario and seed) under each policy
        by_episode.setdefault(pairing_key(r), []).append(r)
    for group in by_episode.values():
        ref = [r for r in group if reference is not None and r.get("policy") == reference
               and r.get("progress_m") is not None]
        if ref:
            progress, name = float(ref[0]["progress_m"]), str(reference)
        else:
            known = [float(r["progress_m"]) for r in group if r.get("progress_m") is not None]
            progress, name = (max(known), BEST_ON_SEED) if known else (0.0, BEST_ON_SEED)
        for r in group:
            free_flow = r.get("reference_progress_m")
            if free_flow is not None:
                r.update(closed_loop_score(r, float(free_flow)), cls_reference=FREE_FLOW)
            else:
                r.update(closed_loop_score(r, progress), cls_reference=name)
    return rows
