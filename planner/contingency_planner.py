"""The contingency mode's step: scenarios -> the tree problem from several starts -> the guarantee
check -> the plan, or the robust plan, or (through it) its fallbacks and the emergency stop.

The branched neighbours are those whose modes of p >= ContingencySettings.probability_floor
differ in what they demand of the ego (branched_neighbours: some reach into its corridor and some
do not, or their yield limits, conflicts.mode_yield_limits, lie demand_tolerance apart), the
nearest max_branched_neighbours of them; every other neighbour is walled off in every branch as
in the robust mode. Without one the robust plan is the contingency plan (nothing to branch on).
Starts, tried in this order until one passes (each built only when the ones before it failed):
"warm" (the previous tree shifted one step, each branch from the previous branch of the same
scenario, the shared segment from the most probable one), "initial" (inverse kinematics of the
ego's top mode in every branch) and "car_following" (each branch IDM behind its own scenario's
conflicts, the shared segment the most probable scenario's). Each branch decides its own conflicts yield-or-pass from its own path against its own scenario (decisions.start_problem).

The guarantee (`guarantee`), with the robust mode's exact box check (decisions.check_states):
the shared segment clears every mode of p >= the floor; every branch clears its own scenario
(its assigned modes of the branched neighbours and those of the assignments merged into it,
scenario_tree.ScenarioSet.merged_modes; every mode of p >= mode_probability_threshold of the
others), braking no harder than ContingencySettings.branch_braking (a box bound of the branch
controls); and every mode of p >= the floor of a branched neighbour is cleared by some branch.
A tree that fails it, or whose solution is not finite, is worse than its start or reverses, is
not driven: the robust plan is (recorded as the fallback "robust_plan" where it is a solution,
else as the robust plan's own fallback, the contingency's reasons first).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .config import PROBABILITY_SUM_TOLERANCE, ContingencySettings, PlannerConfig
from .conflicts import CorridorOccupancy, corridor_occupancy, mode_yield_limits, nearest_conflict_limit
from .contingency_problem import TreeFunctions, build_tree_problem
from .decisions import accept, braking_envelope, check_states, start_problem
from .dynamics import CONTROL_DIM, rollout
from .neighbour_pairs import out_of_reach, pair_capacities, pair_capacity_for, pair_params
from .plan import Plan
from .planning_input import check_probabilities
from .problem import ProblemInstance
from .residuals import NO_YIELD_LIMIT, TERMS, weight_vector
from .scenario_tree import ScenarioSet, risk_weights, scenario_set
from .solver import CONVERGED_STATUSES, ProjectedLevenbergMarquardt, SolveResult
from .starts import car_following_controls

#: The occupancy the scenarios are read from holds every mode of p above this (not only the probable ones).
ANY_MODE_PROBABILITY = 1e-9
#: The most probable scenario is the first (scenario_tree.scenario_set); its branch is the plan driven.
NOMINAL_SCENARIO = 0
#: The smaller tree problem's branch count (branch_capacities).
MIN_TREE_BRANCHES = 2
#: The fallback recorded when the tree is not driven and the robust plan is.
FALLBACK_ROBUST = "robust_plan"
TREE_STARTS = ("warm", "initial", "car_following")
#: CVaR weights that moved less than this (max abs) end the re-weighting.
WEIGHT_TOLERANCE = 1e-3
#: [m/s^2] a branch acceleration this far below acceleration_range[0] counts as harder braking.
BRAKING_SLACK = 1e-9


@dataclass(frozen=True)
class Guarantee:
    """The contingency plan's check (module docstring)."""

    passed: bool
    reason: str  #: why not ("" when passed)
    shared_min_clearance: float  #: [m] of the shared segment to every mode of p >= the floor
    branch_min_clearance: np.ndarray  #: [S] [m] of each branch to its own scenario
    uncovered: tuple[tuple[int, int], ...] = ()  #: (neighbour, mode) of p >= the floor no branch clears


