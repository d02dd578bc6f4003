"""The scenarios of the contingency mode, and their weights.

A scenario assigns one predicted mode group to each branched neighbour (contingency_planner.py
says which are branched: those whose probable modes demand different things of the ego). First
each neighbour's modes whose endpoints lie within the merge distance of a more probable one are
one mode group, represented by its most probable mode and weighing the group's summed
probability (`mode_groups`): two modes that end under half a car length apart are one future to
the planner. With the neighbours' modes independent, a scenario's probability is the product of
the assigned groups' probabilities. The `count` most probable joint assignments are kept; every
other one is merged into the kept one nearest to it (the sum over the branched neighbours of the
distance between the endpoints of the two assigned modes), adding its probability, so the kept
scenarios' probabilities sum to 1 and a merged assignment is represented by the kept one whose future looks most like it.
`covered` records the probability the kept assignments held themselves. The kept scenario's branch
also takes the merged assignments' modes of p >= the floor (`merged_modes`): a future merged into
a branch is one that branch must clear, or no branch plans for it, and a probable mode that no
branch plans against is one the guarantee cannot find cleared (contingency_planner.py).

The branch weights: the scenario probabilities (expected cost), or CVaR_alpha's by
Rockafellar and Uryasev: CVaR_alpha(J) = min_eta eta + E[max(0, J - eta)] / alpha, whose
minimiser eta is the value at risk; at it the scenarios above it weigh p_s / alpha, the one at
it the rest of the alpha tail, those below nothing. Re-solving with these weights until they
settle is the iteratively re-weighted least-squares form.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

#: Branches below the value at risk keep this fraction of their probability as weight, so that
#: their controls stay determined (a branch of weight 0 has no cost, and any controls).
CVAR_FLOOR_FRACTION = 1e-3


@dataclass(frozen=True)
class ScenarioSet:
    """S kept scenarios over C branched neighbours."""

    neighbours: np.ndarray  #: [C] sanitised neighbour indices
    #: [S, C] the mode group (its representative mode) of each branched neighbour in each scenario,
    #: the most probable assignment first
    assignments: np.ndarray
    probability: np.ndarray  #: [S] the kept assignment's probability plus those merged into it; sums to 1
    covered: float  #: the probability of the kept assignments alone, before merging
    #: [C, K] each mode's group: the representative mode it is merged into (itself for a
    #: representative), -1 for a mode of p = 0; None: every mode its own group
    groups: np.ndarray | None = None
    #: [S, C, K] the modes of p >= the floor of the assignments merged into each scenario, which its
    #: branch clears beside its own assignment's group; None: none
    merged_modes: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.probability)

    def mode_of(self, scenario: int, neighbour: int) -> int | None:
        """The mode scenario `scenario` assigns to sanitised neighbour `neighbour`, None where it is not branched."""
        where = np.flatnonzero(self.neighbours == neighbour)
        return int(self.assignments[scenario, where[0]]) if len(where) else None

    def modes_of(self, scenario: int, neighbour: int) -> np.ndarray | None:
        """[k] ascending, every mode scenario `scenario`'s branch plans against of sanitised neighbour
        `neighbour`: its assigned group (the representative and the modes grouped with it) and the
        merged assignments' modes (`merged_modes`); None where the neighbour is not branched."""
        where = np.flatnonzero(self.neighbours == neighbour)
        if not len(where):
            return None
        c, mode = where[0], int(self.assignments[scenario, where[0]])
        own = np.array([mode]) if self.groups is None else np.flatnonzero(self.groups[c] == mode)
        if self.merged_modes is None:
            return own
        return np.union1d(own, np.flatnonzero(self.merged_modes[scenario, c]))

    def padded(self, count: int) -> "ScenarioSet":
        """The set with `count` scenarios: the most probable one repeated, its probability split among
        its copies (the same optimum: identical branches of split weight), for a problem of `count` branches."""
        extra = count - self.count
        if extra <= 0:
            return self
        probability = self.probability.copy()
        top = 0  # the most probable assignment
        probability[top] /= extra + 1
        merged = None if self.merged_modes is None else np.concatenate(
            [self.merged_modes] + [self.merged_modes[top:top + 1]] * extra)
        return ScenarioSet(self.neighbours, np.vstack([self.assignments] + [self.assignments[top:top + 1]] * extra),
                           np.concatenate([probability, np.full(extra, probability[top])]), self.covered, self.groups,
                           merged)


