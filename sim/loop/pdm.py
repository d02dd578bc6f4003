"""`pdm-closed`: nuPlan's rule-based anchor (Dauner et al., CoRL 2023, "Parting with Misconceptions
about Learning-based Vehicle Motion Planning"), on our scenes.

Each step:
1. Proposals: the centre line of the ego's lane continued along its route (EgoRoute's first
   reference line), shifted by each of `PdmConfig.lateral_offsets` (-1, 0, +1 m), times an IDM
   target speed of each of `PdmConfig.speed_fractions` (20-100 %) of the line's speed limit:
   15 proposals.
2. Each proposal is simulated `horizon_steps` (4 s at 10 Hz) with highway-env's kinematic bicycle
   (`bicycle_step`, the update of planner/dynamics.py, vectorised over proposals): pure pursuit
   on the shifted line for the steering, IDM for the acceleration, its leader the nearest
   constant-velocity forecast ahead within the ego's corridor along the line.
3. Each simulated proposal is scored against the others' forecasts with nuPlan's closed-loop
   terms (`score_proposals`): multipliers no at-fault collision and drivable-area compliance;
   weighted mean of TTC within bound (5), progress relative to the best proposal (5), speed-
   limit compliance (4) and comfort (2; the six checks of sim/loop/comfort.py).
   Forecasts with several modes (pdm-closed-pioformer) give each agent's terms in expectation
   over its modes: P(no at-fault collision) = prod_agents (1 - sum_k p_k collides_k).
4. The best-scoring proposal's first control is driven.

`pdm-closed` scores against constant-velocity forecasts (4 s); `pdm-closed-pioformer` scores the
same proposals against a learned predictor's forecasts (all modes by probability; its 3 s
continued to 4 s at each mode's last velocity).

Perception: PDM sees every vehicle within PERCEPTION_RADIUS_M of the ego (constant velocity),
wider than the predictors' 50 m scene crop (sim/data/extract.py), which is shorter than the
stopping distance at highway speed (30 m/s at 5 m/s^2: 90 m). The learned variant scores the
agents its predictor forecasts with those forecasts and the rest at constant velocity.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from predictor.prediction import Prediction
from planner.config import HIGHWAY_ENV_WHEELBASE
from predictor.sample import FUTURE_STEPS, STEP_S
from sim.loop.comfort import comfortable
from sim.loop.policies import CLOSED_LOOP_PLANNER_OVERRIDES
from sim.loop.policy import Decision, Observation, Policy, PolicyContext
from sim.scene.boxes import box_corners, boxes_overlap
from sim.scene.geometry import project_on_segments

#: Published PDM-Closed: 3 lateral offsets x 5 target speeds, 4 s at 10 Hz.
LATERAL_OFFSETS_M = (0.0, -1.0, 1.0)  # the centre line first: ties go to it
SPEED_FRACTIONS = (1.0, 0.8, 0.6, 0.4, 0.2)
HORIZON_STEPS = 40
#: nuPlan's CLS weights (sim/shared notes closed-loop.md).
WEIGHT_TTC, WEIGHT_PROGRESS, WEIGHT_SPEED_LIMIT, WEIGHT_COMFORT = 5.0, 5.0, 4.0, 2.0
#: nuPlan: TTC within 0.95 s is a violation; we probe the constant-velocity projection at these times [s].
TTC_BOUND_S = 0.95
TTC_PROBES_S = (0.25, 0.5, 0.75, 0.95)
#: nuPlan's speed-limit compliance: mean over-speed of this much [m/s] scores 0.
MAX_OVERSPEED_MPS = 2.23
#: nuPlan: stopped means speed <= 0.05 m/s.
STOPPED_SPEED_MPS = 0.05
#: Below this progress of the best proposal [m] every proposal's progress scores 1 (nuPlan: 0.1 m).
MIN_PROGRESS_M = 0.1
#: The ego's rear axle lies this far behind its centre [m] (nuPlan's vehicle: 1.46 m); an agent
#: whose centre is behind it hit the ego from behind (ACTIVE_REAR, never at fault).
REAR_AXLE_BEHIND_CENTRE_M = 1.46
#: PDM's perception range [m]: 4 s at highway-env's 30 m/s motorway limit.
PERCEPTION_RADIUS_M = 120.0
#: Searching a proposal's projection this far around its last arc length [m] (40 m/s x 0.1 s = 4 m).
PROJECTION_REACH_M = 10.0
#: Centre lines are extended straight this far beyond the route's end [m], so proposals never run out.
LINE_EXTENSION_M = 60.0


@dataclass(frozen=True)
class IdmParameters:
    """The proposals' longitudinal model (Treiber's IDM)."""

    max_acceleration: float = 1.5  #: a [m/s^2] (within nuPlan's 2.40 comfort bound)
    comfortable_deceleration: float = 3.0  #: b [m/s^2]
    time_headway: float = 1.5  #: T [s]
    min_gap: float = 2.0  #: s0, bumper to bumper [m]
    exponent: float = 4.0  #: delta
    #: A forecast counts as the leader when its centre is within this much of the ego's corridor
    #: (half the widths summed) laterally [m].
    corridor_margin: float = 0.5


@dataclass(frozen=True)
class TrackerParameters:
    """Pure pursuit on the shifted centre line."""

    min_lookahead_m: float = 6.0
    lookahead_time_s: float = 0.8  #: lookahead = max(min_lookahead_m, lookahead_time_s * v)


@dataclass(frozen=True)
class PdmConfig:
    lateral_offsets: tuple[float, ...] = LATERAL_OFFSETS_M
    speed_fractions: tuple[float, ...] = SPEED_FRACTIONS
    horizon_steps: int = HORIZON_STEPS
    idm: IdmParameters = field(default_factory=IdmParameters)
    tracker: TrackerParameters = field(default_factory=TrackerParameters)
    #: Proposals' acceleration bounds [m/s^2]: the closed-loop planner's (sim/loop/policies.py).
    acceleration_range: tuple[float, float] = CLOSED_LOOP_PLANNER_OVERRIDES["acceleration_range"]
    #: Lane samples for the drivable area, every this many metres; a box corner is on the road
    #: within half the lane's width plus the tolerance of a lane sample [m].
    drivable_spacing_m: float = 1.0
    drivable_tolerance_m: float = 0.25
    perception_radius_m: float = PERCEPTION_RADIUS_M

    def __post_init__(self) -> None:
        if not self.lateral_offsets or not self.speed_fractions:
            raise ValueError("PdmConfig.lateral_offsets and speed_fractions must not be empty, e.g. (-1, 0, 1)")
        if any(not 0.0 < f <= 1.5 for f in self.speed_fractions):
            raise ValueError(f"PdmConfig.speed_fractions={self.speed_fractions} must lie in (0, 1.5], e.g. 0.2-1.0")
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 2):
            raise ValueError(f"PdmConfig.horizon_steps={self.horizon_steps!r} must be an int >= 2, e.g. 40")
        lo, hi = self.acceleration_range
        if not lo < 0 < hi:
            raise ValueError(f"PdmConfig.acceleration_range={self.acceleration_range} must satisfy min < 0 < max")


# --------------------------------------------------------------------------- geometry
def bicycle_step(state: np.ndarray, accel: np.ndarray, steer: np.ndarray, dt: float, wheelbase: float) -> np.ndarray:
    """One explicit-Euler step of highway-env's kinematic bicycle (planner/dynamics.py), vectorised;
    the speed held at 0 (no reversing, like the scenes and the planner's rollout).

    state [P, 4] (x, y, psi, v); accel, steer [P] -> [P, 4].
    """
    x, y, psi, v = state.T
    beta = np.arctan(0.5 * np.tan(steer))
    return np.stack([x + v * np.cos(psi + beta) * dt, y + v * np.sin(psi + beta) * dt,
                     psi + v * np.sin(beta) / (0.5 * wheelbase) * dt, np.maximum(0.0, v + accel * dt)], axis=1)


@dataclass
class CentreLine:
    """A polyline (points [W, 2]) with arc length, unit segment tangents and speed limits; lateral
    offsets are along the left normal (-t_y, t_x)."""

    points: np.ndarray
    arclength: np.ndarray  #: [W]
    tangent: np.ndarray  #: [W, 2] of the segment starting at each point (last: the previous one's)
    speed_limit: np.ndarray  #: [W]

    @classmethod
    def build(cls, points: np.ndarray, speed_limit: np.ndarray, extension: float = LINE_EXTENSION_M) -> "CentreLine":
        pts = np.asarray(points, np.float64)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts, limit = pts[keep], np.asarray(speed_limit, np.float64)[keep]
        if len(pts) < 2:
            raise ValueError(f"PDM centre line needs >= 2 distinct points, got {len(pts)}")
        end_dir = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
        pts = np.vstack([pts, pts[-1] + extension * end_dir])
        limit = np.append(limit, limit[-1])
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        tangent = seg / length[:, None]
        return cls(points=pts, arclength=np.concatenate([[0.0], np.cumsum(length)]),
                   tangent=np.vstack([tangent, tangent[-1:]]), speed_limit=limit)

    def project(self, xy: np.ndarray, s_range: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(arc length, signed lateral offset, + to the left normal) of points xy [..., 2]; with
        `s_range` only the segments overlapping that arc-length interval are searched."""
        xy = np.asarray(xy, np.float64)
        flat = xy.reshape(-1, 2)
        lo, hi = 0, len(self.points) - 1
        if s_range is not None:
            lo = max(0, int(np.searchsorted(self.arclength, s_range[0], side="right")) - 1)
            hi = min(hi, max(lo + 1, int(np.searchsorted(self.arclength, s_range[1])) ))
        p0, seg = self.points[lo:hi], np.diff(self.points[lo:hi + 1], axis=0)  # [w, 2]
        seg_len = self.arclength[lo + 1:hi + 1] - self.arclength[lo:hi]  # [w]
        t, distance = project_on_segments(flat[:, None, :], p0[None], seg[None])  # [n, w]
        i = np.argmin(distance, axis=1)  # [n] nearest segment
        rows = np.arange(len(flat))
        s = self.arclength[lo + i] + t[rows, i] * seg_len[i]
        tan = seg[i] / seg_len[i, None]
        r = flat - p0[i]
        lateral = tan[:, 0] * r[:, 1] - tan[:, 1] * r[:, 0]
        return s.reshape(xy.shape[:-1]), lateral.reshape(xy.shape[:-1])

    def at(self, s: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Points [..., 2] at arc length s [...] shifted by `offset` [...] along the left normal."""
        s = np.clip(s, 0.0, self.arclength[-1])
        x = np.interp(s, self.arclength, self.points[:, 0])
        y = np.interp(s, self.arclength, self.points[:, 1])
        i = np.clip(np.searchsorted(self.arclength, s, side="right") - 1, 0, len(self.tangent) - 1)
        tx, ty = self.tangent[i, 0], self.tangent[i, 1]
        return np.stack([x - offset * ty, y + offset * tx], axis=-1)

    def limit_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.arclength, self.speed_limit)


class DrivableArea:
    """The road's lanes sampled every `spacing` m in a KD-tree: a point is drivable when its nearest
    lane sample is within half that lane's width plus `tolerance`."""

    def __init__(self, network, spacing: float, tolerance: float) -> None:
        from scipy.spatial import cKDTree

        from sim.scene.lanes import sample_lane

        pts, half = [], []
        for lane in network.lanes_list():
            p = sample_lane(lane, spacing)
            pts.append(p)
            half.append(np.full(len(p), 0.5 * float(lane.width_at(0.0))))
        self._tree = cKDTree(np.concatenate(pts))
        self._limit = np.concatenate(half) + tolerance

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """[...] bool for points xy [..., 2]."""
        xy = np.asarray(xy, np.float64)
        d, i = self._tree.query(xy.reshape(-1, 2))
        return (d <= self._limit[i]).reshape(xy.shape[:-1])


# --------------------------------------------------------------------------- forecasts
@dataclass
class Forecast:
    """The others' forecasts, PDM's horizon: positions [M, K, H, 2], probabilities [M, K] (rows sum
    to 1), headings [M, K, H] (from motion; the current heading where a mode stands), sizes [M, 2]."""

    traj: np.ndarray
    probs: np.ndarray
    heading: np.ndarray
    size: np.ndarray
    now: np.ndarray  #: [M, 2] positions at the current step
    velocity: np.ndarray  #: [M, K, H, 2] per-step velocity [m/s] (the step's displacement / dt)
    ids: np.ndarray  #: [M] vehicle ids

    def merged_with(self, other: "Forecast") -> "Forecast":
        """These forecasts plus `other`'s agents that these lack (by id); the fewer modes are padded
        with copies of the last one at probability 0."""
        extra = ~np.isin(other.ids, self.ids)
        K = max(self.probs.shape[1], other.probs.shape[1])

        def modes(a: np.ndarray) -> np.ndarray:  # [M, k, ...] -> [M, K, ...]
            return a if a.shape[1] == K else np.concatenate([a, np.repeat(a[:, -1:], K - a.shape[1], axis=1)], 1)

        def probs(p: np.ndarray) -> np.ndarray:
            return np.pad(p, ((0, 0), (0, K - p.shape[1])))

        return Forecast(
            traj=np.concatenate([modes(self.traj), modes(other.traj[extra])]),
            probs=np.concatenate([probs(self.probs), probs(other.probs[extra])]),
            heading=np.concatenate([modes(self.heading), modes(other.heading[extra])]),
            size=np.concatenate([self.size, other.size[extra]]),
            now=np.concatenate([self.now, other.now[extra]]),
            velocity=np.concatenate([modes(self.velocity), modes(other.velocity[extra])]),
            ids=np.concatenate([self.ids, other.ids[extra]]))

    @classmethod
    def from_prediction(cls, prediction: Prediction, scene: dict, horizon: int, step_s: float = STEP_S) -> "Forecast":
        """The predicted agents but the ego; modes shorter than `horizon` continue at their last velocity."""
        ego = int(scene["ego"])
        rows = np.flatnonzero(np.asarray(prediction.predicted, bool) & (np.arange(prediction.num_agents) != ego))
        traj = np.asarray(prediction.traj, np.float64)[rows]  # [M, K, T, 2]
        probs = np.asarray(prediction.probs, np.float64)[rows]
        now = np.asarray(scene["agent_pos"], np.float64)[rows, -1]  # [M, 2]
        heading_now = np.asarray(scene["agent_heading"], np.float64)[rows, -1]
        ok = np.all(np.isfinite(traj), axis=(2, 3)) & np.isfinite(probs) & (probs > 0)
        probs = np.where(ok, probs, 0.0)
        keep = probs.sum(1) > 0
        traj, probs, now, heading_now, rows = traj[keep], probs[keep], now[keep], heading_now[keep], rows[keep]
        traj = np.where(ok[keep][..., None, None], traj, now[:, None, None, :])
        probs = probs / probs.sum(1, keepdims=True)
        T = traj.shape[2]
        if T < horizon:
            last_v = traj[:, :, -1] - (traj[:, :, -2] if T >= 2 else now[:, None])
            ahead = np.arange(1, horizon - T + 1)[None, None, :, None]
            traj = np.concatenate([traj, traj[:, :, -1:] + last_v[:, :, None] * ahead], axis=2)
        traj = traj[:, :, :horizon]
        full = np.concatenate([np.broadcast_to(now[:, None, None], traj[:, :, :1].shape), traj], axis=2)
        step = np.diff(full, axis=2)  # [M, K, H, 2]
        moving = np.linalg.norm(step, axis=-1) > 1e-3
        heading = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), heading_now[:, None, None])
        size = np.asarray(scene["agent_size"], np.float64)[rows]
        ids = np.asarray(scene["agent_id"])[rows]
        return cls(traj=traj, probs=probs, heading=heading, size=size, now=now, velocity=step / step_s, ids=ids)

    @property
    def num_agents(self) -> int:
        return int(self.traj.shape[0])