@dataclass
class ContingencyPlan:
    """The tree behind a contingency plan: Plan.controls is the shared segment and branch `nominal`."""

    shared_steps: int
    controls: np.ndarray  #: [S, T, 2] every branch, the shared segment included
    states: np.ndarray  #: [S, T, 4]
    scenarios: ScenarioSet
    weights: np.ndarray  #: [S] the branch weights of the cost (probabilities, or CVaR's)
    branch_costs: np.ndarray  #: [S] J_s, each branch's own cost, unweighted
    guarantee: Guarantee
    nominal: int  #: the most probable scenario's branch (NOMINAL_SCENARIO)
    #: branches braking harder than acceleration_range[0] (down to ContingencySettings.branch_braking)
    hard_braking_branches: tuple[int, ...] = ()


@dataclass(frozen=True)
class TreeSolve:
    """One tree solve of a plan, as ContingencyPlanner.solve_log records it (benchmarks: the same
    problem handed to another solver)."""

    tree: "TreeFunctions"
    solver: ProjectedLevenbergMarquardt
    u0: np.ndarray  #: [n] the start
    params: np.ndarray  #: [P] the problem's parameters at the start (before any CVaR re-weighting)
    lower: np.ndarray  #: [n]
    upper: np.ndarray  #: [n]
    result: SolveResult  #: the solve's result (the last re-weighted solve with CVaR)


@dataclass
class TreeStep:
    """One step's tree problem: the robust instance it extends and what the branches share."""

    inst: ProblemInstance
    occupancy: CorridorOccupancy  #: every mode of p > 0
    scenarios: ScenarioSet  #: padded to the problem's branches (branch_capacities)
    tree: TreeFunctions
    solver: ProjectedLevenbergMarquardt
    lower: np.ndarray  #: [n]
    upper: np.ndarray  #: [n]
    braking: tuple[np.ndarray, np.ndarray]  #: decisions.braking_envelope
    config: PlannerConfig
    #: [M, K] bool, (slot, mode) pairs whose safety rows no plan within the bounds brings into the
    #: solver's reach (out_of_reach) over the horizon, and over the shared segment: left out of the pairs
    out_of_reach: np.ndarray | None = None
    out_of_reach_shared: np.ndarray | None = None
    shared_params: np.ndarray | None = None


def branch_capacities(scenarios: int) -> tuple[int, ...]:
    """The branch counts a tree problem is built with, smallest first: MIN_TREE_BRANCHES (a
    branched neighbour's two futures, the commonest tree) and the configured `scenarios`. A
    scenario set of fewer scenarios runs on the smallest that holds it, padded (ScenarioSet.padded:
    the same optimum), so that two scenarios do not pay for S branches."""
    return tuple(sorted({min(MIN_TREE_BRANCHES, scenarios), scenarios}))


def demands_differ(limits: np.ndarray, tolerance: float) -> bool:
    """Whether yield limits [k, T] of one neighbour's probable modes (conflicts.mode_yield_limits)
    demand different things of the ego: at some step one mode asks for a yield and another does
    not, or two yield limits lie tolerance [m] or more apart."""
    asks = limits < NO_YIELD_LIMIT  # [k, T]
    if np.any(asks.any(axis=0) & ~asks.all(axis=0)):
        return True
    both = asks.all(axis=0)
    return bool(both.any() and np.ptp(limits[:, both], axis=0).max() >= tolerance)


def branched_neighbours(occ: CorridorOccupancy, slotted: set[int], ego_s0: float, ego_length: float,
                        settings: ContingencySettings) -> np.ndarray:
    """[C] the sanitised indices of the slotted neighbours the tree branches on: those whose modes of
    p >= probability_floor (not closing from behind) differ in what they demand of the ego
    (demands_differ), the max_branched_neighbours whose first entry into the corridor is nearest.
    A neighbour whose probable modes demand the same (all conflict alike, or none conflicts) gains
    nothing from a branch per mode: it is walled off in every branch as in the robust mode."""
    limits = mode_yield_limits(occ, ego_s0, ego_length)  # [C', T]
    probable = (occ.probability >= settings.probability_floor) & ~occ.closing_from_behind & ~occ.behind
    entry: dict[int, float] = {}
    for j in sorted(slotted):
        rows = np.flatnonzero(probable & (occ.neighbour == j))
        if len(rows) < 2 or not demands_differ(limits[rows], settings.demand_tolerance):
            continue
        entries = [occ.s_min[c, np.flatnonzero(occ.occupied[c])[0]] for c in rows if occ.occupied[c].any()]
        entry[j] = float(min(entries))
    order = sorted(entry, key=lambda j: (entry[j], j))
    return np.array(order[:settings.max_branched_neighbours], dtype=int)


