"""`Planner.plan`: inputs -> sanitised problem -> conflicts decided -> solves from several starts ->
a plan that passed the safety check, or a checked fallback, or the emergency stop.

Starts (PlannerConfig.starts, starts.py), solved cheapest first (by their cost on their own
problem): "initial" (inverse kinematics of the ego's top-mode prediction, as the paper does),
"warm" (the previous plan shifted), "car_following" (IDM braking for the nearest conflict). Each
start decides its conflicts yield-or-pass from its own path (decisions.py, conflicts.py). A
solution is kept if finite, no worse than its start, not reversing and clear of every probable
neighbour mode (decisions.safety_check); the cheapest kept one is returned (with
stop_at_first_safe, the first). Without one, a fallback (fallbacks.py): the first of previous
plan shifted, inverse kinematics clipped, car following, braking in lane that passes the check;
else the emergency stop in lane at `emergency_deceleration` where it lowers the predicted impact
speed by `emergency_min_impact_speed_gain`, and otherwise the normal-bounds plan with the lowest
impact speed ("lowest_impact"). Every returned plan is rolled out with the bicycle of
dynamics.py from controls inside its mode's bounds.

One Planner builds its CasADi Functions once per problem size (12-30 s for 10 neighbours x 6
modes x 3 ego discs on 2 shared cores, by load; the smaller sizes of
PlannerConfig.neighbour_capacities on first use, 3-10 s each) and is then called every step;
a step's neighbours fill the smallest size that holds them, and its costs and solves run on the
pair layout of their modes that matter (neighbour_pairs.py: 12 to 60 pairs, built on first use). Warm starts are kept per
`warm_start_key`, so one planner can plan against several reference lines in one step (the ego's lane and its neighbours)
without one line's solution warm-starting another's: call
`plan(inp, warm_start_key="left")` etc. and `reset()` at a new episode.
"""
from __future__ import annotations

import time

import numpy as np

from .compiled import resolve_backend
from .config import MODE_CONTINGENCY, PlannerConfig
from .control_bounds import control_bounds, within_bounds
from .conflicts import corridor_occupancy, nearest_conflict_limit
from .contingency_planner import ContingencyPlanner
from .decisions import accept, decided_starts, impact_speed, safety_check
from .dynamics import CONTROL_DIM, rollout
from .errors import PlannerConfigError, PlannerInputError
from .fallbacks import fallback
from .plan import Plan
from .planning_input import (PlanningInput, ego_size_of, ego_state_of, float_array, given_previous_control,
                             initial_trajectory, sanitise_neighbours)
from .neighbour_pairs import PairedProblem, out_of_reach, pair_capacities, pair_capacity_for
from .problem import (ProblemInstance, ego_disc_offsets, motion_directions, reference_blocks, select_neighbours,
                      slot_blocks)
from .reference import CentreLine, LaneReference, clean_polyline, lane_reference, reference_speed, speed_limit_at
from .residuals import TERMS, ProblemFunctions, build_problem
from .safety_check import CheckResult
from .solver import CONVERGED_STATUSES, ProjectedLevenbergMarquardt, SolveResult
from .starts import START_CAR_FOLLOWING, START_INITIAL, START_WARM, car_following_controls, initial_controls, warm_controls

