"""The safety hinge rows evaluated in numpy beside the CasADi Functions, the rows' formula unchanged.

A safety row (residuals.py, `_safety_clearances`) is one ego disc against one neighbour mode's
capsule at one step: z = w_s sqrt(p) (c* - sqrt(|e|^2 + eps^2)), e the disc centre's offset from
the nearest point of the capsule's axis, residual max(0, z). Every row depends on one step's
state and on parameters only, and a problem holds thousands of them (a 36-pair robust problem:
3,240 rows, 86 % of its Gauss-Newton Function's CasADi instructions). CasADi's virtual machine
evaluates each row and its gradient as a few dozen scalar instructions; numpy evaluates them all
as a few dozen array operations, and the parameters (positions, directions, weights, margins) are
gathered once per parameter vector (`bind`), not once per evaluation. The gradient is closed
form: with the axis point held (clipped or the foot of the perpendicular), dz/d(disc centre) =
-w e / |e|_eps, and the disc centre moves with (x, y) and, through its offset o along the
heading, with psi.

`SafetyRows` lists the rows of a problem (one or more safety blocks: a robust problem's one, a
tree's one per branch and the shared segment's) as flat index arrays into the parameter vector P
and the state steps; `BoundSafetyRows` holds them gathered for one P, rows of weight 0 (empty
pairs, modes of p = 0) dropped: such a row is 0 with a zero gradient wherever the plan goes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import STATE_DIM


@dataclass(frozen=True)
class SafetyBlock:
    """One safety block of a problem: a ProblemLayout's "safety" rows (neighbour, mode, step, disc
    order) read from the parameter sub-vector starting at `param_offset`, its step t on the
    problem's state step `state_offset + t`; `group` names it in per-group sums (a tree's branch)."""

    layout: object  #: residuals.ProblemLayout
    param_offset: int = 0
    state_offset: int = 0
    group: int = 0


@dataclass(frozen=True)
class SafetyRows:
    """The safety rows of a problem, in its blocks' order, as index arrays (each [R])."""

    weight_safety: np.ndarray  #: index in P of the row's w_s
    sqrt_weight: np.ndarray  #: of sqrt(p_jk)
    half_segment: np.ndarray  #: of the capsule's half length h_j
    target: np.ndarray  #: of the clearance target c*_j
    disc_offset: np.ndarray  #: of the ego disc's offset o_i
    pos_x: np.ndarray  #: of the mode's centre at the row's step (y at +1)
    dir_x: np.ndarray  #: of its unit direction (sin at +1)
    step: np.ndarray  #: the problem's state step of the row
    group: np.ndarray  #: the row's block group
    smoothing2: float  #: eps^2 (SafetyMargins.smoothing squared)

    @classmethod
    def of(cls, blocks: list[SafetyBlock], smoothing: float, weight_index: int) -> "SafetyRows":
        """The rows of `blocks`; `weight_index` is the "safety" entry's index in a layout's "weights"."""
        parts: dict[str, list[np.ndarray]] = {name: [] for name in (
            "weight_safety", "sqrt_weight", "half_segment", "target", "disc_offset", "pos_x", "dir_x", "step", "group")}
        for block in blocks:
            lay, off = block.layout, block.param_offset
            M, K, T, D = lay.neighbours, lay.modes, lay.steps, lay.discs
            j, k, t, d = (a.reshape(-1) for a in np.meshgrid(np.arange(M), np.arange(K), np.arange(T), np.arange(D),
                                                            indexing="ij"))
            start = {name: off + lay.slices[name][0].start for name in (
                "weights", "nbr_sqrt_weight", "nbr_margin", "ego_disc_offset", "nbr_pos", "nbr_dir")}
            parts["weight_safety"].append(np.full(len(j), start["weights"] + weight_index))
            parts["sqrt_weight"].append(start["nbr_sqrt_weight"] + j * K + k)
            parts["half_segment"].append(start["nbr_margin"] + 2 * j)
            parts["target"].append(start["nbr_margin"] + 2 * j + 1)
            parts["disc_offset"].append(start["ego_disc_offset"] + d)
            point = ((j * K + k) * T + t) * 2
            parts["pos_x"].append(start["nbr_pos"] + point)
            parts["dir_x"].append(start["nbr_dir"] + point)
            parts["step"].append(block.state_offset + t)
            parts["group"].append(np.full(len(j), block.group))
        return cls(**{name: np.concatenate(v).astype(np.int64) if v else np.zeros(0, np.int64)
                      for name, v in parts.items()}, smoothing2=float(smoothing) ** 2)

    def __len__(self) -> int:
        return len(self.step)

    def bind(self, params: np.ndarray) -> "BoundSafetyRows":
        """The rows' parameters gathered from P [size], the rows of weight 0 left out."""
        p = np.asarray(params, dtype=float)
        weight = p[self.weight_safety] * p[self.sqrt_weight]  # as the CasADi row: w_s * sqrt(p_jk)
        keep = np.flatnonzero(weight != 0.0)
        return BoundSafetyRows(
            weight=weight[keep], half_segment=p[self.half_segment[keep]], target=p[self.target[keep]],
            disc_offset=p[self.disc_offset[keep]], pos_x=p[self.pos_x[keep]], pos_y=p[self.pos_x[keep] + 1],
            dir_c=p[self.dir_x[keep]], dir_s=p[self.dir_x[keep] + 1], step=self.step[keep], group=self.group[keep],
            smoothing2=self.smoothing2)