def scenario_rows(step: TreeStep, s: int, threshold: float) -> np.ndarray:
    """[C'] bool: the occupancy rows of scenario s's world: the branched neighbours' assigned modes,
    the other neighbours' modes of p >= threshold."""
    occ, sc = step.occupancy, step.scenarios
    rows = occ.probability >= threshold
    for j in np.unique(occ.neighbour):
        modes = sc.modes_of(s, int(j))
        if modes is not None:
            mine = occ.neighbour == j
            rows[mine] = np.isin(occ.mode[mine], modes)
    return rows


def _subset(occ: CorridorOccupancy, rows: np.ndarray) -> CorridorOccupancy:
    return CorridorOccupancy(*(getattr(occ, f)[rows] for f in (
        "neighbour", "mode", "probability", "s_centre", "s_min", "s_max", "lateral", "occupied", "behind",
        "same_direction")))


def branch_sqrt_weights(inst: ProblemInstance, scenarios: ScenarioSet, s: int, sqrt_w: np.ndarray) -> np.ndarray:
    """[M, K] the slots' mode weights sqrt_w (the robust problem's, sqrt(p)) in branch s: each
    branched neighbour's modes of its assigned group at 1 (certain in this branch), its others at 0."""
    sqrt_w = np.array(sqrt_w)
    for slot, (j, _) in enumerate(inst.slots):
        modes = scenarios.modes_of(s, j)
        if modes is not None:
            sqrt_w[slot] = 0.0
            sqrt_w[slot, modes] = 1.0
    return sqrt_w


def shared_pairs(inst: ProblemInstance, floor: float, far: np.ndarray) -> np.ndarray:
    """[n, 2] (slot, mode) of every slotted neighbour's modes of p >= floor but those `far` [M, K]:
    the shared segment's pairs."""
    return np.array([(slot, k) for slot, (j, _) in enumerate(inst.slots)
                     for k in np.flatnonzero((inst.neighbours.probs[j] >= floor) & ~far[slot])],
                    dtype=int).reshape(-1, 2)


def tree_pairs_needed(inst: ProblemInstance, scenarios: ScenarioSet, floor: float, far: np.ndarray,
                      far_shared: np.ndarray) -> int:
    """The most neighbour-mode pairs of weight > 0 (and not `far` [M, K]) of any branch or of the
    shared segment (not `far_shared`)."""
    robust = inst.problem.layout.block(inst.params, "nbr_sqrt_weight")
    branches = [np.count_nonzero((branch_sqrt_weights(inst, scenarios, s, robust) > 0) & ~far)
                for s in range(scenarios.count)]
    return max(branches + [len(shared_pairs(inst, floor, far_shared))])


def branch_params(step: TreeStep, s: int, controls: np.ndarray, weight: float) -> tuple[np.ndarray, tuple]:
    """(params [P_branch], yield decisions) of branch s started from controls [T, 2]: its own
    scenario's conflicts and modes (the branched neighbours' assigned mode at weight 1), its
    weights scaled by sqrt(weight), its modes of weight > 0 as the tree's pairs."""
    inst, cfg = step.inst, step.config
    occ = _subset(step.occupancy, scenario_rows(step, s, cfg.conflicts.mode_probability_threshold))
    params, _, decisions, _ = start_problem(inst, occ, controls, step.braking, cfg)
    robust = inst.problem.layout
    sqrt_w = branch_sqrt_weights(inst, step.scenarios, s, robust.block(params, "nbr_sqrt_weight"))
    params = robust.replace(params, nbr_sqrt_weight=sqrt_w, weights=np.sqrt(weight) * weight_vector(cfg))
    pairs = np.argwhere((sqrt_w > 0) & ~step.out_of_reach)
    return pair_params(robust, params, step.tree.layout.branch, pairs), decisions


