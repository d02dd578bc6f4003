"""The agents a metric counts: every scored agent (predictor.sample.scored_rows) of every sample, once.

A dataset sample is a scene window whose agents each carry their own interaction label, so
open-loop metrics, the temperature fit and training's validation all read the same list:
`ScoredAgents`, the (sample, agent row) pair of each scored agent in the samples' order, rows
ascending within a sample. Predictions are computed one sample at a time (every agent of a
window in one forward pass) and gathered at the scored rows.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from predictor.sample import agent_levels, scored_rows


@dataclass(frozen=True)
class ScoredAgents:
    """`refs` [A, 2] int64: (index into `samples`, agent row) of each scored agent."""

    samples: Sequence[Mapping[str, Any]]
    refs: np.ndarray

    def __len__(self) -> int:
        return int(self.refs.shape[0])

    def subset(self, index: np.ndarray | slice | Sequence[int]) -> "ScoredAgents":
        """The agents at `index` (their order kept); the samples are shared."""
        return ScoredAgents(self.samples, self.refs[index].reshape(-1, 2))

    def by_sample(self) -> Iterator[tuple[int, np.ndarray]]:
        """(sample index, its scored rows [a]) in order, one entry per sample that has any."""
        if not len(self):
            return
        starts = np.flatnonzero(np.r_[True, self.refs[1:, 0] != self.refs[:-1, 0]])
        for begin, end in zip(starts, np.r_[starts[1:], len(self)]):
            yield int(self.refs[begin, 0]), self.refs[begin:end, 1]

    def levels(self) -> np.ndarray:
        """[A] int64 interaction label of each agent."""
        out = np.empty(len(self), np.int64)
        at = 0
        for i, rows in self.by_sample():
            out[at:at + rows.size] = agent_levels(self.samples[i])[rows]
            at += rows.size
        return out

    def scenes(self) -> np.ndarray:
        """[A] scenario name of each agent's sample."""
        names = [str(self.samples[i].get("scene", "")) for i, rows in self.by_sample() for _ in rows]
        return np.array(names, dtype=np.str_) if names else np.zeros(0, "<U1")


def scored_agents(samples: Sequence[Mapping[str, Any]]) -> ScoredAgents:
    """Every scored agent of `samples` (a split, a list of samples), in order."""
    refs = [np.stack([np.full(rows.size, i, np.int64), rows], 1)
            for i, s in enumerate(samples) if (rows := scored_rows(s)).size]
    return ScoredAgents(samples, np.concatenate(refs) if refs else np.zeros((0, 2), np.int64))


def spread_agents(agents: ScoredAgents, count: int) -> ScoredAgents:
    """About `count` agents: every scored agent of windows evenly spaced over the list (all scenes
    of a manifest-ordered split), as many windows as hold `count` agents at the mean agents per
    window; all if count <= 0 or count >= len. Whole windows, because a window runs whole: ten
    agents of one window cost one forward pass, ten agents of ten windows cost ten."""
    if count <= 0 or count >= len(agents):
        return agents
    windows = np.unique(agents.refs[:, 0])
    wanted = min(windows.size, max(1, int(np.ceil(count * windows.size / len(agents)))))
    chosen = windows[np.unique(np.linspace(0, windows.size - 1, wanted).round().astype(np.int64))]
    return agents.subset(np.isin(agents.refs[:, 0], chosen))
