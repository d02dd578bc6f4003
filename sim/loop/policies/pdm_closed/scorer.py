"""PDM-Closed's scorer (tuplan_garage's PDMScorer): nuPlan's closed-loop terms of every simulated
proposal against the others' forecasts, with nuPlan's rules (sim/rules/), and the choice among them.

Multipliers: no at-fault collision, drivable-area compliance, driving-direction compliance.
Weighted mean of progress (5), TTC within bound (5) and comfort (2); the total is the product of
the multipliers and the weighted mean. Per term, as published:
- no at-fault collision: the first state at which the ego's box overlaps an agent's box is
  classified (sim/rules/collisions.collision_type); a contact the ego is not at fault for (the
  ego stopped, the agent behind it, a lateral contact while the ego is in one lane) makes the
  agent ignored afterwards; an at-fault one scores 0;
- drivable area: 0 when a corner of some state's box lies on no lane strip or junction pavement
  (no tolerance), or its centre leaves the lane highway-env assigns it (ego_areas.py);
- driving direction: the longest stretch driven with the centre off every on-route lane, 1 below
  2 m, 0.5 below 6 m, else 0 (sim/rules/driving_direction.oncoming_distance_m);
- progress: the distance along the centre line from the first state to the last, times the
  multipliers, over the largest such distance (all 1 where that is below MIN_PROGRESS_M, 0 for the
  proposals a multiplier zeroes);
- TTC: each state's box moved at its speed along its heading by each of TTC_PROBE_STEPS, against
  the agents at that later step; the first such overlap with an agent counts (score 0) where the
  agent is ahead of the rear axle (30 degree cone), or not behind it (150 degrees) while the ego is
  in several lanes, off the drivable area or in an intersection; otherwise the agent is ignored
  afterwards. States slower than TTC_STOPPED_SPEED_MPS are skipped;
- comfort: nuPlan's six checks (sim/rules/comfort.py) on the states' applied accelerations
  (longitudinal; the bicycle's lateral acceleration is 0, as in the published states) and headings.
Forecasts with several modes (pdm-closed-pioformer) give each agent's collision and TTC events in
expectation over its modes: P(no event) = prod_agents (1 - sum_k p_k event_k).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.boxes import box_corners, boxes_overlap
from sim.loop.policies.pdm_closed.ego_areas import BoxAreas
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.proposals import Proposals
from sim.rules.collisions import at_fault, collision_type, is_agent_ahead, is_agent_behind
from sim.rules.comfort import COMFORT_CHECKS, comfort_extremes, comfort_passes, comfort_signals_from_acceleration
from sim.rules.driving_direction import oncoming_distance_m, oncoming_scores
from sim.rules.ttc import TTC_STOPPED_SPEED_MPS

#: The published weights of the averaged terms.
WEIGHT_PROGRESS, WEIGHT_TTC, WEIGHT_COMFORT = 5.0, 5.0, 2.0
#: Below this progress of the best proposal [m] every passing proposal's progress scores 1.
MIN_PROGRESS_M = 0.1
#: TTC: each state projected this many steps ahead at constant velocity (0 to 0.9 s).
TTC_PROBE_STEPS = (0, 3, 6, 9)
#: The box-by-box overlap test's pre-filter keeps this much more room than geometry needs [m].
OVERLAP_FILTER_MARGIN_M = 1e-6


@dataclass
class Scores:
    """Per proposal [P]: the multipliers, the weighted terms, the total, and the first step of an
    at-fault collision and of a TTC violation (inf: none)."""

    no_at_fault_collision: np.ndarray  #: expected, 1 - P(at-fault collision)
    drivable_area: np.ndarray
    driving_direction: np.ndarray
    progress: np.ndarray
    ttc: np.ndarray  #: expected, 1 - P(TTC violation)
    comfort: np.ndarray
    total: np.ndarray
    collision_step: np.ndarray
    ttc_step: np.ndarray


@dataclass
class AgentTracks:
    """The agents' states at the proposals' steps and beyond (step 0: now): centres [M, K, T, 2],
    headings and speeds [M, K, T], sizes [M, 2], mode probabilities [M, K]."""

    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    size: np.ndarray
    probs: np.ndarray

    @classmethod
    def of(cls, forecast: Forecast) -> "AgentTracks":
        xy = np.concatenate([np.broadcast_to(forecast.now[:, None, None], forecast.traj[:, :, :1].shape),
                             forecast.traj], axis=2)
        heading = np.concatenate([forecast.heading[:, :, :1], forecast.heading], axis=2)
        speed = np.linalg.norm(forecast.velocity, axis=-1)
        return cls(xy=xy, heading=heading, speed=np.concatenate([speed[:, :, :1], speed], axis=2),
                   size=forecast.size, probs=forecast.probs)

    def distinct_modes(self) -> "AgentTracks":
        """These tracks with mode 0 alone where every agent's modes are all the same (the constant-velocity
        forecasts' identical modes; their probabilities kept), else these tracks: each mode's events are a
        function of that mode alone, so they are found once and repeated over the modes (`over_modes`)."""
        K = self.xy.shape[1]
        same = all(np.array_equal(a, np.broadcast_to(a[:, :1], a.shape)) for a in (self.xy, self.heading, self.speed))
        if K == 1 or not same:
            return self
        return AgentTracks(xy=self.xy[:, :1], heading=self.heading[:, :1], speed=self.speed[:, :1], size=self.size,
                           probs=self.probs)

    def boxes(self, steps: np.ndarray) -> np.ndarray:
        """Corners [M, K, len(steps), 4, 2] at `steps` (clipped to the last forecast step)."""
        s = np.minimum(steps, self.xy.shape[2] - 1)
        return box_corners(self.xy[:, :, s], self.heading[:, :, s], self.size[:, None, None, 0],
                           self.size[:, None, None, 1])


def over_modes(events: np.ndarray, modes: int) -> np.ndarray:
    """Per-mode events [P, M, k] found on k of `modes` identical modes (k 1 or `modes`) -> [P, M, modes]."""
    return events if events.shape[2] == modes else np.repeat(events, modes, axis=2)


def agent_event_probability(event: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """P(an event with some agent) [P] from per-mode events [P, M, K] in {0, 1} and mode probabilities
    [M, K] (agents independent): 1 - prod_m (1 - sum_k p_mk event_pmk)."""
    if event.shape[1] == 0:
        return np.zeros(event.shape[0])
    per_agent = (event * probs[None]).sum(-1).clip(0.0, 1.0)  # [P, M]
    return 1.0 - np.prod(1.0 - per_agent, axis=1)


def _within_ego_rectangle(ego_boxes: np.ndarray, rel: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """[P, M, K, S] bool: the agent centres rel [P, M, K, S, 2] (from the ego's centres) that lie in the
    ego's box [P, S, 4, 2] grown by the agent's half diagonal (reach [M] less the ego's) on every side
    (plus OVERLAP_FILTER_MARGIN_M): a box can only overlap the ego's with its centre there, so the
    pairs outside need no box-by-box test."""
    along = ego_boxes[..., 0, :] - ego_boxes[..., 3, :]  # [P, S, 2] rear-left to front-left
    across = ego_boxes[..., 0, :] - ego_boxes[..., 1, :]  # front-right to front-left
    half_length = 0.5 * np.hypot(along[..., 0], along[..., 1])
    half_width = 0.5 * np.hypot(across[..., 0], across[..., 1])
    unit_along = along / np.maximum(2.0 * half_length, OVERLAP_FILTER_MARGIN_M)[..., None]
    unit_across = across / np.maximum(2.0 * half_width, OVERLAP_FILTER_MARGIN_M)[..., None]
    grow = (reach[None, :, None, None] - np.hypot(half_length, half_width)[:, None, None]) + OVERLAP_FILTER_MARGIN_M
    ahead = np.abs(rel[..., 0] * unit_along[:, None, None, :, 0] + rel[..., 1] * unit_along[:, None, None, :, 1])
    side = np.abs(rel[..., 0] * unit_across[:, None, None, :, 0] + rel[..., 1] * unit_across[:, None, None, :, 1])
    return (ahead <= half_length[:, None, None] + grow) & (side <= half_width[:, None, None] + grow)


def first_overlaps(ego_boxes: np.ndarray, ego_xy: np.ndarray, agent_boxes: np.ndarray, agent_xy: np.ndarray,
                   reach: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The first index along the last axis [P, M, K] (-1: none) at which ego boxes [P, S, 4, 2]
    (centres [P, S, 2]) overlap agent boxes [M, K, S, 4, 2] (centres [M, K, S, 2]), among the
    indices `valid` [P, S] allows; only pairs closer than `reach` [M] are tested box by box."""
    rel = agent_xy[None] - ego_xy[:, None, None]  # [P, M, K, S, 2]
    near = ((rel ** 2).sum(-1) < (reach ** 2)[None, :, None, None]) & valid[:, None, None]
    near &= _within_ego_rectangle(ego_boxes, rel, reach)
    hit = np.zeros(near.shape, bool)
    p, m, k, s = np.nonzero(near)
    if len(p):
        hit[p, m, k, s] = boxes_overlap(ego_boxes[p, s], agent_boxes[m, k, s])
    return np.where(hit.any(-1), np.argmax(hit, axis=-1), -1)


def _reach(ego_size: tuple[float, float], size: np.ndarray) -> np.ndarray:
    """Centre distance [M] beyond which the boxes cannot touch: the half diagonals summed."""
    return 0.5 * (np.hypot(*ego_size) + np.hypot(size[:, 0], size[:, 1]))


def at_fault_collisions(proposals: Proposals, agents: AgentTracks, areas: BoxAreas,
                        ego_size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(at-fault events [P, M, K] in {0, 1}, their step [P, M, K], inf for none): each agent's first
    contact with each proposal, classified by nuPlan's rule."""
    st = proposals.states
    S = st.shape[1]
    ego_boxes = box_corners(st[..., :2], st[..., 2], ego_size[0], ego_size[1])
    first = first_overlaps(ego_boxes, st[..., :2], agents.boxes(np.arange(S)), agents.xy[:, :, :S],
                           _reach(ego_size, agents.size), np.ones(st.shape[:2], bool))
    event = np.zeros(first.shape)
    step = np.full(first.shape, np.inf)
    for p, m, k in zip(*np.nonzero(first >= 0)):
        s = first[p, m, k]
        other = np.array([*agents.xy[m, k, s], agents.heading[m, k, s], agents.speed[m, k, s]])
        kind = collision_type(st[p, s], other, np.asarray(ego_size), agents.size[m])
        if at_fault(kind, bool(areas.multiple_lanes[p, s]), bool(areas.off_drivable[p, s])):
            event[p, m, k], step[p, m, k] = 1.0, s
    return event, step


def ttc_violations(proposals: Proposals, agents: AgentTracks, areas: BoxAreas, ego_size: tuple[float, float],
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(TTC events [P, M, K] in {0, 1}, their step [P, M, K], inf for none; see the module docstring)."""
    st, rear = proposals.states, proposals.bicycle
    P, S = st.shape[:2]
    F = len(TTC_PROBE_STEPS)
    probe = np.asarray(TTC_PROBE_STEPS)
    v = rear[..., 3]
    shift = (v[..., None] * probe * dt)[..., None] * np.stack([np.cos(st[..., 2]), np.sin(st[..., 2])], -1)[:, :, None]
    ego_xy = (st[..., None, :2] + shift).reshape(P, S * F, 2)  # [(state, probe) in order]
    ego_boxes = box_corners(ego_xy, np.repeat(st[..., 2], F, axis=1), ego_size[0], ego_size[1])
    later = (np.arange(S)[:, None] + probe[None]).reshape(-1)  # the agents' step of each (state, probe)
    moving = np.repeat(v >= TTC_STOPPED_SPEED_MPS, F, axis=1)
    agent_xy = agents.xy[:, :, np.minimum(later, agents.xy.shape[2] - 1)]
    first = first_overlaps(ego_boxes, ego_xy, agents.boxes(later), agent_xy, _reach(ego_size, agents.size), moving)
    event = np.zeros(first.shape)
    step = np.full(first.shape, np.inf)
    p, m, k = np.nonzero(first >= 0)
    if len(p):
        s = first[p, m, k] // F
        centre = agent_xy[m, k, first[p, m, k]]
        ahead = is_agent_ahead(rear[p, s, :2], rear[p, s, 2], centre)
        behind = is_agent_behind(rear[p, s, :2], rear[p, s, 2], centre)
        exposed = areas.multiple_lanes[p, s] | areas.off_drivable[p, s] | areas.intersection[p, s]
        counted = ahead | (exposed & ~behind)
        event[p[counted], m[counted], k[counted]] = 1.0
        step[p[counted], m[counted], k[counted]] = s[counted]
    return event, step


def progress_scores(proposals: Proposals, multiplier: np.ndarray) -> np.ndarray:
    """Progress [P] along the centre line, times the multipliers [P], over the best (see the module docstring)."""
    raw = np.clip(proposals.arclength[:, -1] - proposals.arclength[:, 0], 0.0, None) * multiplier
    best = float(raw.max())
    if best > MIN_PROGRESS_M:
        return raw / best
    return np.where(multiplier == 0.0, 0.0, 1.0)


def comfort_scores(proposals: Proposals, dt: float) -> np.ndarray:
    """1 where the proposal passes all six comfort checks, from its applied accelerations and headings [P]."""
    bicycle = proposals.bicycle
    signals = comfort_signals_from_acceleration(bicycle[..., 4], np.zeros_like(bicycle[..., 4]), bicycle[..., 2], dt)
    passes = comfort_passes(comfort_extremes(signals))
    return np.logical_and.reduce([passes[c] for c in COMFORT_CHECKS]).astype(float)


def score_proposals(proposals: Proposals, forecast: Forecast, areas: BoxAreas, ego_size: tuple[float, float],
                    dt: float) -> Scores:
    """The published terms of every proposal against the forecast, given its boxes' areas [P, H + 1]."""
    agents = AgentTracks.of(forecast)
    distinct, K = agents.distinct_modes(), agents.probs.shape[1]
    collide, collide_step = (over_modes(e, K) for e in at_fault_collisions(proposals, distinct, areas, ego_size))
    no_collision = 1.0 - agent_event_probability(collide, agents.probs)
    drivable = (~areas.off_drivable.any(axis=1)).astype(float)
    step_m = np.concatenate([np.zeros((len(proposals.states), 1)),
                             np.linalg.norm(np.diff(proposals.states[..., :2], axis=1), axis=-1)], axis=1)
    direction = oncoming_scores(oncoming_distance_m(step_m, areas.oncoming))
    multiplier = no_collision * drivable * direction
    ttc_event, ttc_step = (over_modes(e, K) for e in ttc_violations(proposals, distinct, areas, ego_size, dt))
    ttc = 1.0 - agent_event_probability(ttc_event, agents.probs)
    progress = progress_scores(proposals, multiplier)
    comfort = comfort_scores(proposals, dt)
    weighted = (WEIGHT_PROGRESS * progress + WEIGHT_TTC * ttc + WEIGHT_COMFORT * comfort) / (
        WEIGHT_PROGRESS + WEIGHT_TTC + WEIGHT_COMFORT)
    likely = agents.probs[None] > 0  # modes that count for the time to a collision
    return Scores(no_at_fault_collision=no_collision, drivable_area=drivable, driving_direction=direction,
                  progress=progress, ttc=ttc, comfort=comfort, total=multiplier * weighted,
                  collision_step=np.where(likely, collide_step, np.inf).min(axis=(1, 2), initial=np.inf),
                  ttc_step=np.where(likely, ttc_step, np.inf).min(axis=(1, 2), initial=np.inf))


def choose_proposal(scores: Scores) -> int:
    """The best total, the first on ties (the published order: the centre line's, slowest first)."""
    return int(np.argmax(scores.total))