def shared_params(step: TreeStep) -> np.ndarray:
    """[P_shared] the shared segment's safety rows over the first Ts steps: every slotted mode of
    p >= the probability floor as a pair at weight 1."""
    cfg, inst = step.config, step.inst
    shared = step.tree.layout.shared
    pairs = shared_pairs(inst, cfg.contingency.probability_floor, step.out_of_reach_shared)
    sqrt_w = np.zeros((shared.neighbours, 1))
    sqrt_w[:len(pairs)] = 1.0
    return pair_params(inst.problem.layout, inst.params, shared, pairs, nbr_sqrt_weight=sqrt_w,
                       yield_limit=np.full(shared.steps, NO_YIELD_LIMIT), weights=weight_vector(cfg))


def tree_problem(step: TreeStep, controls: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """(u0 [n], params [P], decisions per branch) of the tree started from controls [S, T, 2]
    (the shared segment of branch 0 in every branch), branch weights [S]."""
    layout = step.tree.layout
    u0 = np.clip(layout.tree_controls(controls), step.lower, step.upper)
    per_branch = layout.branch_controls(u0)
    packed, decisions = [], []
    for s in range(layout.branches):
        params, dec = branch_params(step, s, per_branch[s], float(weights[s]))
        packed.append(params)
        decisions.append(dec)
    if step.shared_params is None:
        step.shared_params = shared_params(step)
    return u0, layout.pack(packed, step.shared_params), decisions


def reweighted(step: TreeStep, params: np.ndarray, old: np.ndarray, new: np.ndarray) -> np.ndarray:
    """params with every branch's weights rescaled from weights `old` [S] to `new` [S]."""
    layout = step.tree.layout
    out = np.array(params)
    for s in range(layout.branches):
        sl = slice(s * layout.branch.size, (s + 1) * layout.branch.size)
        scaled = layout.branch.block(out[sl], "weights") * np.sqrt(new[s] / old[s])
        out[sl] = layout.branch.replace(out[sl], weights=scaled)
    return out


def solve_tree(step: TreeStep, u0: np.ndarray, params: np.ndarray, weights: np.ndarray
               ) -> tuple[SolveResult, np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Solve the tree from u0; with cvar_alpha < 1, re-weight by CVaR at the branch costs (the
    mean of the Rockafellar-Uryasev weights at the solutions so far) and re-solve warm
    (cvar_iterations solves at most). (result, params, weights, branch costs J_s [S],
    iterations, seconds)."""
    c = step.config.contingency
    result = step.solver.solve(u0, params, step.lower, step.upper)
    iterations, seconds = result.iterations, result.solve_time_s
    costs = branch_costs(step, result.controls, params, weights)
    tail = []  # the Rockafellar-Uryasev weights at each solution so far
    for _ in range(c.cvar_iterations - 1 if c.cvar_alpha < 1 else 0):
        tail.append(risk_weights(costs, step.scenarios.probability, c.cvar_alpha))
        # Averaged: a branch that leaves the tail once re-weighted would otherwise flip back and forth.
        new = np.mean(tail, axis=0)
        if np.max(np.abs(new - weights)) < WEIGHT_TOLERANCE or not np.all(np.isfinite(result.controls)):
            break
        params, weights = reweighted(step, params, weights, new), new
        result = step.solver.solve(result.controls, params, step.lower, step.upper)
        iterations += result.iterations
        seconds += result.solve_time_s
        costs = branch_costs(step, result.controls, params, weights)
    return result, params, weights, costs, iterations, seconds


def branch_costs(step: TreeStep, u: np.ndarray, params: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """[S] J_s: each branch's own cost at u, unweighted."""
    return step.tree.branch_cost_values(u, params) / np.maximum(weights, 1e-300)


def guarantee(step: TreeStep, states: np.ndarray) -> Guarantee:
    """The check of branch states [S, T, 4] (module docstring)."""
    cfg, inst, occ, sc = step.config, step.inst, step.occupancy, step.scenarios
    floor = cfg.contingency.probability_floor
    probable = (occ.probability >= floor) & ~occ.closing_from_behind
    shared = check_states(inst, states[0, :cfg.shared_steps], occ, probable, cfg)
    reasons = [] if shared.passed else [
        f"shared segment overlaps neighbour {shared.overlapping[0][0]} mode {shared.overlapping[0][1]} "
        f"at step {shared.first_overlap_step + 1}"]
    own = []
    for s in range(sc.count):
        check = check_states(inst, states[s], occ, scenario_rows(step, s, cfg.conflicts.mode_probability_threshold)
                             & ~occ.closing_from_behind, cfg)
        own.append(check.min_clearance)
        if not check.passed:
            reasons.append(f"branch {s} overlaps its neighbour {check.overlapping[0][0]} mode "
                           f"{check.overlapping[0][1]} at step {check.first_overlap_step + 1}")
    # A mode is cleared by a branch unless it is among the branch's overlapping pairs: the check
    # finds every overlapping row of those it is given exactly, each on its own (check_plan, and
    # check_states' cars from behind), so one check a branch over all the modes says it for each.
    candidates = probable & np.isin(occ.neighbour, sc.neighbours)
    uncovered = []
    if candidates.any():
        hits = [set(check_states(inst, states[s], occ, candidates, cfg).overlapping) for s in range(sc.count)]
        for c in np.flatnonzero(candidates):
            pair = (int(occ.neighbour[c]), int(occ.mode[c]))
            if all(pair in hit for hit in hits):
                uncovered.append(pair)
    if uncovered:
        reasons.append(f"no branch clears neighbour {uncovered[0][0]} mode {uncovered[0][1]}")
    return Guarantee(not reasons, "; ".join(reasons), shared.min_clearance, np.array(own), tuple(uncovered))


def check_tree(step: TreeStep, result: SolveResult, start_cost: float) -> tuple[Guarantee | None, np.ndarray, str]:
    """(the guarantee or None where the solution is not accepted, branch states [S, T, 4], why not)."""
    cfg, inst = step.config, step.inst
    controls = step.tree.layout.branch_controls(result.controls)
    states = np.stack([rollout(inst.state0, c, cfg.step_s, cfg.wheelbase) for c in controls])
    for s, branch in enumerate(controls):
        ok, why = accept(replace(result, controls=branch.reshape(-1)), start_cost, inst.state0, cfg)
        if not ok:
            return None, states, f"branch {s}: {why}"
    check = guarantee(step, states)
    return check, states, check.reason


class ContingencyPlanner:
    """The contingency mode of one Planner: its tree problems (per neighbour slots, built on first
    use) and the previous trees per warm-start key."""

    def __init__(self, planner) -> None:
        self.planner = planner
        self.config = planner.config
        #: (neighbour-mode pairs, branches) -> the tree problem and its solver
        self._trees: dict[tuple[int, int], tuple[TreeFunctions, ProjectedLevenbergMarquardt]] = {}
        #: key -> (branched neighbours [C], assignments [S, C], probability [S], controls [S, T, 2])
        self._previous: dict[str, tuple] = {}
        #: A list to append every tree solve to (TreeSolve), or None (the default: nothing kept).
        self.solve_log: list[TreeSolve] | None = None

    def tree(self, pairs: int, branches: int) -> tuple[TreeFunctions, ProjectedLevenbergMarquardt]:
        """The tree problem of `pairs` neighbour-mode pairs (one of pair_capacities) and `branches`
        branches and its solver, built on first use (seconds)."""
        if (pairs, branches) not in self._trees:
            cfg = self.config
            tree = build_tree_problem(cfg, pairs, branches)
            n = tree.layout.num_controls
            self._trees[pairs, branches] = (tree, ProjectedLevenbergMarquardt(tree.functions, np.full(n, -np.inf),
                                                                               np.full(n, np.inf), cfg.solver))
        return self._trees[pairs, branches]

    def build_all_trees(self) -> None:
        """Build the tree problem of every pair capacity and branch capacity now (benchmarks)."""
        for pairs in pair_capacities(self.config):
            for branches in branch_capacities(self.config.contingency.scenarios):
                self.tree(pairs, branches)

    def reset(self, warm_start_key: str | None = None) -> None:
        if warm_start_key is None:
            self._previous.clear()
        else:
            self._previous.pop(warm_start_key, None)

    def plan(self, inp, warm_start_key: str, t_start: float) -> Plan:
        """The contingency plan of inp (module docstring)."""
        cfg = self.config
        check_probabilities(inp, PROBABILITY_SUM_TOLERANCE)
        inst = self.planner.build_instance(inp, warm_start_key)
        step = self._step(inst)
        if step is None:  # nothing to branch on
            self._previous.pop(warm_start_key, None)
            return self.planner.plan_instance(inst, warm_start_key, t_start)
        reasons, iterations, seconds, solved = [], 0, 0.0, []
        for name, controls in self._starts(step, warm_start_key):
            weights = step.scenarios.probability.copy()
            u0, params, decisions = tree_problem(step, controls, weights)
            start_params = params
            result, params, weights, costs, its, secs = solve_tree(step, u0, params, weights)
            if self.solve_log is not None:
                self.solve_log.append(TreeSolve(step.tree, step.solver, u0, start_params, step.lower, step.upper,
                                                result))
            solved.append(name)
            iterations, seconds = iterations + its, seconds + secs
            check, states, why = check_tree(step, result, step.solver.cost(u0, params))
            if check is None or not check.passed:
                reasons.append(f"contingency {name}: {why}")
                continue
            tree = ContingencyPlan(cfg.shared_steps, step.tree.layout.branch_controls(result.controls), states,
                                   step.scenarios, weights, costs, check, NOMINAL_SCENARIO,
                                   _hard_braking(step.tree.layout.branch_controls(result.controls), cfg))
            return self._plan_of(step, tree, result, params, decisions, (iterations, seconds, solved), warm_start_key,
                                 t_start)
        plan = self.planner.plan_instance(inst, warm_start_key, t_start)
        self._previous.pop(warm_start_key, None)
        plan.fallback_reason = "; ".join(reasons + ([plan.fallback_reason] if plan.fallback_reason else []))
        plan.fallback = plan.fallback or FALLBACK_ROBUST
        plan.success = False
        return plan

    def _step(self, inst: ProblemInstance) -> TreeStep | None:
        """The step's tree problem, or None where no neighbour conflicts (the robust plan is driven)."""
        cfg = self.config
        c = cfg.contingency
        nb = inst.neighbours
        occ = corridor_occupancy(inst.centre, nb.traj, inst.directions, nb.probs, nb.valid, nb.size, inst.ego_arclength,
                                 inst.ego_size, replace(cfg.conflicts, mode_probability_threshold=ANY_MODE_PROBABILITY))
        branched = branched_neighbours(occ, {j for j, _ in inst.slots}, inst.ego_arclength, inst.ego_size[0], c)
        if len(branched) == 0:
            return None
        scenarios = scenario_set(branched, nb.probs[branched], nb.traj[branched, :, -1], c.scenarios,
                                 c.mode_merge_distance, c.probability_floor if c.plan_merged_modes else None)
        branches = next(b for b in branch_capacities(c.scenarios) if b >= scenarios.count)
        scenarios = scenarios.padded(branches)
        # every branch's acceleration bounds per step (TreeLayout.tree_bounds: the shared steps keep the
        # plan's, the branch steps brake down to branch_braking)
        accel_lower, accel_upper = inst.lower[0::CONTROL_DIM].copy(), inst.upper[0::CONTROL_DIM]
        accel_lower[cfg.shared_steps:] = c.branch_braking
        pos, margin, offsets = (inst.problem.layout.block(inst.params, name)
                                for name in ("nbr_pos", "nbr_margin", "ego_disc_offset"))
        far, far_shared = (out_of_reach(pos[:, :, :steps], margin, offsets, inst.state0, accel_lower[:steps],
                                        accel_upper[:steps], cfg.step_s)
                           for steps in (cfg.horizon_steps, cfg.shared_steps))
        needed = tree_pairs_needed(inst, scenarios, c.probability_floor, far, far_shared)
        tree, solver = self.tree(pair_capacity_for(cfg, needed), branches)
        lower, upper = tree.layout.tree_bounds(inst.lower, inst.upper, c.branch_braking)
        return TreeStep(inst, occ, scenarios, tree, solver, lower, upper,
                        braking_envelope(inst, inst.previous_control, cfg), cfg, far, far_shared)

    def _starts(self, step: TreeStep, key: str):
        """(name, controls [S, T, 2]) of the tree's starts, in TREE_STARTS order."""
        cfg, inst = self.config, step.inst
        S = step.scenarios.count
        previous = self._previous.get(key)
        if previous is not None:
            yield "warm", _shifted(previous, step.scenarios, cfg.shared_steps)
        yield "initial", np.repeat(inst.initial[None], S, axis=0)
        threshold = cfg.conflicts.mode_probability_threshold
        branches = []
        for s in range(S):
            occ = _subset(step.occupancy, scenario_rows(step, s, threshold))
            limit = nearest_conflict_limit(occ, inst.ego_arclength, inst.ego_size[0])
            branches.append(car_following_controls(inst, limit, cfg))
        yield "car_following", np.stack(branches)

    def _plan_of(self, step: TreeStep, tree: ContingencyPlan, result: SolveResult, params: np.ndarray,
                 decisions: list, solved: tuple, key: str, t_start: float) -> Plan:
        """The Plan of a tree that passed: the shared segment and the nominal branch."""
        cfg, inst = self.config, step.inst
        iterations, seconds, names = solved
        s = tree.nominal
        controls, states = tree.controls[s].copy(), tree.states[s].copy()
        self._previous[key] = (step.scenarios.neighbours.copy(), step.scenarios.assignments.copy(),
                               step.scenarios.probability.copy(), tree.controls.copy())
        self.planner.set_previous_plan(controls, key)
        terms = step.solver.term_costs(result.controls, params)
        converged = result.status in CONVERGED_STATUSES
        return Plan(
            controls=controls, states=states, costs={n: float(v) for n, v in zip(TERMS, terms)},
            total_cost=float(result.cost), status=result.status, success=converged, iterations=iterations,
            solve_time_s=time.perf_counter() - t_start, solver_time_s=seconds, fallback=None,
            fallback_reason=None if converged else f"solver did not converge (status {result.status}); its tree is used",
            start=names[-1], safety_check_passed=True, min_clearance=float(tree.guarantee.shared_min_clearance),
            conflicts=tuple(decisions[s]), starts_solved=tuple(names), projected_gradient=result.projected_gradient,
            stationarity=result.stationarity, notes=inst.notes, contingency=tree)


def _shifted(previous: tuple, scenarios: ScenarioSet, shared_steps: int) -> np.ndarray:
    """[S, T, 2] the previous tree shifted one step: each branch from the previous branch of the same
    assignment (the most probable previous one where none), the shared segment from the most probable."""
    neighbours, assignments, probability, controls = previous
    top = NOMINAL_SCENARIO
    same_neighbours = np.array_equal(neighbours, scenarios.neighbours)
    out = []
    for s in range(scenarios.count):
        match = top
        if same_neighbours:
            same = np.flatnonzero(np.all(assignments == scenarios.assignments[s], axis=1))
            match = int(same[0]) if len(same) else top
        out.append(np.vstack([controls[match][1:], controls[match][-1:]]))
    out = np.stack(out)
    out[:, :shared_steps] = np.vstack([controls[top][1:], controls[top][-1:]])[:shared_steps]
    return out


def _hard_braking(controls: np.ndarray, cfg: PlannerConfig) -> tuple[int, ...]:
    """The branches (of controls [S, T, 2]) braking harder than the normal range allows."""
    low = cfg.acceleration_range[0] - BRAKING_SLACK
    return tuple(int(s) for s in np.flatnonzero(controls[:, :, 0].min(axis=1) < low))