def mode_groups(probs: np.ndarray, endpoints: np.ndarray, merge_distance: float) -> np.ndarray:
    """[K] each mode's group of one neighbour's modes, probs [K], endpoints [K, 2]: the most probable
    mode not yet grouped represents every ungrouped mode whose endpoint lies closer than
    merge_distance [m] to its own, and so on down; -1 for a mode of p = 0."""
    group = np.full(len(probs), -1)
    for k in np.argsort(-probs, kind="stable"):
        if probs[k] <= 0 or group[k] >= 0:
            continue
        near = (np.linalg.norm(endpoints - endpoints[k], axis=1) < merge_distance) & (group < 0) & (probs > 0)
        group[near] = k
        group[k] = k
    return group


def scenario_set(neighbours: np.ndarray, probs: np.ndarray, endpoints: np.ndarray, count: int,
                 merge_distance: float = 0.0, floor: float | None = 0.0) -> ScenarioSet:
    """The `count` most probable joint assignments of the neighbours' mode groups, the others merged.

    neighbours [C] their indices; probs [C, K] each neighbour's mode probabilities (summing to 1,
    0 for no mode); endpoints [C, K, 2] each mode's last predicted position; merge_distance [m]
    (mode_groups; 0: every mode its own group); floor: a merged assignment's modes of p >= floor
    (and > 0) join the kept scenario's `merged_modes` (None: no merged_modes).
    """
    C = len(neighbours)
    if C == 0:
        return ScenarioSet(np.zeros(0, int), np.zeros((1, 0), int), np.ones(1), 1.0)
    mode_probs = np.asarray(probs, dtype=float)  # [C, K] each mode's own probability
    groups = np.stack([mode_groups(probs[c], endpoints[c], merge_distance) for c in range(C)])  # [C, K]
    # each group's probability, on its representative mode
    probs = np.stack([np.bincount(groups[c][groups[c] >= 0], weights=probs[c][groups[c] >= 0],
                                  minlength=probs.shape[1]) for c in range(C)])
    modes = [np.flatnonzero(probs[c] > 0) for c in range(C)]
    joint = np.array(list(itertools.product(*modes)), dtype=int)  # [N, C]
    p = np.prod(probs[np.arange(C)[None, :], joint], axis=1)  # [N]
    order = np.argsort(-p, kind="stable")
    kept = order[:count]
    # distance[n, s]: summed endpoint distance of assignment n to kept scenario s
    distance = np.zeros((len(joint), len(kept)))
    for c in range(C):
        gaps = np.linalg.norm(endpoints[c][:, None] - endpoints[c][None, :], axis=2)  # [K, K]
        distance += gaps[joint[:, c][:, None], joint[kept, c][None, :]]
    nearest = np.argmin(distance, axis=1)
    nearest[kept] = np.arange(len(kept))
    merged = np.bincount(nearest, weights=p, minlength=len(kept))
    total = float(p.sum())
    merged_modes = None
    if floor is not None:
        # [S, C, K] each kept scenario's merged assignments' modes (every mode of the assigned group) of p >= floor
        merged_modes = np.zeros((len(kept), C, probs.shape[1]), bool)
        probable = (mode_probs >= floor) & (mode_probs > 0)  # [C, K]
        rest = np.setdiff1d(np.arange(len(joint)), kept)  # the merged assignments
        for c in range(C):
            hit = (groups[c][None, :] == joint[rest, c][:, None]) & probable[c]  # [merged, K]
            np.logical_or.at(merged_modes[:, c], nearest[rest], hit)
    return ScenarioSet(np.asarray(neighbours, int), joint[kept], merged / total, float(p[kept].sum() / total),
                       groups, merged_modes)


def risk_weights(costs: np.ndarray, probability: np.ndarray, alpha: float) -> np.ndarray:
    """[S] branch weights of CVaR_alpha at the branch costs `costs` [S] (Rockafellar-Uryasev):
    p_s / alpha above the value at risk, the rest of the alpha tail at it, CVAR_FLOOR_FRACTION p_s
    below; alpha = 1 is the expectation (the probabilities themselves)."""
    probability = np.asarray(probability, dtype=float)
    if alpha >= 1.0:
        return probability.copy()
    weights = np.zeros_like(probability)
    remaining = alpha
    for s in np.argsort(-np.asarray(costs, dtype=float), kind="stable"):  # worst first
        take = min(probability[s], remaining)
        weights[s] = take / alpha
        remaining -= take
        if remaining <= 0:
            break
    return np.maximum(weights, CVAR_FLOOR_FRACTION * probability)
