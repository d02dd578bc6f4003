"""The crop sampler: one training sample per scored agent, cut out of its scene window.

A dataset sample is a scene window around the ego (every vehicle near it, each labelled). The
crop sampler trains on what a sample used to be: the agents whose last observed history position
lies within `CropConfig.radius_m` of one focal agent (its position at the last history step), and
the lane segments whose midpoint lies within `lane_radius_m` of any of them, the focal agent
labelled, every agent supervised. Crops of one window overlap, so an epoch sees each window's
agents several times; the window sampler (the default) sees each window once.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from predictor.sample import AGENT_KEYS, LANE_KEYS, agent_levels, last_history_positions
from predictor.scored_agents import scored_agents

#: [m] radius of a crop around its focal agent, and of its lane segments around the crop's agents:
#: the closed loop's crop around the ego.
CROP_RADIUS_M = 50.0
LANE_RADIUS_M = 50.0


@dataclass(frozen=True)
class CropConfig:
    radius_m: float = CROP_RADIUS_M
    lane_radius_m: float = LANE_RADIUS_M


def crop_around(sample: Mapping[str, Any], row: int, config: CropConfig = CropConfig()) -> dict[str, Any]:
    """The crop of `sample` around its agent `row` (observed at the last history step): a sample
    (predictor/sample.py) whose focal agent is that agent, its `level` that agent's label (a crop
    carries no `agent_level`: it scores its focal agent only)."""
    pos, has = last_history_positions(sample)
    centre = pos[row]
    inside = has & (((pos - centre) ** 2).sum(1) <= config.radius_m ** 2)
    inside[row] = True
    ids = np.flatnonzero(inside)
    start = np.asarray(sample["lane_start"], np.float64).reshape(-1, 2)
    mid = start + 0.5 * np.asarray(sample["lane_vec"], np.float64).reshape(-1, 2)
    if mid.shape[0]:
        d2 = ((mid[:, None, :] - pos[ids][None, :, :]) ** 2).sum(-1)  # [L, n]
        lanes = np.flatnonzero((d2 <= config.lane_radius_m ** 2).any(1))
    else:
        lanes = np.zeros(0, np.int64)
    out: dict[str, Any] = {key: np.asarray(sample[key])[ids] for key in AGENT_KEYS if key in sample}
    out.update({key: np.asarray(sample[key])[lanes] for key in LANE_KEYS})
    ego = int(sample.get("ego", -1))
    out["focal"] = np.int64(np.searchsorted(ids, row))
    out["ego"] = np.int64(np.searchsorted(ids, ego) if ego >= 0 and inside[ego] else -1)
    out["level"] = np.int64(agent_levels(sample)[row])
    for key in ("scene", "seed", "t0"):
        if key in sample:
            out[key] = sample[key]
    return out


class CropSamples(Sequence):
    """The crops of every scored agent of `windows` (a split), in order, cut on access."""

    def __init__(self, windows: Sequence[Mapping[str, Any]], config: CropConfig = CropConfig()) -> None:
        self.windows, self.config = windows, config
        self.refs = scored_agents(windows).refs  # [C, 2] (window, agent row)

    def __len__(self) -> int:
        return int(self.refs.shape[0])

    def __getitem__(self, i: int) -> dict[str, Any]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        window, row = self.refs[i]
        return crop_around(self.windows[int(window)], int(row), self.config)
