"""`Planner.plan`: inputs -> sanitised problem -> conflicts decided -> solves from several starts ->
a plan that passed the safety check, or a checked fallback, or the emergency stop.

Starts (PlannerConfig.starts), solved cheapest first (by their cost on their own problem):
"initial" (inverse kinematics of the ego's top-mode prediction, as the paper does), "warm"
(the previous plan shifted), "car_following" (IDM braking for the nearest conflict). Each
start decides its conflicts yield-or-pass from its own path (conflicts.py). A solution is
kept if finite, no worse than its start, not reversing and clear of every probable
neighbour mode (safety_check.py); the cheapest kept one is returned (with
stop_at_first_safe, the first). Without one: the first of previous plan shifted, inverse
kinematics clipped, car following, braking in lane that passes the check; else the
emergency stop in lane at `emergency_deceleration` where it lowers the predicted impact speed
(the closing speed at the first overlap) by `emergency_min_impact_speed_gain`, and otherwise (a
car predicted to run into an ego that has stopped, or into its side from behind) the
normal-bounds plan with the lowest impact speed ("lowest_impact"). Every
returned plan is rolled out with the bicycle of dynamics.py from controls inside its mode's bounds.

One Planner builds its CasADi Functions once per problem size (12-30 s for 10 neighbours x 6
modes x 3 ego discs on these shared 2 cores, by load; the smaller sizes of
PlannerConfig.neighbour_capacities on first use, 3-10 s each) and is then called every step;
a step is solved on the smallest size that holds its neighbours. Warm starts are kept per
`warm_start_key`, so one planner can plan against several reference lines in one step (the ego's lane and its neighbours)
without one line's solution warm-starting another's: call
`plan(inp, warm_start_key="left")` etc. and `reset()` at a new episode.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .compiled import resolve_backend
from .config import SAFETY_DIPP_CLOSEST_AHEAD, PlannerConfig
from .conflicts import ConflictDecision, CorridorOccupancy, corridor_occupancy, decide, nearest_conflict_limit
from .dynamics import CONTROL_DIM, STATE_DIM, rollout
from .errors import PlannerConfigError, PlannerInputError
from .initial_plan import (braking_in_lane, car_following, constant_velocity, idm_accelerations, inverse_kinematics,
                           no_reverse_acceleration, stopping_accelerations)
from .reference import (CentreLine, LaneReference, clean_polyline, lane_reference, reference_speed, speed_limit_at,
                        vertex_arclength)
from .residuals import NO_YIELD_LIMIT, TERMS, ProblemFunctions, build_problem, weight_vector
from .safety_check import CheckResult, check_plan, closes_from_behind, path_velocities
from .solver import CONVERGED_STATUSES, ProjectedLevenbergMarquardt, SolveResult

#: Fallbacks in the order they are tried (notes/planner.md, "Degenerate inputs").
FALLBACK_PREVIOUS = "previous_shifted"
FALLBACK_INITIAL = "initial_clipped"
FALLBACK_CAR_FOLLOWING = "car_following"
FALLBACK_BRAKE = "brake_in_lane"
#: The last resort, beyond the normal acceleration range: braking at PlannerConfig.emergency_deceleration.
FALLBACK_EMERGENCY = "emergency_stop"
#: Every plan overlaps and the emergency stop would not lower the predicted impact speed (the
#: closing speed at the first overlap) by PlannerConfig.emergency_min_impact_speed_gain: the
#: normal-bounds plan (an overlapping solution or a fallback above) with the lowest impact speed.
FALLBACK_LOWEST_IMPACT = "lowest_impact"
START_INITIAL, START_WARM, START_CAR_FOLLOWING = "initial", "warm", "car_following"
#: Default warm-start slot.
DEFAULT_WARM_START_KEY = "default"
#: A solution may exceed its start's cost by this relative amount (round-off) and still count as no worse.
COST_ACCEPT_SLACK = 1e-9


@dataclass
class PlanningInput:
    """One step's planning problem, world frame (highway-env's), SI units."""

    ego_state: np.ndarray  #: [4] x, y, heading psi, speed v (centre reference point)
    ego_size: tuple[float, float]  #: length, width [m]
    reference_line: np.ndarray  #: [P, 2] the route's lane centre line, covering the horizon ahead
    speed_limit: float | np.ndarray  #: scalar or [P] per reference point [m/s]
    neighbour_traj: np.ndarray  #: [M, K, T, 2] predicted centres, T steps of dt starting dt ahead
    neighbour_probs: np.ndarray  #: [M, K]
    neighbour_size: np.ndarray  #: [M, 2] length, width
    initial_traj: np.ndarray | None = None  #: [T, 2] ego top-mode prediction; None -> constant velocity
    previous_control: np.ndarray | None = None  #: [2] control applied last step; None -> the warm start's
    neighbour_heading: np.ndarray | None = None  #: [M] current headings, used where a prediction stands still


@dataclass
class Plan:
    controls: np.ndarray  #: [T, 2] acceleration [m/s^2], front-wheel steering [rad]
    states: np.ndarray  #: [T, 4] x, y, psi, v after each step
    costs: dict[str, float]  #: 1/2 ||xi_i C_i||^2 per term (residuals.TERMS)
    total_cost: float
    status: str  #: solver status (solver.py), or why no solve ran
    success: bool  #: the solver converged, its plan was accepted and passed the safety check (fallback None)
    iterations: int
    solve_time_s: float  #: whole plan() call
    solver_time_s: float = 0.0  #: inside the solver (both solves when re-projected)
    #: None (a solution), or "previous_shifted" | "initial_clipped" | "car_following" | "brake_in_lane" |
    #: "emergency_stop"
    fallback: str | None = None
    #: Why a fallback was used, or why an accepted plan is not a success (not converged).
    fallback_reason: str | None = None
    start: str = "initial"  #: the start of the returned solution: "initial", "warm" or "car_following"
    #: The returned plan's box-overlap check against every probable neighbour mode (safety_check.py).
    safety_check_passed: bool = True
    #: [m] smallest predicted box clearance to the modes the check considers (<= 0: overlap)
    min_clearance: float = float("inf")
    conflicts: tuple[ConflictDecision, ...] = ()  #: yield/pass decisions of the returned start
    starts_solved: tuple[str, ...] = ()  #: the starts solved, in order
    projected_gradient: float = float("nan")  #: infinity norm of the projected gradient
    stationarity: float = float("nan")  #: solver.stationarity at the solution (converged: below tolerance)
    notes: tuple[str, ...] = ()  #: input sanitation: dropped modes, masked neighbours
    reference: LaneReference | None = field(default=None, repr=False)


@dataclass
class Start:
    """One start of the solver and the problem it decided (conflicts.py)."""

    controls: np.ndarray  #: [T, 2]
    params: np.ndarray  #: [P] its problem (yield limits from its own path)
    reference: LaneReference  #: lane reference points from its path
    decisions: tuple[ConflictDecision, ...]
    cost: float  #: 1/2 ||r||^2 of the start on its problem
    #: [T] the progress term's reference speed is capped by the car-following speed behind the
    #: yielded conflicts (else the speed term pushes against the yield, and the plan looks for
    #: progress it can lose elsewhere, e.g. drifting to the outside of a curve); inf: no cap.
    speed_cap: np.ndarray


@dataclass
class _Neighbours:
    """Sanitised neighbours, before slot selection."""

    traj: np.ndarray  #: [M, K, T, 2] finite (invalid modes zeroed)
    probs: np.ndarray  #: [M, K] renormalised over valid modes, 0 on invalid
    size: np.ndarray  #: [M, 2]
    heading: np.ndarray | None  #: [M]
    valid: np.ndarray  #: [M] bool: at least one valid mode


@dataclass
class ProblemInstance:
    """One step's box-bounded least-squares problem: min 1/2 ||r(U, params)||^2, lower <= U <= upper.

    U is the flat [2T] control vector (a_0, delta_0, a_1, ...); `residual_vector(U, instance)`
    evaluates r, so any solver (scipy.optimize.least_squares in the tests) can solve the
    very problem the planner solves.
    """

    problem: ProblemFunctions  #: of the smallest size holding the selected neighbours (PlannerConfig.problem_sizes)
    solver: ProjectedLevenbergMarquardt  #: on `problem`
    params: np.ndarray  #: [P] (residuals.ProblemLayout)
    lower: np.ndarray  #: [2T]
    upper: np.ndarray  #: [2T]
    state0: np.ndarray  #: [4]
    initial: np.ndarray  #: [T, 2] inverse-kinematics plan
    warm: np.ndarray | None  #: [T, 2] previous plan shifted, or None
    reference: LaneReference  #: of the first start solved (the cheapest)
    line: np.ndarray  #: [P', 2] the reference line without repeated points
    centre: CentreLine  #: `line` prepared for the projections
    raw_line: np.ndarray  #: [P, 2] as given (speed_limit may have one value per point)
    speed_limit: float | np.ndarray
    previous_control: np.ndarray | None
    ego_size: tuple[float, float]
    neighbours: _Neighbours
    slots: list
    notes: tuple[str, ...]
    directions: np.ndarray = None  #: [M, K, T, 2] unit heading of every sanitised neighbour mode
    occupancy: CorridorOccupancy | None = None
    ego_arclength: float = 0.0  #: the ego centre's arc length on `line`
    #: [T] the desired speed of the car-following start: the speed limit where the ego would be at
    #: constant speed (Planner._car_following)
    following_speed: np.ndarray | None = None
    #: Per start, cheapest first: name -> Start (its controls, problem, reference, decisions, cost).
    starts: dict = field(default_factory=dict)


def residual_vector(U: np.ndarray, instance: ProblemInstance) -> np.ndarray:
    """r(U) [R] of the instance's problem (residuals.TERMS order); U is [2T] or [T, 2]."""
    return np.array(instance.problem.residual(np.asarray(U, dtype=float).reshape(-1), instance.params)).ravel()