class LastBinding:
    """`SafetyRows.bind` of the parameter vector last given, gathered again only when the vector
    changes: a solve, and the branch costs of a tree's re-weighting rounds, ask for the rows of
    one vector many times."""

    def __init__(self, rows: SafetyRows) -> None:
        self._rows = rows
        self._params: np.ndarray | None = None
        self.bound: BoundSafetyRows | None = None

    def __call__(self, params: np.ndarray) -> "BoundSafetyRows":
        if self._params is None or not np.array_equal(self._params, params):
            self.bound, self._params = self._rows.bind(params), np.array(params, dtype=float)
        return self.bound


@dataclass(frozen=True)
class BoundSafetyRows:
    """The safety rows of weight > 0 of one parameter vector, their parameters gathered (each [R'])."""

    weight: np.ndarray
    half_segment: np.ndarray
    target: np.ndarray
    disc_offset: np.ndarray
    pos_x: np.ndarray
    pos_y: np.ndarray
    dir_c: np.ndarray
    dir_s: np.ndarray
    step: np.ndarray  #: the problem's state step of each row
    group: np.ndarray
    smoothing2: float

    def __len__(self) -> int:
        return len(self.step)

    def arguments(self, states: np.ndarray, with_gradient: bool = True
                  ) -> tuple[np.ndarray, np.ndarray | None]:
        """(z [R'], dz/dS_t [4, R'] or None) at the states [4N] (step-major, (x, y, psi, v) each)."""
        s = states.reshape(-1, STATE_DIM)
        psi = s[:, 2]
        cos_psi, sin_psi = np.cos(psi)[self.step], np.sin(psi)[self.step]
        o = self.disc_offset
        ddx = s[self.step, 0] + o * cos_psi - self.pos_x
        ddy = s[self.step, 1] + o * sin_psi - self.pos_y
        c, sn, h = self.dir_c, self.dir_s, self.half_segment
        along = np.minimum(np.maximum(c * ddx + sn * ddy, -h), h)
        ex, ey = ddx - along * c, ddy - along * sn
        distance = np.sqrt(ex * ex + ey * ey + self.smoothing2)
        z = self.weight * (self.target - distance)
        if not with_gradient:
            return z, None
        scale = -self.weight / distance
        gx, gy = scale * ex, scale * ey
        gz = np.zeros((STATE_DIM, len(z)))
        gz[0], gz[1] = gx, gy
        gz[2] = o * (gy * cos_psi - gx * sin_psi)
        return z, gz

    def cost(self, states: np.ndarray) -> float:
        """1/2 sum max(0, z)^2 at the states [4N]."""
        z, _ = self.arguments(states, with_gradient=False)
        active = np.maximum(z, 0.0)
        return 0.5 * float(active @ active)

    def group_costs(self, states: np.ndarray, groups: int) -> np.ndarray:
        """[groups] 1/2 sum max(0, z)^2 of each group's rows at the states [4N]."""
        z, _ = self.arguments(states, with_gradient=False)
        active = np.maximum(z, 0.0)
        return 0.5 * np.bincount(self.group, weights=active * active, minlength=groups)
