"""PDM-Closed's scorer (tuplan_garage's PDMScorer): nuPlan's closed-loop terms of every simulated
proposal against the others' forecasts, with nuPlan's rules (sim/rules/), and the choice among them.

Multipliers: no at-fault collision and drivable-area compliance; weighted mean of TTC within bound
(5), progress relative to the best proposal (5), speed-limit compliance (4) and comfort (2; the six
checks of sim/rules/comfort.py). Forecasts with several modes (pdm-closed-pioformer) give each
agent's terms in expectation over its modes: P(no at-fault collision) = prod_agents (1 - sum_k p_k collides_k).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from motion.boxes import box_corners
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.proposals import Proposals
from sim.rules.collisions import at_fault_overlaps
from sim.rules.comfort import comfortable
from sim.rules.drivable_area import DrivableArea
from sim.rules.speed_limit import overspeed_scores
from sim.rules.ttc import ttc_violations

#: nuPlan's CLS weights of the averaged terms.
WEIGHT_TTC, WEIGHT_PROGRESS, WEIGHT_SPEED_LIMIT, WEIGHT_COMFORT = 5.0, 5.0, 4.0, 2.0
#: Below this progress of the best proposal [m] every proposal's progress scores 1 (nuPlan: 0.1 m).
MIN_PROGRESS_M = 0.1
#: Scores are rounded to this many decimals where they are written out.
SCORE_DECIMALS = 6


@dataclass
class Scores:
    """Per proposal [P]: the multipliers, the weighted terms and the total."""

    no_at_fault_collision: np.ndarray  #: expected, 1 - P(at-fault collision)
    drivable_area: np.ndarray
    ttc: np.ndarray  #: expected, 1 - P(TTC violation)
    progress: np.ndarray
    speed_limit: np.ndarray
    comfort: np.ndarray
    total: np.ndarray

    def as_dict(self) -> dict[str, list[float]]:
        return {k: np.asarray(v).round(SCORE_DECIMALS).tolist() for k, v in asdict(self).items()}


def agent_event_probability(hit: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """P(an event with any agent) [P] from per-mode events hit [P, M, K] and probabilities [M, K],
    agents independent: 1 - prod_m (1 - sum_k p_mk hit_pmk)."""
    if hit.shape[1] == 0:
        return np.zeros(hit.shape[0])
    per_agent = (hit * probs[None]).sum(-1).clip(0.0, 1.0)  # [P, M]
    return 1.0 - np.prod(1.0 - per_agent, axis=1)


def relative_progress(proposals: Proposals, passing: np.ndarray) -> np.ndarray:
    """Progress along the centre line [P] relative to the best proposal that passes the multipliers
    (`passing` [P] bool; the best of all where none passes); 1 for all below MIN_PROGRESS_M."""
    progress_m = proposals.arclength[:, -1] - proposals.arclength[:, 0]
    best = float(progress_m[passing].max()) if passing.any() else float(progress_m.max())
    return np.clip(progress_m / best, 0.0, 1.0) if best > MIN_PROGRESS_M else np.ones(len(progress_m))


def score_proposals(proposals: Proposals, forecast: Forecast, line: CentreLine, drivable: DrivableArea,
                    ego_size: tuple[float, float], step_s: float) -> Scores:
    """nuPlan's closed-loop terms of every proposal against the forecast (see the module docstring)."""
    st = proposals.states[:, 1:]  # [P, H, 4] future states, aligned with the forecast steps
    xy, psi, v = st[..., :2], st[..., 2], st[..., 3]
    # Multiplier: no at-fault collision.
    collide = at_fault_overlaps(xy, psi, v, ego_size, forecast.traj, forecast.heading, forecast.size).any(-1)
    no_collision = 1.0 - agent_event_probability(collide.astype(float), forecast.probs)
    # Multiplier: every box corner on the drivable area.
    corners = box_corners(xy, psi, ego_size[0], ego_size[1])  # [P, H, 4, 2]
    drivable_ok = (~drivable.boxes_off(corners).any(axis=1)).astype(float)
    # TTC within bound: the constant-velocity projections of ego and agents at each probe time overlap.
    ttc_hit = ttc_violations(xy, psi, v, ego_size, forecast.traj, forecast.heading, forecast.size, forecast.velocity)
    ttc = 1.0 - agent_event_probability(ttc_hit.astype(float), forecast.probs)
    progress = relative_progress(proposals, (no_collision * drivable_ok) > 0)
    speed_limit = overspeed_scores(v, line.limit_at(proposals.arclength[:, 1:]))
    # Comfort: the six nuPlan checks on the whole proposal (current state included).
    comfort = comfortable(proposals.states[..., 3], proposals.states[..., 2], step_s).astype(float)
    weighted = (WEIGHT_TTC * ttc + WEIGHT_PROGRESS * progress + WEIGHT_SPEED_LIMIT * speed_limit
                + WEIGHT_COMFORT * comfort) / (WEIGHT_TTC + WEIGHT_PROGRESS + WEIGHT_SPEED_LIMIT + WEIGHT_COMFORT)
    return Scores(no_at_fault_collision=no_collision, drivable_area=drivable_ok, ttc=ttc, progress=progress,
                  speed_limit=speed_limit, comfort=comfort, total=no_collision * drivable_ok * weighted)


def choose_proposal(scores: Scores, proposals: Proposals) -> int:
    """The best total; where every total is 0, the least likely at-fault collision, then the slowest target."""
    if scores.total.max() > 0:
        return int(np.argmax(scores.total))  # ties: the first (centre line, fastest)
    order = np.lexsort((proposals.target_speeds, -scores.no_at_fault_collision * scores.drivable_area,
                        -scores.no_at_fault_collision))
    return int(order[0])