def residual_jacobian(U: np.ndarray, instance: ProblemInstance) -> np.ndarray:
    """dr/dU [R, 2T] of the instance's problem."""
    return np.array(instance.problem.jacobian(np.asarray(U, dtype=float).reshape(-1), instance.params))


def total_cost(U: np.ndarray, instance: ProblemInstance) -> float:
    """1/2 ||r(U)||^2."""
    return float(instance.problem.cost(np.asarray(U, dtype=float).reshape(-1), instance.params))


class Planner:
    """The CasADi least-squares planner (paper eq. 34), built once, called per step."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = PlannerConfig() if config is None else config
        if not isinstance(self.config, PlannerConfig):
            raise PlannerConfigError(f"Planner expects a PlannerConfig, got {type(self.config).__name__}")
        cfg = self.config
        T = cfg.horizon_steps
        self.lower = np.tile(np.array(cfg.control_lower), T)
        self.upper = np.tile(np.array(cfg.control_upper), T)
        #: neighbour slots -> (Functions, solver, backend, library), built on first use (sized_problem)
        self._sized: dict[int, tuple[ProblemFunctions, ProjectedLevenbergMarquardt, str, object]] = {}
        #: The largest problem (max_neighbours slots), built now: its Functions, interpreted or
        #: compiled (compiled.py, SolverSettings.backend), and their solver.
        self.problem, self.solver, self.backend, self.library = self._sized_entry(cfg.max_neighbours)
        self._warm: dict[str, np.ndarray] = {}  # key -> [T, 2] last returned controls

    def _sized_entry(self, slots: int) -> tuple[ProblemFunctions, ProjectedLevenbergMarquardt, str, object]:
        if slots not in self._sized:
            problem, backend, library = resolve_backend(build_problem(self.config, slots), self.config.solver)
            solver = ProjectedLevenbergMarquardt(problem, self.lower, self.upper, self.config.solver)
            self._sized[slots] = (problem, solver, backend, library)
        return self._sized[slots]

    def sized_problem(self, slots: int) -> tuple[ProblemFunctions, ProjectedLevenbergMarquardt]:
        """(Functions, solver) of the problem with `slots` neighbour slots (one of
        PlannerConfig.problem_sizes), built on first use (seconds)."""
        if slots not in self.config.problem_sizes:
            raise PlannerConfigError(f"no problem of {slots} neighbour slots; sizes: {self.config.problem_sizes}")
        problem, solver, _, _ = self._sized_entry(slots)
        return problem, solver

    def build_all_sizes(self) -> None:
        """Build every problem size now (benchmarks: no timed call should include a build)."""
        for slots in self.config.problem_sizes:
            self._sized_entry(slots)

    # ------------------------------------------------------------------ warm starts
    def reset(self, warm_start_key: str | None = None) -> None:
        """Forget the warm start of one key, or of all keys (a new episode)."""
        if warm_start_key is None:
            self._warm.clear()
        else:
            self._warm.pop(warm_start_key, None)

    def set_previous_plan(self, controls: np.ndarray, warm_start_key: str = DEFAULT_WARM_START_KEY) -> None:
        """Make `controls` [T, 2] this key's previous plan, as if plan() had just returned it
        (to replay a step, or to warm-start from a plan made elsewhere)."""
        controls = np.asarray(controls, dtype=float)
        T = self.config.horizon_steps
        if controls.shape != (T, CONTROL_DIM) or not np.all(np.isfinite(controls)):
            raise PlannerInputError(f"set_previous_plan: controls must be finite [{T}, {CONTROL_DIM}], got {controls.shape}")
        self._warm[warm_start_key] = controls.copy()

    def warm_start(self, warm_start_key: str = DEFAULT_WARM_START_KEY) -> np.ndarray | None:
        """The previous plan of this key shifted by one step (last control repeated), or None."""
        prev = self._warm.get(warm_start_key)
        if prev is None:
            return None
        return np.vstack([prev[1:], prev[-1:]])

    # ------------------------------------------------------------------ the step
    def build_instance(self, inp: PlanningInput, warm_start_key: str = DEFAULT_WARM_START_KEY) -> ProblemInstance:
        """The least-squares problem plan() would solve for this input (no solve, no state change)."""
        cfg = self.config
        T = cfg.horizon_steps
        state0 = _ego_state(inp.ego_state)
        ego_size = _ego_size(inp.ego_size)
        line = clean_polyline(inp.reference_line)
        centre = CentreLine.of(line)
        neighbours, notes = self._sanitise_neighbours(inp)

        # Initial plan: inverse kinematics of the ego's top-mode prediction.
        initial_traj = None if inp.initial_traj is None else _float_array(inp.initial_traj, "initial_traj", "[T, 2]")
        if initial_traj is not None:
            if initial_traj.ndim != 2 or initial_traj.shape[1] != 2 or initial_traj.shape[0] < T:
                raise PlannerInputError(
                    f"PlanningInput.initial_traj has shape {initial_traj.shape}; expected [T>={T}, 2] "
                    "ego positions (or None for constant velocity)")
            initial_traj = initial_traj[:T]
            if not np.all(np.isfinite(initial_traj)):
                notes.append("initial_traj not finite: constant velocity used")
                initial_traj = None
        if initial_traj is None:
            initial_traj = constant_velocity(state0, T, cfg.step_s)
        lo, hi = cfg.control_lower, cfg.control_upper
        initial = _no_reverse(
            inverse_kinematics(state0, initial_traj, cfg.step_s, cfg.wheelbase, lo, hi), state0, cfg.step_s, hi[0])
        warm = self.warm_start(warm_start_key)
        if warm is not None:
            warm = _no_reverse(np.clip(warm, lo, hi), state0, cfg.step_s, hi[0])

        previous = self._previous_control(inp, warm_start_key)
        # Neighbour selection from the start whose path we trust most: the warm plan if any.
        query_controls = warm if warm is not None else initial
        query = rollout(state0, query_controls, cfg.step_s, cfg.wheelbase)[:, :2]
        slots = self._select_neighbours(neighbours, query, centre, state0)
        problem, solver = self.sized_problem(cfg.problem_size_for(len(slots)))
        headings = np.full(len(neighbours.valid), np.nan) if neighbours.heading is None else neighbours.heading
        directions = _motion_directions(neighbours.traj, headings, centre, cfg.margins.min_motion)
        ego_s0 = float(lane_reference(centre, state0[None, :2]).arclength[0])
        occupancy = corridor_occupancy(centre, neighbours.traj, directions, neighbours.probs, neighbours.valid,
                                       neighbours.size, ego_s0, ego_size, cfg.conflicts)
        instance = ProblemInstance(
            problem=problem, solver=solver, params=np.zeros(0), lower=self.lower, upper=self.upper,
            state0=state0, initial=initial, warm=warm, reference=None, line=line, centre=centre,
            raw_line=_float_array(inp.reference_line, "reference_line", "[P, 2]"),
            speed_limit=inp.speed_limit, previous_control=previous, ego_size=ego_size,
            neighbours=neighbours, slots=slots, notes=tuple(notes), directions=directions,
            occupancy=occupancy, ego_arclength=ego_s0)
        s_ahead = ego_s0 + np.maximum(state0[3], 0.0) * cfg.step_s * np.arange(1, T + 1)
        instance.following_speed = reference_speed(  # speed_limit_at validates speed_limit
            speed_limit_at(instance.raw_line, inp.speed_limit, s_ahead), np.zeros(T), cfg.max_lateral_acceleration)
        start_controls = {START_INITIAL: initial, START_WARM: warm}
        following_limit = nearest_conflict_limit(occupancy, ego_s0, ego_size[0])
        if START_CAR_FOLLOWING in cfg.starts:
            start_controls[START_CAR_FOLLOWING] = self._car_following(instance, following_limit)
        # The hardest braking a plan can do, from the applied control at nuPlan's jerk bound: no yield
        # asks for more (conflicts.decide), so yielding never fights the jerk_limit term.
        braking = stopping_accelerations(state0[3], T, cfg.step_s, cfg.acceleration_range[0], cfg.acceleration_range[1],
                                         start=None if previous is None else float(previous[0]), max_jerk=cfg.max_jerk)
        braking_speed = state0[3] + cfg.step_s * np.cumsum(braking)
        braking_s = ego_s0 + cfg.step_s * np.cumsum(np.maximum(np.concatenate([[state0[3]], braking_speed[:-1]]), 0.0))
        starts = []
        for name in cfg.starts:
            controls = start_controls.get(name)
            if controls is None:
                continue
            path = rollout(state0, controls, cfg.step_s, cfg.wheelbase)
            ref = lane_reference(centre, path[:, :2])
            limit, decisions = decide(occupancy, ref.arclength, ego_s0, ego_size[0], cfg.step_s, cfg.conflicts,
                                      braking_s, braking_speed)
            cap = np.full(T, np.inf)
            if np.any(limit < NO_YIELD_LIMIT):
                follow = self._car_following(instance, limit, speeds_only=True)
                cap = np.maximum(state0[3] + cfg.step_s * np.cumsum(follow), 0.0)
            params = self._pack(instance, ref, limit, cap)
            cost = solver.cost(controls.reshape(-1), params)
            starts.append((name, Start(controls, params, ref, tuple(decisions), cost, cap)))
        # cheapest first (stable: config order on ties)
        starts.sort(key=lambda item: item[1].cost if np.isfinite(item[1].cost) else np.inf)
        instance.starts = dict(starts)
        first = starts[0][1]
        instance.params, instance.reference = first.params, first.reference
        return instance

    def plan(self, inp: PlanningInput, warm_start_key: str = DEFAULT_WARM_START_KEY) -> Plan:
        """Plan T steps from inp.ego_state; warm-starts from this key's previous plan shifted."""
        t_start = time.perf_counter()
        cfg = self.config
        T = cfg.horizon_steps
        inst = self.build_instance(inp, warm_start_key)
        state0 = inst.state0
        solved: list[str] = []
        kept = []  # (cost, name, result, params, ref, check)
        overlapping = []  # (name, result, params, ref, check): accepted solutions the check rejected
        reasons: list[str] = []
        result = None
        iterations, solver_time = 0, 0.0
        for name, start in inst.starts.items():
            u0 = start.controls
            result, params, ref, its, secs = self._solve(inst, u0.reshape(-1), start.params, start.reference,
                                                         start.speed_cap)
            solved.append(name)
            iterations += its
            solver_time += secs
            # The start's cost on the problem solved last (re-projection may have changed it).
            start_cost_final = start.cost if params is start.params else inst.solver.cost(u0.reshape(-1), params)
            accepted, reason = self._accept(result, start_cost_final, state0)
            if not accepted:
                reasons.append(f"{name}: {reason}")
                continue
            check = self._check(inst, result.controls.reshape(T, CONTROL_DIM))
            if not check.passed:
                reasons.append(f"{name}: plan overlaps neighbour {check.overlapping[0][0]} mode "
                               f"{check.overlapping[0][1]} at step {check.first_overlap_step + 1}")
                overlapping.append((name, result, params, ref, check))
                continue
            kept.append((result.cost, name, result, params, ref, check))
            if cfg.stop_at_first_safe:
                break
        if kept:
            _, start_name, result, params, ref, check = min(kept, key=lambda item: item[0])
            controls = result.controls.reshape(T, CONTROL_DIM)
            fallback, reason = None, None
            if result.status not in CONVERGED_STATUSES:
                reason = (f"solver did not converge (status {result.status}, {result.iterations} iterations); "
                          "its improved plan is used")
            success = result.status in CONVERGED_STATUSES
        else:
            controls, fallback, check, fb_reason, solution = self._fallback(inst, overlapping)
            if solution is None:
                start_name, params, ref = next(iter(inst.starts)), inst.params, inst.reference
            else:  # an overlapping solution driven as the lowest-impact plan: its status, problem, reference
                start_name, result, params, ref = solution[:4]
            reason = "; ".join(reasons + [fb_reason])
            success = False
        status = result.status if result is not None else "no_start"
        states = rollout(state0, controls, cfg.step_s, cfg.wheelbase)
        term_values = inst.solver.term_costs(controls.reshape(-1), params)
        costs = {name: float(v) for name, v in zip(TERMS, term_values)}
        self._warm[warm_start_key] = controls.copy()
        return Plan(
            controls=controls, states=states, costs=costs, total_cost=float(np.sum(term_values)),
            status=status, success=success, iterations=iterations,
            solve_time_s=time.perf_counter() - t_start, solver_time_s=solver_time, fallback=fallback,
            fallback_reason=reason or None, start=start_name,
            projected_gradient=result.projected_gradient if result is not None else float("nan"),
            stationarity=result.stationarity if result is not None else float("nan"), notes=inst.notes,
            reference=ref, safety_check_passed=check.passed, min_clearance=check.min_clearance,
            conflicts=inst.starts[start_name].decisions, starts_solved=tuple(solved))

    # ------------------------------------------------------------------ pieces
    def _solve(self, inst: ProblemInstance, u0: np.ndarray, params: np.ndarray, ref: LaneReference,
               speed_cap: np.ndarray) -> tuple[SolveResult, np.ndarray, LaneReference, int, float]:
        """Solve from u0; re-project on the centre line where the solution left the reference
        points (curve transitions) and re-solve warm. (result, params, ref, iterations, seconds)."""
        cfg = self.config
        result = inst.solver.solve(u0, params)
        iterations, seconds = result.iterations, result.solve_time_s
        if (cfg.reproject and np.all(np.isfinite(result.controls))
                and result.status in CONVERGED_STATUSES):
            path = rollout(inst.state0, result.controls.reshape(-1, CONTROL_DIM), cfg.step_s, cfg.wheelbase)[:, :2]
            new_ref = lane_reference(inst.centre, path)
            if np.max(np.abs(new_ref.curvature - ref.curvature)) > cfg.reprojection_curvature_tolerance:
                ref = new_ref
                params = inst.problem.layout.replace(params, **self._reference_blocks(inst, ref, speed_cap))
                result = inst.solver.solve(result.controls, params)
                iterations += result.iterations
                seconds += result.solve_time_s
        return result, params, ref, iterations, seconds

    def _speed_floor(self, state0: np.ndarray) -> np.ndarray:
        """[T] the lowest speed a plan may reach at each step: min_plan_speed, or lower where a
        negative start speed cannot be brought back faster at the largest acceleration."""
        cfg = self.config
        recover = state0[3] + cfg.acceleration_range[1] * cfg.step_s * np.arange(1, cfg.horizon_steps + 1)
        return np.minimum(cfg.min_plan_speed, recover) - 1e-9

    def _accept(self, result: SolveResult, start_cost: float, state0: np.ndarray) -> tuple[bool, str]:
        """Accept a solution if finite, no worse than its start and not reversing (converged or not)."""
        cfg = self.config
        if not np.all(np.isfinite(result.controls)) or not np.isfinite(result.cost):
            return False, f"solver returned a non-finite solution (status {result.status})"
        if np.isfinite(start_cost) and result.cost > start_cost * (1 + COST_ACCEPT_SLACK) + COST_ACCEPT_SLACK:
            return False, f"solution cost {result.cost:.6g} is worse than its start's {start_cost:.6g}"
        states = rollout(state0, result.controls.reshape(-1, CONTROL_DIM), cfg.step_s, cfg.wheelbase)
        if not np.all(np.isfinite(states)):
            return False, "solution rollout is not finite"
        if np.any(states[:, 3] < self._speed_floor(state0)):
            return False, f"solution reverses (min speed {states[:, 3].min():.3f} m/s < {cfg.min_plan_speed})"
        return True, ""

    def _check(self, inst: ProblemInstance, controls: np.ndarray) -> CheckResult:
        """The box-overlap check of controls [T, 2] against every probable mode (ConflictSettings),
        ignoring a car closing from behind: in the ego's corridor from the start
        (CorridorOccupancy.closing_from_behind), or, off the route's line (a car following the ego
        round a ring, or cutting into its side from behind), one in contact only from behind the
        ego's rear and faster, at every overlapping step (safety_check.closes_from_behind). Braking
        for such a car only makes the contact worse; the safety residual still pushes the plan away
        from it."""
        cfg = self.config
        occ = inst.occupancy
        states = rollout(inst.state0, controls, cfg.step_s, cfg.wheelbase)
        use = ~occ.closing_from_behind
        j, k = occ.neighbour[use], occ.mode[use]
        d = inst.directions[j, k]  # [C, T, 2]
        headings = np.arctan2(d[..., 1], d[..., 0])
        traj, sizes = inst.neighbours.traj[j, k], inst.neighbours.size[j]
        result = check_plan(states, inst.ego_size, traj, headings, sizes, j, k)
        if result.passed:
            return result
        rear = set()
        for (jj, kk), steps in zip(result.overlapping, result.overlap_steps):
            path = inst.neighbours.traj[jj, kk]  # [T, 2]
            velocity = path_velocities(path, cfg.step_s)
            # From behind at every overlapping step: a car that would go on alongside to the ego's
            # front (into a creeping ego's nose) stays in the check.
            if all(closes_from_behind(states[t], inst.ego_size[0], path[t], velocity[t]) for t in steps):
                rear.add((jj, kk))
        if not rear:
            return result
        keep = np.array([(a, b) not in rear for a, b in zip(j, k)], bool)
        return check_plan(states, inst.ego_size, traj[keep], headings[keep], sizes[keep], j[keep], k[keep])

    def _car_following(self, inst: ProblemInstance, limit: np.ndarray, speeds_only: bool = False) -> np.ndarray:
        """IDM behind `limit` [T] (conflicts.py) along the centre line, controls [T, 2] (or its
        accelerations [T] with speeds_only): with every conflict ahead yielded to
        (conflicts.nearest_conflict_limit), the car-following start."""
        cfg = self.config
        speed = inst.following_speed
        if speeds_only:
            return idm_accelerations(inst.state0[3], inst.ego_arclength, limit, speed, cfg.conflicts.standstill_gap,
                                     cfg.conflicts.time_gap, cfg.step_s, cfg.control_lower, cfg.control_upper)
        return car_following(inst.state0, inst.line, vertex_arclength(inst.line), inst.ego_arclength, limit, speed,
                             cfg.conflicts.standstill_gap, cfg.conflicts.time_gap, cfg.step_s, cfg.wheelbase,
                             cfg.control_lower, cfg.control_upper, cfg.max_yaw_acceleration,
                             _steering_of(inst.previous_control))

    def _fallback(self, inst: ProblemInstance, overlapping: list) -> tuple[np.ndarray, str, CheckResult, str, tuple | None]:
        """No solution passed: the first of previous plan shifted, inverse kinematics, car following,
        braking in lane (normal bounds) that is finite, not reversing and passes the check; else the
        emergency stop, where it lowers the predicted impact speed enough; else the normal-bounds
        plan with the lowest impact speed (`overlapping`: the solutions the check rejected, as
        plan() collected them). (controls, name, its check, reason, the solution driven or None)."""
        cfg = self.config
        T = cfg.horizon_steps
        state0 = inst.state0
        s_line = vertex_arclength(inst.line)
        candidates = [(FALLBACK_PREVIOUS, inst.warm), (FALLBACK_INITIAL, inst.initial)]
        following = inst.starts.get(START_CAR_FOLLOWING)
        candidates.append((FALLBACK_CAR_FOLLOWING, following.controls if following else self._car_following(
            inst, nearest_conflict_limit(inst.occupancy, inst.ego_arclength, inst.ego_size[0]))))
        candidates.append((FALLBACK_BRAKE, braking_in_lane(
            state0, inst.line, s_line, inst.ego_arclength, T, cfg.step_s, cfg.wheelbase, cfg.control_lower,
            cfg.control_upper, max_yaw_acceleration=cfg.max_yaw_acceleration,
            previous_steering=_steering_of(inst.previous_control))))
        unusable = []
        #: (impact speed, controls, what it is, check, solution or None), solutions cheapest first
        normal = [(self._impact_speed(inst, sol[1].controls.reshape(T, CONTROL_DIM), sol[4]),
                   sol[1].controls.reshape(T, CONTROL_DIM), f"{sol[0]} solution", sol[4], sol)
                  for sol in sorted(overlapping, key=lambda item: item[1].cost)]
        for name, candidate in candidates:
            if candidate is None:
                continue
            candidate = np.clip(candidate, self.lower.reshape(T, CONTROL_DIM), self.upper.reshape(T, CONTROL_DIM))
            states = rollout(state0, candidate, cfg.step_s, cfg.wheelbase)
            if not (np.all(np.isfinite(candidate)) and np.all(np.isfinite(states))
                    and np.all(states[:, 3] >= self._speed_floor(state0))):
                unusable.append(f"{name} not finite or reversing")
                continue
            check = self._check(inst, candidate)
            if check.passed:
                return candidate, name, check, "; ".join(unusable) or f"no solution passed; {name} does", None
            unusable.append(f"{name} overlaps")
            normal.append((self._impact_speed(inst, candidate, check), candidate, name, check, None))
        controls = braking_in_lane(state0, inst.line, s_line, inst.ego_arclength, T, cfg.step_s, cfg.wheelbase,
                                   cfg.control_lower, cfg.control_upper, deceleration=cfg.emergency_deceleration,
                                   max_yaw_acceleration=cfg.max_yaw_acceleration,
                                   previous_steering=_steering_of(inst.previous_control))
        check = self._check(inst, controls)
        emergency_impact = self._impact_speed(inst, controls, check)
        best = min(normal, key=lambda item: item[0]) if normal else None  # first of equals: cheapest solution
        if best is None or check.passed or emergency_impact < best[0] - cfg.emergency_min_impact_speed_gain:
            impact = "" if best is None else (f"; predicted impact speed {emergency_impact:.2f} m/s, "
                                              f"{best[0]:.2f} within the normal bounds")
            return controls, FALLBACK_EMERGENCY, check, (
                f"{'; '.join(unusable)}: emergency stop at {cfg.emergency_deceleration:g} m/s^2 "
                f"(predicted min clearance {check.min_clearance:.2f} m{impact})"), None
        impact_speed, controls, what, check, solution = best
        return controls, FALLBACK_LOWEST_IMPACT, check, (
            f"{'; '.join(unusable)}: every plan overlaps and the emergency stop would lower the predicted impact "
            f"speed only to {emergency_impact:.2f} m/s from {impact_speed:.2f}: driving the {what} "
            f"(predicted min clearance {check.min_clearance:.2f} m)"), solution

    def _impact_speed(self, inst: ProblemInstance, controls: np.ndarray, check: CheckResult) -> float:
        """The predicted impact speed [m/s] of controls [T, 2]: the largest closing speed |v_ego - v_other|
        (velocity vectors) over the modes overlapping at the first overlapping step (0 if none).

        The relative, not the ego's own, speed: braking lowers the ego's speed but raises the impact
        of a car running into it from behind or from the side behind its front (nuPlan's collision
        energy is the same delta-v)."""
        if check.passed:
            return 0.0
        cfg = self.config
        t = check.first_overlap_step
        state = rollout(inst.state0, controls, cfg.step_s, cfg.wheelbase)[t]
        ego_velocity = state[3] * np.array([np.cos(state[2]), np.sin(state[2])])
        closing = 0.0
        for j, k in check.first_overlapping:
            other_velocity = path_velocities(inst.neighbours.traj[j, k], cfg.step_s)[t]
            closing = max(closing, float(np.linalg.norm(ego_velocity - other_velocity)))
        return closing

    def _previous_control(self, inp: PlanningInput, key: str) -> np.ndarray | None:
        """The control the first step's jerk and steering-rate terms start from, inside the normal
        bounds: from a control beyond them (highway-env's IDM accelerates at up to 6 m/s^2 before a
        takeover) the first step's jump is unavoidable, and pricing it only bends the plan (a swerve
        that loses arc length instead of braking)."""
        if inp.previous_control is not None:
            prev = _float_array(inp.previous_control, "previous_control", "[2] (acceleration, steering)")
            if prev.shape != (CONTROL_DIM,) or not np.all(np.isfinite(prev)):
                raise PlannerInputError(
                    f"PlanningInput.previous_control={inp.previous_control!r} must be 2 finite numbers "
                    "(acceleration, steering) or None")
            return np.clip(prev, self.config.control_lower, self.config.control_upper)
        last = self._warm.get(key)
        return None if last is None else last[0].copy()

    def _sanitise_neighbours(self, inp: PlanningInput) -> tuple[_Neighbours, list[str]]:
        cfg = self.config
        T, K = cfg.horizon_steps, cfg.num_modes
        traj = _float_array(inp.neighbour_traj, "neighbour_traj", "[M, K, T, 2]")
        probs = _float_array(inp.neighbour_probs, "neighbour_probs", "[M, K]")
        size = _float_array(inp.neighbour_size, "neighbour_size", "[M, 2]")
        notes: list[str] = []
        if traj.size == 0 and traj.ndim != 4:
            traj = np.zeros((0, K, T, 2))
            probs = np.zeros((0, K))
            size = np.zeros((0, 2))
        if traj.ndim != 4 or traj.shape[3] != 2 or traj.shape[2] < T:
            raise PlannerInputError(
                f"PlanningInput.neighbour_traj has shape {traj.shape}; expected [M, K, T>={T}, 2] "
                "(use np.zeros((0, K, T, 2)) for no neighbours)")
        M, k_in = traj.shape[:2]
        if probs.shape != (M, k_in):
            raise PlannerInputError(f"PlanningInput.neighbour_probs has shape {probs.shape}; expected [M, K]=({M}, {k_in})")
        if size.shape != (M, 2):
            raise PlannerInputError(f"PlanningInput.neighbour_size has shape {size.shape}; expected [M, 2]=({M}, 2)")
        heading = None
        if inp.neighbour_heading is not None:
            heading = _float_array(inp.neighbour_heading, "neighbour_heading", "[M]")
            if heading.shape != (M,):
                raise PlannerInputError(f"PlanningInput.neighbour_heading has shape {heading.shape}; expected [M]=({M},)")
        traj = traj[:, :, :T]
        mode_ok = np.all(np.isfinite(traj), axis=(2, 3)) & np.isfinite(probs) & (probs >= 0)
        dropped = int(np.sum(~mode_ok))
        if dropped:
            notes.append(f"dropped {dropped} non-finite neighbour modes")
        size_ok = np.all(np.isfinite(size), axis=1) & np.all(size > 0, axis=1)
        if np.any(~size_ok):
            notes.append(f"masked {int(np.sum(~size_ok))} neighbours with invalid size")
        p = np.where(mode_ok, probs, 0.0)
        total = p.sum(axis=1)
        # Valid modes but all-zero probabilities: spread uniformly over the valid modes.
        uniform = (total <= 0) & mode_ok.any(axis=1)
        p[uniform] = mode_ok[uniform].astype(float)
        total = p.sum(axis=1)
        valid = (total > 0) & size_ok
        p = np.where(valid[:, None], p / np.where(total > 0, total, 1.0)[:, None], 0.0)
        masked = int(np.sum(~valid & size_ok))
        if masked:
            notes.append(f"masked {masked} neighbours with no valid mode")
        traj = np.where(mode_ok[:, :, None, None], traj, 0.0)
        if k_in > K:  # keep the K most probable modes
            order = np.argsort(-p, axis=1)[:, :K]
            traj = np.take_along_axis(traj, order[:, :, None, None], axis=1)
            p = np.take_along_axis(p, order, axis=1)
            s = p.sum(axis=1, keepdims=True)
            p = np.where(s > 0, p / np.where(s > 0, s, 1.0), 0.0)
            notes.append(f"kept the {K} most probable of {k_in} modes")
        elif k_in < K:
            traj = np.concatenate([traj, np.zeros((M, K - k_in, T, 2))], axis=1)
            p = np.concatenate([p, np.zeros((M, K - k_in))], axis=1)
        size = np.where(size_ok[:, None], size, 0.0)
        if heading is not None:
            heading = np.where(np.isfinite(heading), heading, np.nan)
        return _Neighbours(traj=traj, probs=p, size=size, heading=heading, valid=valid), notes

    def _select_neighbours(self, nb: _Neighbours, ego_path: np.ndarray, line: CentreLine,
                           state0: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """(neighbour index, per-mode weight [K]) for each occupied slot."""
        cfg = self.config
        idx = np.flatnonzero(nb.valid)
        if len(idx) == 0:
            return []
        if cfg.safety_selection == SAFETY_DIPP_CLOSEST_AHEAD:
            top = np.argmax(nb.probs[idx], axis=1)
            start = nb.traj[idx, top, 0]  # [m, 2] top mode's first step
            both = lane_reference(line, np.vstack([state0[None, :2], start]))
            s_ego, s_nbr, l_nbr = both.arclength[0], both.arclength[1:], both.lateral[1:]
            ahead = (s_nbr > s_ego) & (np.abs(l_nbr) <= cfg.dipp_corridor_half_width)
            if not np.any(ahead):
                return []
            j = int(np.argmin(np.where(ahead, s_nbr, np.inf)))
            w = np.zeros(cfg.num_modes)
            w[top[j]] = 1.0
            return [(int(idx[j]), w)]
        if len(idx) > cfg.max_neighbours:
            d = np.linalg.norm(nb.traj[idx] - ego_path[None, None], axis=3)  # [m, K, T]
            d = np.where(nb.probs[idx][:, :, None] > 0, d, np.inf).min(axis=(1, 2))
            idx = idx[np.argsort(d, kind="stable")[:cfg.max_neighbours]]
        return [(int(j), nb.probs[j]) for j in idx]

    def _reference_blocks(self, inst: ProblemInstance, ref: LaneReference, speed_cap: np.ndarray
                          ) -> dict[str, np.ndarray]:
        """The parameter blocks that depend on the lane reference points (re-projection changes only these)."""
        limit = speed_limit_at(inst.raw_line, inst.speed_limit, ref.arclength)
        v_ref = np.minimum(reference_speed(limit, ref.curvature, self.config.max_lateral_acceleration), speed_cap)
        return dict(ref_xy=ref.points, ref_heading=ref.heading, ref_curvature=ref.curvature, ref_speed=v_ref,
                    ref_arclength=ref.arclength)

    def _pack(self, inst: ProblemInstance, ref: LaneReference, yield_limit: np.ndarray, speed_cap: np.ndarray
              ) -> np.ndarray:
        cfg = self.config
        previous, nb, slots, ego_size = inst.previous_control, inst.neighbours, inst.slots, inst.ego_size
        layout = inst.problem.layout
        T, M, K, D = layout.steps, layout.neighbours, layout.modes, layout.discs
        pos = np.zeros((M, K, T, 2))
        direction = np.zeros((M, K, T, 2))
        direction[..., 0] = 1.0
        sqrt_w = np.zeros((M, K))
        margin = np.zeros((M, 2))
        disc_r = ego_disc_radius(ego_size, D)
        for slot, (j, w) in enumerate(slots):
            pos[slot] = nb.traj[j]
            direction[slot] = inst.directions[j]
            sqrt_w[slot] = np.sqrt(w)
            length, width = nb.size[j]
            margin[slot] = (0.5 * max(length - width, 0.0), disc_r + 0.5 * width + cfg.margins.footprint_buffer)
        return layout.pack(
            state0=inst.state0,
            previous_control=np.zeros(CONTROL_DIM) if previous is None else previous,
            previous_valid=np.array([0.0 if previous is None else 1.0]),
            **self._reference_blocks(inst, ref, speed_cap),
            ego_disc_offset=ego_disc_offsets(ego_size, D),
            nbr_pos=pos, nbr_dir=direction, nbr_sqrt_weight=sqrt_w, nbr_margin=margin,
            yield_limit=yield_limit, weights=weight_vector(cfg))


def ego_disc_offsets(ego_size: tuple[float, float], discs: int) -> np.ndarray:
    """[D] centres along the ego's axis of D equal discs covering its box (each covers L / D of it)."""
    length = ego_size[0]
    return -0.5 * length + length / discs * (np.arange(discs) + 0.5)


def ego_disc_radius(ego_size: tuple[float, float], discs: int) -> float:
    """The radius of those discs: the half diagonal of an L / D x W piece of the box."""
    return float(np.hypot(0.5 * ego_size[0] / discs, 0.5 * ego_size[1]))


def _motion_directions(traj: np.ndarray, headings: np.ndarray, line: CentreLine, min_motion: float) -> np.ndarray:
    """[S, K, T, 2] unit directions of motion of the predicted modes traj [S, K, T, 2].

    From central differences where a mode moves more than min_motion per step; elsewhere
    that mode's nearest moving step, else the neighbour's given heading (headings [S], NaN
    where unknown), else the centre line's heading at the neighbour (a car standing in a
    lane is aligned with it).
    """
    S, K, T, _ = traj.shape
    diff = np.gradient(traj, axis=2) if T > 1 else np.zeros_like(traj)
    norm = np.linalg.norm(diff, axis=3)  # [S, K, T]
    moving = norm > min_motion
    steps = np.arange(T)
    # Index of the nearest moving step of each mode (ties to the earlier one).
    distance = np.abs(steps[:, None] - steps[None, :])  # [T, T]
    gap = np.where(moving[:, :, None, :], distance, T + 1)  # [S, K, T, T]
    nearest = gap.argmin(axis=3)  # [S, K, T]
    chosen = np.take_along_axis(diff, nearest[..., None], axis=2)
    chosen_norm = np.take_along_axis(norm, nearest, axis=2)
    out = chosen / np.maximum(chosen_norm, 1e-300)[..., None]
    for s, k in zip(*np.nonzero(~moving.any(axis=2))):  # modes that never move
        psi = float(headings[s])
        if not np.isfinite(psi):
            psi = float(lane_reference(line, traj[s, k, :1]).heading[0])
        out[s, k] = (np.cos(psi), np.sin(psi))
    return out


def _steering_of(control: np.ndarray | None) -> float | None:
    """The steering [rad] of a control (acceleration, steering), None where there is none."""
    return None if control is None else float(control[1])


def _no_reverse(controls: np.ndarray, state0: np.ndarray, step_s: float, upper: float) -> np.ndarray:
    """Raise accelerations where they would drive the speed below zero, within the bound `upper`
    (from a negative speed: towards rest, at most `upper`)."""
    controls = np.array(controls, dtype=float)
    v = float(state0[3])
    for t in range(len(controls)):
        controls[t, 0] = no_reverse_acceleration(controls[t, 0], v, step_s, upper)
        v = v + controls[t, 0] * step_s
    return controls


def _float_array(value, name: str, expected: str) -> np.ndarray:
    """value as a float64 array, or a PlannerInputError naming PlanningInput.<name>."""
    if isinstance(value, (str, bytes)):
        raise PlannerInputError(f"PlanningInput.{name} is a {type(value).__name__}; expected numbers {expected}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PlannerInputError(
            f"PlanningInput.{name} is not numeric ({type(exc).__name__}: {str(exc).splitlines()[0]}); "
            f"expected numbers {expected}") from None


def _ego_state(state) -> np.ndarray:
    state = _float_array(state, "ego_state", "[4] (x, y, heading, speed)")
    if state.shape != (STATE_DIM,) or not np.all(np.isfinite(state)):
        raise PlannerInputError(
            f"PlanningInput.ego_state={state!r} must be 4 finite numbers (x, y, heading, speed)")
    return state


def _ego_size(size) -> tuple[float, float]:
    try:
        length, width = (float(v) for v in size)
    except (TypeError, ValueError):
        raise PlannerInputError(f"PlanningInput.ego_size={size!r} must be (length, width) in metres") from None
    if not (np.isfinite(length) and np.isfinite(width) and length > 0 and width > 0):
        raise PlannerInputError(f"PlanningInput.ego_size={size!r} must be positive (length, width) in metres")
    return length, width