#: Default warm-start slot.
DEFAULT_WARM_START_KEY = "default"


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
        #: neighbour-mode pairs -> (Functions, solver) of a pair layout, built on first use (paired_problem)
        self._paired: dict[int, tuple[ProblemFunctions, ProjectedLevenbergMarquardt]] = {}
        self._warm: dict[str, np.ndarray] = {}  # key -> [T, 2] last returned controls
        self._contingency: ContingencyPlanner | None = None  # built on the first contingency plan

    def _sized_entry(self, slots: int) -> tuple[ProblemFunctions, ProjectedLevenbergMarquardt, str, object]:
        if slots not in self._sized:
            problem, backend, library = resolve_backend(build_problem(self.config, slots), self.config.solver)
            solver = ProjectedLevenbergMarquardt(problem, self.lower, self.upper, self.config.solver)
            self._sized[slots] = (problem, solver, backend, library)
        return self._sized[slots]

    def paired_problem(self, pairs: int) -> tuple[ProblemFunctions, ProjectedLevenbergMarquardt]:
        """(Functions, solver) of the pair layout of `pairs` neighbour-mode pairs (one of
        neighbour_pairs.pair_capacities), built on first use (seconds)."""
        if pairs not in self._paired:
            problem, _, _ = resolve_backend(build_problem(self.config, pairs, modes=1), self.config.solver)
            self._paired[pairs] = (problem, ProjectedLevenbergMarquardt(problem, self.lower, self.upper,
                                                                        self.config.solver))
        return self._paired[pairs]

    def sized_problem(self, slots: int) -> tuple[ProblemFunctions, ProjectedLevenbergMarquardt]:
        """(Functions, solver) of the problem with `slots` neighbour slots (one of
        PlannerConfig.problem_sizes), built on first use (seconds)."""
        if slots not in self.config.problem_sizes:
            raise PlannerConfigError(f"no problem of {slots} neighbour slots; sizes: {self.config.problem_sizes}")
        problem, solver, _, _ = self._sized_entry(slots)
        return problem, solver

    def build_all_sizes(self) -> None:
        """Build every problem size now: each slot layout, each pair layout, and in contingency
        mode every tree problem too (benchmarks: no timed call should include a build; minutes for
        the trees)."""
        for slots in self.config.problem_sizes:
            self._sized_entry(slots)
        for pairs in pair_capacities(self.config):
            self.paired_problem(pairs)
        if self.config.mode == MODE_CONTINGENCY:
            self.contingency_planner().build_all_trees()

    def contingency_planner(self) -> ContingencyPlanner:
        """The contingency mode's step planner of this Planner (its tree problems), made on first use."""
        if self._contingency is None:
            self._contingency = ContingencyPlanner(self)
        return self._contingency

    # ------------------------------------------------------------------ warm starts
    def reset(self, warm_start_key: str | None = None) -> None:
        """Forget the warm start of one key, or of all keys (a new episode)."""
        if warm_start_key is None:
            self._warm.clear()
        else:
            self._warm.pop(warm_start_key, None)
        if self._contingency is not None:
            self._contingency.reset(warm_start_key)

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

    def _previous_control(self, inp: PlanningInput, key: str) -> np.ndarray | None:
        """The control the first step's jerk and steering-rate terms start from, inside the normal
        bounds: from a control beyond them (highway-env's IDM accelerates at up to 6 m/s^2 before a
        takeover) the first step's jump is unavoidable, and pricing it only bends the plan (a swerve
        that loses arc length instead of braking). The given one, else this key's last plan's first."""
        given = given_previous_control(inp, self.config)
        if given is not None:
            return given
        last = self._warm.get(key)
        return None if last is None else last[0].copy()

    # ------------------------------------------------------------------ the step
    def build_instance(self, inp: PlanningInput, warm_start_key: str = DEFAULT_WARM_START_KEY) -> ProblemInstance:
        """The least-squares problem plan() would solve for this input (no solve, no state change)."""
        cfg = self.config
        T = cfg.horizon_steps
        state0 = ego_state_of(inp.ego_state)
        ego_size = ego_size_of(inp.ego_size)
        line = clean_polyline(inp.reference_line)
        centre = CentreLine.of(line)
        neighbours, notes = sanitise_neighbours(inp, cfg)
        initial = initial_controls(state0, initial_trajectory(inp, state0, cfg, notes), cfg)
        warm = self.warm_start(warm_start_key)
        if warm is not None:
            warm = warm_controls(warm, state0, cfg)
        previous = self._previous_control(inp, warm_start_key)
        lower, upper = control_bounds(previous, state0[3], cfg)  # the first acceleration jerk-bounded
        initial = within_bounds(initial, lower, upper)
        if warm is not None:
            warm = within_bounds(warm, lower, upper)
        # Neighbour selection from the start whose path we trust most: the warm plan if any.
        query_controls = warm if warm is not None else initial
        query = rollout(state0, query_controls, cfg.step_s, cfg.wheelbase)[:, :2]
        slots = select_neighbours(neighbours, query, centre, state0, cfg)
        problem, solver = self.sized_problem(cfg.problem_size_for(len(slots)))
        headings = np.full(len(neighbours.valid), np.nan) if neighbours.heading is None else neighbours.heading
        directions = motion_directions(neighbours.traj, headings, centre, cfg.margins.min_motion)
        ego_s0 = float(lane_reference(centre, state0[None, :2]).arclength[0])
        occupancy = corridor_occupancy(centre, neighbours.traj, directions, neighbours.probs, neighbours.valid,
                                       neighbours.size, ego_s0, ego_size, cfg.conflicts)
        instance = ProblemInstance(
            problem=problem, solver=solver, params=np.zeros(0), lower=lower, upper=upper,
            state0=state0, initial=initial, warm=warm, reference=None, line=line, centre=centre,
            raw_line=float_array(inp.reference_line, "reference_line", "[P, 2]"),
            speed_limit=inp.speed_limit, previous_control=previous, ego_size=ego_size,
            neighbours=neighbours, slots=slots, notes=tuple(notes), directions=directions,
            occupancy=occupancy, ego_arclength=ego_s0)
        instance.neighbour_blocks = slot_blocks(instance, cfg)
        instance.paired = self._paired_of(instance)
        s_ahead = ego_s0 + np.maximum(state0[3], 0.0) * cfg.step_s * np.arange(1, T + 1)
        instance.following_speed = reference_speed(  # speed_limit_at validates speed_limit
            speed_limit_at(instance.raw_line, inp.speed_limit, s_ahead), np.zeros(T), cfg.max_lateral_acceleration)
        start_controls = {START_INITIAL: initial, START_WARM: warm}
        following_limit = nearest_conflict_limit(occupancy, ego_s0, ego_size[0])
        if START_CAR_FOLLOWING in cfg.starts:
            start_controls[START_CAR_FOLLOWING] = within_bounds(
                car_following_controls(instance, following_limit, cfg), lower, upper)
        instance.starts = decided_starts(instance, start_controls, previous, cfg)
        first = list(instance.starts.values())[0]
        instance.params, instance.reference = first.params, first.reference
        return instance

    def _paired_of(self, inst: ProblemInstance) -> PairedProblem:
        """The instance's problem on its slotted modes of p > 0 that some plan within its control
        bounds brings into the solver's reach (neighbour_pairs.out_of_reach)."""
        blocks = inst.neighbour_blocks
        far = out_of_reach(blocks["nbr_pos"], blocks["nbr_margin"],
                           ego_disc_offsets(inst.ego_size, inst.problem.layout.discs), inst.state0,
                           inst.lower[0::CONTROL_DIM], inst.upper[0::CONTROL_DIM], self.config.step_s)
        pairs = np.argwhere((blocks["nbr_sqrt_weight"] > 0) & ~far)
        problem, solver = self.paired_problem(pair_capacity_for(self.config, len(pairs)))
        return PairedProblem(problem, solver, inst.problem.layout, pairs)

    def plan(self, inp: PlanningInput, warm_start_key: str = DEFAULT_WARM_START_KEY) -> Plan:
        """Plan T steps from inp.ego_state; warm-starts from this key's previous plan shifted. In
        contingency mode (PlannerConfig.mode) the plan is the shared segment and the most probable
        branch, the whole tree on Plan.contingency (contingency_planner.py)."""
        t_start = time.perf_counter()
        if self.config.mode == MODE_CONTINGENCY:
            return self.contingency_planner().plan(inp, warm_start_key, t_start)
        return self.plan_instance(self.build_instance(inp, warm_start_key), warm_start_key, t_start)

    def plan_instance(self, inst: ProblemInstance, warm_start_key: str, t_start: float) -> Plan:
        """The robust plan of a built instance (build_instance), from its starts or a fallback."""
        cfg = self.config
        T = cfg.horizon_steps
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
            start_cost_final = start.cost if params is start.params else inst.cost(u0.reshape(-1), params)
            accepted, reason = accept(result, start_cost_final, state0, cfg)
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
            fallback_name, reason = None, None
            if result.status not in CONVERGED_STATUSES:
                reason = (f"solver did not converge (status {result.status}, {result.iterations} iterations); "
                          "its improved plan is used")
            success = result.status in CONVERGED_STATUSES
        else:
            controls, fallback_name, check, fb_reason, solution = fallback(inst, overlapping, cfg)
            if solution is None:
                start_name, params, ref = next(iter(inst.starts)), inst.params, inst.reference
            else:  # an overlapping solution driven as the lowest-impact plan: its status, problem, reference
                start_name, result, params, ref = solution[:4]
            reason = "; ".join(reasons + [fb_reason])
            success = False
        status = result.status if result is not None else "no_start"
        states = rollout(state0, controls, cfg.step_s, cfg.wheelbase)
        term_values = inst.solver.term_costs(controls.reshape(-1), params)  # any plan, fallbacks beyond the bounds too
        costs = {name: float(v) for name, v in zip(TERMS, term_values)}
        self._warm[warm_start_key] = controls.copy()
        return Plan(
            controls=controls, states=states, costs=costs, total_cost=float(np.sum(term_values)),
            status=status, success=success, iterations=iterations,
            solve_time_s=time.perf_counter() - t_start, solver_time_s=solver_time, fallback=fallback_name,
            fallback_reason=reason or None, start=start_name,
            projected_gradient=result.projected_gradient if result is not None else float("nan"),
            stationarity=result.stationarity if result is not None else float("nan"), notes=inst.notes,
            reference=ref, safety_check_passed=check.passed, min_clearance=check.min_clearance,
            conflicts=inst.starts[start_name].decisions, starts_solved=tuple(solved))

    def _solve(self, inst: ProblemInstance, u0: np.ndarray, params: np.ndarray, ref: LaneReference,
               speed_cap: np.ndarray) -> tuple[SolveResult, np.ndarray, LaneReference, int, float]:
        """Solve from u0; re-project on the centre line where the solution left the reference
        points (curve transitions) and re-solve warm. (result, params, ref, iterations, seconds)."""
        cfg = self.config
        result = inst.solve(u0, params)
        iterations, seconds = result.iterations, result.solve_time_s
        if (cfg.reproject and np.all(np.isfinite(result.controls))
                and result.status in CONVERGED_STATUSES):
            path = rollout(inst.state0, result.controls.reshape(-1, CONTROL_DIM), cfg.step_s, cfg.wheelbase)[:, :2]
            new_ref = lane_reference(inst.centre, path)
            if np.max(np.abs(new_ref.curvature - ref.curvature)) > cfg.reprojection_curvature_tolerance:
                ref = new_ref
                params = inst.problem.layout.replace(params, **reference_blocks(inst, ref, speed_cap, cfg))
                result = inst.solve(result.controls, params)
                iterations += result.iterations
                seconds += result.solve_time_s
        return result, params, ref, iterations, seconds

    def _check(self, inst: ProblemInstance, controls: np.ndarray) -> CheckResult:
        """decisions.safety_check of controls [T, 2] with this planner's configuration."""
        return safety_check(inst, controls, self.config)

    def _impact_speed(self, inst: ProblemInstance, controls: np.ndarray, check: CheckResult) -> float:
        """decisions.impact_speed of controls [T, 2] with this planner's configuration."""
        return impact_speed(inst, controls, check, self.config)