# --------------------------------------------------------------------------- proposals
@dataclass
class Proposals:
    """Simulated proposals: states [P, H + 1, 4] (the current state first), controls [P, H, 2],
    offsets and target speeds [P], arc length along the centre line [P, H + 1]."""

    states: np.ndarray
    controls: np.ndarray
    offsets: np.ndarray
    target_speeds: np.ndarray
    arclength: np.ndarray


def simulate_proposals(state0: np.ndarray, line: CentreLine, leaders: Forecast, config: PdmConfig,
                       ego_size: tuple[float, float], steering_range: tuple[float, float],
                       step_s: float, wheelbase: float = HIGHWAY_ENV_WHEELBASE) -> Proposals:
    """Every (offset, target speed) proposal simulated `config.horizon_steps` steps (see the module docstring).

    `leaders`: the forecasts IDM follows (constant velocity in PDM-Closed), their most probable mode.
    """
    H = config.horizon_steps
    offsets = np.repeat(np.asarray(config.lateral_offsets, np.float64), len(config.speed_fractions))
    fractions = np.tile(np.asarray(config.speed_fractions, np.float64), len(config.lateral_offsets))
    P = len(offsets)
    s0, _ = line.project(state0[None, :2])
    target = fractions * float(line.limit_at(s0)[0])
    idm, trk = config.idm, config.tracker
    length, width = ego_size
    # Leaders along the line: arc length, lateral, speed along the line, per forecast step.
    M = leaders.num_agents
    top = np.argmax(leaders.probs, axis=1)
    lead_xy = np.concatenate([leaders.now[:, None], leaders.traj[np.arange(M), top]], axis=1)  # [M, H + 1, 2]
    lead_s, lead_l = line.project(lead_xy) if M else (np.zeros((0, H + 1)), np.zeros((0, H + 1)))
    lead_v = np.gradient(lead_s, step_s, axis=1) if M else lead_s
    lead_len, lead_half_w = leaders.size[:, 0], 0.5 * leaders.size[:, 1]

    states = np.empty((P, H + 1, 4))
    controls = np.empty((P, H, 2))
    arclength = np.empty((P, H + 1))
    states[:, 0] = state0
    x = np.repeat(state0[None], P, axis=0)
    beta_prev = np.zeros(P)
    a_lo, a_hi = config.acceleration_range
    d_lo, d_hi = steering_range
    sqrt_ab = 2.0 * np.sqrt(idm.max_acceleration * idm.comfortable_deceleration)
    s_prev = np.full(P, float(s0[0]))
    for t in range(H):
        # A step moves at most v dt (< PROJECTION_REACH_M at highway-env's top speed) along the line.
        s, lateral = line.project(x[:, :2], (s_prev.min() - PROJECTION_REACH_M, s_prev.max() + PROJECTION_REACH_M))
        s_prev = s
        arclength[:, t] = s
        v = np.maximum(x[:, 3], 0.0)
        # Lateral: pure pursuit towards the shifted line (centre reference point, slip angle beta).
        lookahead = np.maximum(trk.min_lookahead_m, trk.lookahead_time_s * v)
        goal = line.at(s + lookahead, offsets)
        alpha = np.arctan2(goal[:, 1] - x[:, 1], goal[:, 0] - x[:, 0]) - (x[:, 2] + beta_prev)
        alpha = np.arctan2(np.sin(alpha), np.cos(alpha))
        curvature = 2.0 * np.sin(alpha) / np.linalg.norm(goal - x[:, :2], axis=1).clip(1e-3)
        beta = np.arcsin(np.clip(curvature * 0.5 * wheelbase, -1.0, 1.0))
        steer = np.clip(np.arctan(2.0 * np.tan(beta)), d_lo, d_hi)
        beta_prev = np.arctan(0.5 * np.tan(steer))
        # Longitudinal: IDM behind the nearest forecast ahead in the ego's corridor at this step.
        gap = np.full(P, np.inf)
        dv = np.zeros(P)
        if M:
            ahead = lead_s[None, :, t] > s[:, None]  # [P, M]
            corridor = np.abs(lead_l[None, :, t] - lateral[:, None]) < 0.5 * width + lead_half_w[None] \
                + idm.corridor_margin
            g = lead_s[None, :, t] - s[:, None] - 0.5 * (length + lead_len[None])
            g = np.where(ahead & corridor, g, np.inf)
            j = np.argmin(g, axis=1)
            gap = g[np.arange(P), j]
            dv = np.where(np.isfinite(gap), v - lead_v[j, t], 0.0)
        desired = idm.min_gap + np.maximum(0.0, v * idm.time_headway + v * dv / sqrt_ab)
        interaction = np.where(np.isfinite(gap), (desired / np.maximum(gap, 1e-2)) ** 2, 0.0)
        free = 1.0 - (v / np.maximum(target, 1e-3)) ** idm.exponent
        accel = np.clip(idm.max_acceleration * (free - interaction), a_lo, a_hi)
        accel = np.maximum(accel, -v / step_s)  # stop at v = 0, never reverse
        controls[:, t] = np.stack([accel, steer], axis=1)
        x = bicycle_step(x, accel, steer, step_s, wheelbase)
        states[:, t + 1] = x
    arclength[:, H] = line.project(x[:, :2], (s_prev.min() - PROJECTION_REACH_M,
                                              s_prev.max() + PROJECTION_REACH_M))[0]
    return Proposals(states=states, controls=controls, offsets=offsets, target_speeds=target, arclength=arclength)


