"""The contingency mode's least-squares problem: a shared first segment, then one branch per scenario.

Decision variables U: the shared controls [2 Ts] (executed before the future is known), then
each branch's own controls [2 (T - Ts)], branch after branch. Branch b's trajectory is the
rollout of (shared, branch b) over the whole horizon, and it carries every residual of the
robust problem (residuals.py), with its own parameter vector: its scenario's modes for the
branched neighbours (weight 1: certain in this branch) and every mode of the others, its own
yield limits, its own lane reference, and its weights scaled by sqrt(w_b) (every residual is
linear in its weight), so the cost is sum_b w_b J_b. The shared segment adds the safety
residuals of its Ts steps against every mode of p >= the probability floor (weight 1 each:
the segment must clear them all whatever happens). All in one problem of the form the solver
takes (solver.py): each residual row touches one state of one branch, the branches' states
side by side (branch b's step t is state step b T + t), so A^T A stays block-diagonal.

Only the neighbour modes a branch weighs are in it: the robust problem's safety rows are one per
(slot, mode, step, disc), weight 0 for empty slots and modes of p = 0, and a branch would also
carry its branched neighbours' unassigned modes at weight 0. The tree's layouts hold neighbour-mode
pairs instead (neighbour_pairs.py), sized by its `pair_capacities`.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, partial

import casadi as ca
import numpy as np

from .config import PlannerConfig
from .dynamics import CONTROL_DIM, STATE_DIM, rollout_symbolic
from .residuals import (HINGE_TERMS, TERMS, ProblemFunctions, ProblemLayout, assemble_problem, build_residual_blocks,
                        casadi_hinge_terms, column_term_rows, every_row_symbols, hinge_steps, residual_column,
                        safety_rows_of, term_cost_column)
from .safety_rows import LastBinding, SafetyBlock


@dataclass(frozen=True)
class TreeLayout:
    """Sizes of the tree problem, and the packing of its controls and parameters."""

    branch: ProblemLayout  #: one branch over the whole horizon (T steps)
    shared: ProblemLayout  #: the shared segment's safety rows (Ts steps)
    branches: int  #: S

    @property
    def shared_steps(self) -> int:
        return self.shared.steps

    @property
    def horizon(self) -> int:
        return self.branch.steps

    @property
    def steps(self) -> int:
        """State steps of the problem: every branch's T side by side."""
        return self.branches * self.branch.steps

    @property
    def num_controls(self) -> int:
        return CONTROL_DIM * (self.shared_steps + self.branches * (self.horizon - self.shared_steps))

    @property
    def size(self) -> int:
        return self.branches * self.branch.size + self.shared.size

    @cached_property
    def branch_control_index(self) -> np.ndarray:
        """[S, 2T] the entries of U that make branch b's flat controls (a_0, delta_0, ...)."""
        shared = np.arange(CONTROL_DIM * self.shared_steps)
        own = CONTROL_DIM * (self.horizon - self.shared_steps)
        return np.stack([np.concatenate([shared, len(shared) + b * own + np.arange(own)])
                         for b in range(self.branches)])

    def branch_controls(self, u: np.ndarray) -> np.ndarray:
        """[S, T, 2] every branch's controls of the flat tree controls u [n]."""
        return np.asarray(u, dtype=float)[self.branch_control_index].reshape(self.branches, self.horizon, CONTROL_DIM)

    def tree_controls(self, controls: np.ndarray) -> np.ndarray:
        """[n] flat tree controls of per-branch controls [S, T, 2]; the shared part from branch 0."""
        u = np.zeros(self.num_controls)
        flat = np.asarray(controls, dtype=float).reshape(self.branches, -1)
        for b in range(self.branches - 1, -1, -1):  # branch 0 last: its shared controls stay
            u[self.branch_control_index[b]] = flat[b]
        return u

    def tree_bounds(self, lower: np.ndarray, upper: np.ndarray, branch_lower_acceleration: float
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(lower [n], upper [n]) of the tree's controls from one plan's bounds [2T]: the shared steps
        keep them, the branch steps brake down to branch_lower_acceleration."""
        branch_lower = np.array(lower, dtype=float)
        branch_lower[CONTROL_DIM * self.shared_steps::CONTROL_DIM] = branch_lower_acceleration
        lo, hi = np.zeros(self.num_controls), np.zeros(self.num_controls)
        for b in range(self.branches):
            lo[self.branch_control_index[b]] = branch_lower
            hi[self.branch_control_index[b]] = upper
        return lo, hi

    def pack(self, branch_params: list[np.ndarray], shared_params: np.ndarray) -> np.ndarray:
        """[P] the tree's parameter vector: each branch's (branch layout), then the shared segment's."""
        return np.concatenate([*branch_params, shared_params])

    def branch_params(self, params: np.ndarray, b: int) -> np.ndarray:
        """[P_branch] branch b's parameter vector (a view)."""
        return params[b * self.branch.size:(b + 1) * self.branch.size]


class BufferedCall:
    """A Function of (U [n], P [P]) -> dense outputs, called through preallocated buffers: a plain
    call converts the tree's tens of thousands of parameters to CasADi's matrices each time, which
    costs several times the evaluation itself. The values are the Function's own."""

    def __init__(self, function: ca.Function) -> None:
        self._u = np.zeros(function.numel_in(0))
        self._p = np.zeros(function.numel_in(1))
        self._out = tuple(np.zeros(function.numel_out(i)) for i in range(function.n_out()))
        self._buffer, self._trigger = function.buffer()
        self._buffer.set_arg(0, memoryview(self._u))
        self._buffer.set_arg(1, memoryview(self._p))
        for i, out in enumerate(self._out):
            self._buffer.set_res(i, memoryview(out))

    def outputs(self, u: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, ...]:
        """Every output at (u, params), copies."""
        self._u[:] = u
        self._p[:] = params
        self._trigger()
        return tuple(out.copy() for out in self._out)


@dataclass
class TreeFunctions:
    """The tree problem's Functions: those the solver takes, and the cost of each branch."""

    layout: TreeLayout
    functions: ProblemFunctions  #: of U [n], P [P]; term_costs summed over the branches
    #: (U, P) -> [S] 1/2 ||r_b||^2 of each branch's CasADi rows (every row but functions.safety_rows),
    #: as weighted (the shared rows not included), S [4N]
    casadi_branch_costs: ca.Function
    #: [S] each branch's rows in the every-row residual column
    branch_rows: tuple = ()

    @property
    def branch_costs(self) -> ca.Function:
        """(U, P) -> [S] 1/2 ||r_b||^2 of each branch's own rows, every row (a reference:
        `branch_cost_values` is the solver's); built on first use."""
        U, P, r_u = self.functions.symbols[:3]
        return self.functions.reference_function("branch_costs", lambda: ca.Function(
            "branch_costs", [U, P], [term_cost_column(r_u, self.branch_rows)]))

    @cached_property
    def branch_cost_values(self) -> "BranchCosts":
        """(u [n], params [P]) -> [S] each branch's cost, through preallocated buffers."""
        return BranchCosts(self)


class BranchCosts:
    """Each branch's own cost: the CasADi rows through preallocated buffers, plus the numpy safety
    rows of the branch (group b of functions.safety_rows; the shared segment's group is S)."""

    def __init__(self, tree: TreeFunctions) -> None:
        self._call = BufferedCall(tree.casadi_branch_costs)
        rows = tree.functions.safety_rows
        self._binding = None if rows is None else LastBinding(rows)
        self._branches = tree.layout.branches

    def __call__(self, u: np.ndarray, params: np.ndarray) -> np.ndarray:
        """[S] each branch's cost at (u [n], params [P])."""
        costs, states = self._call.outputs(u, params)
        if self._binding is not None:
            costs += self._binding(params).group_costs(states, self._branches + 1)[:self._branches]
        return costs


@dataclass
class _TreeRows:
    """A tree problem's rows on one set of symbols (`_tree_rows`)."""

    U: ca.SX
    P: ca.SX
    S: ca.SX
    smooth: list  #: every branch's smooth blocks (TERMS order less HINGE_TERMS), branch after branch
    hinges: list  #: the CasADi hinge arguments, branch after branch, then the shared segment's
    signs: list
    steps: list
    column: list  #: the residual column's pieces: each branch's rows, then the shared segment's safety rows
    rollouts: list
    safety_blocks: list  #: the numpy safety rows' blocks, each branch's, then the shared segment's


def _tree_rows(config: PlannerConfig, layout: TreeLayout, hinge_terms: tuple[str, ...]) -> _TreeRows:
    """The rows of the tree of `layout` on fresh symbols: the hinge terms `hinge_terms` in CasADi,
    the safety rows left to numpy where "safety" is not among them."""
    branch, shared, T, Ts = layout.branch, layout.shared, layout.horizon, layout.shared_steps
    with_safety = "safety" in hinge_terms
    U = ca.SX.sym("U", layout.num_controls)
    P = ca.SX.sym("P", layout.size)
    S = ca.SX.sym("S", STATE_DIM * layout.steps)
    out = _TreeRows(U, P, S, [], [], [], [], [], [], [])
    for b in range(layout.branches):
        states = S[b * STATE_DIM * T:(b + 1) * STATE_DIM * T]
        controls = U[layout.branch_control_index[b].tolist()]
        params = P[b * branch.size:(b + 1) * branch.size]
        smooth, hinge_args = build_residual_blocks(config, branch, states, controls, params, with_safety=with_safety)
        out.smooth += [smooth[name] for name in TERMS if name not in HINGE_TERMS]
        out.hinges += [hinge_args[name] for name in hinge_terms]
        out.signs += [np.full(branch.term_sizes[name], HINGE_TERMS[name]) for name in hinge_terms]
        out.steps.append(b * T + hinge_steps(branch, hinge_terms))
        out.safety_blocks.append(SafetyBlock(branch, param_offset=b * branch.size, state_offset=b * T, group=b))
        out.column.append(residual_column(smooth, hinge_args))
        state0 = params[branch.slices["state0"][0]]
        out.rollouts += rollout_symbolic(state0, ca.reshape(controls, CONTROL_DIM, T).T, config.step_s,
                                         config.wheelbase)
    # The shared segment against every mode above the floor, on branch 0's states (all branches' are equal there).
    out.safety_blocks.append(SafetyBlock(shared, param_offset=layout.branches * branch.size, state_offset=0,
                                         group=layout.branches))
    if with_safety:
        _, shared_hinges = build_residual_blocks(config, shared, S[:STATE_DIM * Ts], U[:CONTROL_DIM * Ts],
                                                 P[layout.branches * branch.size:])
        z_shared = shared_hinges["safety"]
        out.hinges.append(z_shared)
        out.signs.append(np.ones(shared.term_sizes["safety"]))
        out.steps.append(np.tile(np.repeat(np.arange(Ts), shared.discs), shared.neighbours * shared.modes))
        out.column.append(ca.fmax(0, z_shared))
    return out


def _column_rows(layout: TreeLayout, hinge_terms: tuple[str, ...]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(per term of TERMS its rows, per branch its rows) in the tree's residual column of `_tree_rows`
    with the hinge terms `hinge_terms`: each branch's rows, then the shared segment's safety rows."""
    terms = tuple(name for name in TERMS if name not in HINGE_TERMS or name in hinge_terms)
    term_rows, branch_rows, at = {name: [] for name in TERMS}, [], 0
    for _ in range(layout.branches):
        rows = column_term_rows(layout.branch, terms, at)
        for name, r in zip(TERMS, rows):
            term_rows[name].append(r)
        size = sum(len(r) for r in rows)
        branch_rows.append(np.arange(at, at + size))
        at += size
    if "safety" in hinge_terms:
        term_rows["safety"].append(at + np.arange(layout.shared.term_sizes["safety"]))
    return [np.concatenate(term_rows[name]) for name in TERMS], branch_rows


def _tree_symbols(config: PlannerConfig, layout: TreeLayout) -> tuple:
    """(U, P, r(U), S, r(S, U), S(U)) of every row of the tree of `layout`."""
    rows = _tree_rows(config, layout, tuple(HINGE_TERMS))
    return every_row_symbols(rows.U, rows.P, rows.S, ca.vertcat(*rows.column), ca.vertcat(*rows.rollouts))


def build_tree_problem(config: PlannerConfig, pairs: int, branches: int) -> TreeFunctions:
    """Build the tree problem of `branches` branches, each (and the shared segment) against up to
    `pairs` neighbour-mode pairs (seconds: S times a robust problem of pairs / K slots)."""
    T, Ts = config.horizon_steps, config.shared_steps
    branch = ProblemLayout(steps=T, neighbours=pairs, modes=1, discs=config.margins.ego_discs)
    shared = ProblemLayout(steps=Ts, neighbours=pairs, modes=1, discs=config.margins.ego_discs)
    layout = TreeLayout(branch, shared, branches)
    hinges = casadi_hinge_terms(config)
    numpy_safety = "safety" not in hinges
    rows = _tree_rows(config, layout, hinges)
    column, rollouts = ca.vertcat(*rows.column), ca.vertcat(*rows.rollouts)
    casadi_term_rows, casadi_branch_rows = _column_rows(layout, hinges)
    term_rows, branch_rows = _column_rows(layout, tuple(HINGE_TERMS))  # of the every-row column
    functions = assemble_problem(layout, rows.U, rows.P, rows.S, ca.vertcat(*rows.smooth), ca.vertcat(*rows.hinges),
                                 np.concatenate(rows.signs), np.concatenate(rows.steps), column, rollouts,
                                 casadi_term_rows, term_rows,
                                 safety_rows_of(config, rows.safety_blocks) if numpy_safety else None,
                                 partial(_tree_symbols, config, layout) if numpy_safety else None)
    casadi_branch_costs = ca.Function("casadi_branch_costs", [rows.U, rows.P], [
        term_cost_column(ca.Function("r_of_s", [rows.S, rows.U, rows.P], [column])(rollouts, rows.U, rows.P),
                         casadi_branch_rows), rollouts])
    return TreeFunctions(layout, functions, casadi_branch_costs, tuple(branch_rows))