# --------------------------------------------------------------------------- scoring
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
        return {k: np.asarray(v).round(6).tolist() for k, v in asdict(self).items()}


def _agent_event_probability(hit: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """P(an event with any agent) [P] from per-mode events hit [P, M, K] and probabilities [M, K],
    agents independent: 1 - prod_m (1 - sum_k p_mk hit_pmk)."""
    if hit.shape[1] == 0:
        return np.zeros(hit.shape[0])
    per_agent = (hit * probs[None]).sum(-1).clip(0.0, 1.0)  # [P, M]
    return 1.0 - np.prod(1.0 - per_agent, axis=1)


def _at_fault_overlaps(ego_xy, ego_psi, ego_v, ego_size, agent_xy, agent_psi, agent_size) -> np.ndarray:
    """Whether the ego's box overlaps each agent's at each step, and the ego is blamed (nuPlan's rules,
    lateral contacts counted at fault): ego [P, S, ...], agents [M, K, S, ...] -> [P, M, K, S] bool.

    Not at fault: the ego stopped (<= 0.05 m/s), or the agent's centre behind the ego's rear axle.
    Only pairs whose centres are closer than their half diagonals summed are tested box by box.
    """
    P, S = ego_xy.shape[:2]
    M, K = agent_xy.shape[:2]
    out = np.zeros((P, M, K, S), bool)
    if M == 0:
        return out
    rel = agent_xy[None] - ego_xy[:, None, None]  # [P, M, K, S, 2]
    reach = 0.5 * (np.hypot(*ego_size) + np.hypot(agent_size[:, 0], agent_size[:, 1]))  # [M]
    near = (rel ** 2).sum(-1) < (reach ** 2)[None, :, None, None]
    if not near.any():
        return out
    p, m, k, s = np.nonzero(near)
    ego_box = box_corners(ego_xy[p, s], ego_psi[p, s], ego_size[0], ego_size[1])
    agent_box = box_corners(agent_xy[m, k, s], agent_psi[m, k, s], agent_size[m, 0], agent_size[m, 1])
    hit = boxes_overlap(ego_box, agent_box)
    psi = ego_psi[p, s]
    along = rel[p, m, k, s, 0] * np.cos(psi) + rel[p, m, k, s, 1] * np.sin(psi)
    blamed = (ego_v[p, s] > STOPPED_SPEED_MPS) & (along >= -REAR_AXLE_BEHIND_CENTRE_M)
    out[p, m, k, s] = hit & blamed
    return out


def score_proposals(proposals: Proposals, forecast: Forecast, line: CentreLine, drivable: DrivableArea,
                    ego_size: tuple[float, float], step_s: float) -> Scores:
    """nuPlan's closed-loop terms of every proposal against the forecast (module docstring, step 3)."""
    st = proposals.states[:, 1:]  # [P, H, 4] future states, aligned with the forecast steps
    P, H = st.shape[:2]
    xy, psi, v = st[..., :2], st[..., 2], st[..., 3]
    # Multiplier: no at-fault collision.
    collide = _at_fault_overlaps(xy, psi, v, ego_size, forecast.traj, forecast.heading, forecast.size).any(-1)
    no_collision = 1.0 - _agent_event_probability(collide.astype(float), forecast.probs)
    # Multiplier: every box corner on the drivable area.
    corners = box_corners(xy, psi, ego_size[0], ego_size[1])  # [P, H, 4, 2]
    drivable_ok = drivable.contains(corners).all(axis=(1, 2)).astype(float)
    # TTC within bound: the constant-velocity projections of ego and agents at each probe time overlap.
    ttc_hit = np.zeros(collide.shape, bool)  # [P, M, K]
    ego_vel = np.stack([v * np.cos(psi), v * np.sin(psi)], axis=-1)  # [P, H, 2]
    for tau in TTC_PROBES_S:
        ttc_hit |= _at_fault_overlaps(xy + tau * ego_vel, psi, v, ego_size, forecast.traj + tau * forecast.velocity,
                                      forecast.heading, forecast.size).any(-1)
    ttc = 1.0 - _agent_event_probability(ttc_hit.astype(float), forecast.probs)
    # Progress along the centre line relative to the best proposal that passes the multipliers.
    progress_m = proposals.arclength[:, -1] - proposals.arclength[:, 0]
    passing = (no_collision * drivable_ok) > 0
    best = float(progress_m[passing].max()) if passing.any() else float(progress_m.max())
    progress = np.clip(progress_m / best, 0.0, 1.0) if best > MIN_PROGRESS_M else np.ones(P)
    # Speed-limit compliance: mean over-speed.
    limit = line.limit_at(proposals.arclength[:, 1:])
    speed_limit = np.clip(1.0 - np.maximum(v - limit, 0.0).mean(1) / MAX_OVERSPEED_MPS, 0.0, 1.0)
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


# --------------------------------------------------------------------------- the policy
class PdmClosedPolicy(Policy):
    """PDM-Closed (`pdm-closed`), or with `scoring_predictor` its variant scored on that predictor's
    forecasts (`pdm-closed-pioformer`)."""

    drives_ego = True

    def __init__(self, name: str = "pdm-closed",
                 description: str = "PDM-Closed: 15 IDM proposals along the route's centre line scored with "
                                    "nuPlan's terms against constant-velocity forecasts",
                 scoring_predictor: Any = None, config: PdmConfig = PdmConfig()) -> None:
        from predictor.baselines import ConstantVelocityPredictor

        self.name, self.description, self.config = name, description, config
        self.scoring_predictor = scoring_predictor
        self._cv = ConstantVelocityPredictor(future_steps=config.horizon_steps)
        self.context: PolicyContext | None = None
        self._drivable: DrivableArea | None = None
        self._s: dict[str, float] = {}  # arc length of the ego on each centre line, tracked

    def reset(self, context: PolicyContext) -> None:
        self.context = context
        self._drivable = DrivableArea(context.network, self.config.drivable_spacing_m,
                                      self.config.drivable_tolerance_m)
        self._s = {}

    def _centre_line(self, observation: Observation) -> CentreLine:
        """The window of the ego's lane continued along the route (EgoRoute's first reference line)."""
        from sim.loop.planner_policy import line_key

        line = self.context.route.reference_lines(observation.ego_lane_index)[0]
        key = line_key(line)
        s, _ = line.project(observation.ego_state[:2], self._s.get(key))
        self._s[key] = s
        pts, limit = line.window(s)
        return CentreLine.build(pts, limit)

    def act(self, observation: Observation) -> Decision:
        if self.context is None:
            raise RuntimeError(f"policy {self.name!r}: act() called before reset()")
        cfg, ctx = self.config, self.context
        wide = observation.scene(cfg.perception_radius_m)
        scene = wide if self.scoring_predictor is None else observation.scene()
        t1 = time.perf_counter()
        cv = self._cv.predict(wide)
        leaders = Forecast.from_prediction(cv, wide, cfg.horizon_steps, ctx.step_s)
        shown, forecast = cv, leaders
        if self.scoring_predictor is not None:
            shown = self.scoring_predictor.predict(scene)
            forecast = Forecast.from_prediction(shown, scene, cfg.horizon_steps, ctx.step_s).merged_with(leaders)
        t2 = time.perf_counter()
        line = self._centre_line(observation)
        state0 = observation.ego_state
        steering = tuple(ctx.control_bounds.steering_range)
        proposals = simulate_proposals(state0, line, leaders, cfg, ctx.ego_size, steering, ctx.step_s,
                                       HIGHWAY_ENV_WHEELBASE)
        scores = score_proposals(proposals, forecast, line, self._drivable, ctx.ego_size, ctx.step_s)
        best = choose_proposal(scores, proposals)
        t3 = time.perf_counter()
        logged = Prediction(traj=np.asarray(shown.traj)[:, :, :FUTURE_STEPS], probs=np.asarray(shown.probs),
                            predicted=np.asarray(shown.predicted), scales=None)
        return Decision(  # the plan's cost is 1 - its PDM score
            control=proposals.controls[best, 0].copy(), prediction=logged,
            prediction_ids=np.asarray(scene["agent_id"]), plan_states=proposals.states[best, 1:FUTURE_STEPS + 1],
            plan_cost=float(1.0 - scores.total[best]), plan_iterations=0, plan_reference=0, fallback="",
            timings={"extract": observation.extract_s, "predict": t2 - t1, "plan": t3 - t2},
            info={"proposal": best, "offset_m": float(proposals.offsets[best]),
                  "target_speed_mps": float(proposals.target_speeds[best]), "scores": scores},
        )

    def metadata(self) -> dict[str, Any]:
        from sim.loop.policies import checkpoint_checksum

        return super().metadata() | {
            "predictor": getattr(self.scoring_predictor, "name", "cv"),
            "checkpoint_sha256": checkpoint_checksum(self.scoring_predictor),
            "pdm_config": asdict(self.config),
        }
