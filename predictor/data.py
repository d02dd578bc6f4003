"""Sample reader and batching: samples (predictor/sample.py) -> `SceneBatch` of tensors.

Per scene: positions centred on the focal agent's last observed position (in float64
before casting, so large world coordinates keep their precision), per-step
displacements, begin-of-sequence mask, per-agent rotation theta_i, targets in each
agent's local frame, and three edge lists (agent-agent per history step within the
local radius, lane -> agent within the local radius, global agent-agent). A batch
concatenates scenes and offsets the indices; nothing is ever an N x N x T mask.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch

from predictor.errors import ManifestError
from predictor.geometry import agent_headings, rotate, rotation_matrices
from predictor.manifest import MANIFEST, read_manifest
from scenarios import InteractionLevel
from predictor.sample import (
    FUTURE_STEPS, HISTORY_STEPS, LANE_ATTR_CARDINALITY, LANE_ATTRS, check_finite_at_valid, validate_sample,
)

#: Categorical lane attributes embedded by the agent-lane encoder, in this order.
LANE_CATEGORICAL = ("is_intersection", "turn_direction", "forbidden", "priority")
#: [m/s] speed limits are divided by this before embedding.
SPEED_LIMIT_SCALE = 30.0
#: Level names by label, in label order.
LEVEL_NAMES = tuple(level.label for level in InteractionLevel)


@dataclass
class SceneBatch:
    """One or more scenes. N agents, L lanes, B scenes, H history, F future steps (all scenes)."""

    positions: torch.Tensor  #: [N, H(+F), 2] scene-centred positions, 0 where invalid
    valid: torch.Tensor  #: [N, H(+F)] bool
    disp: torch.Tensor  #: [N, H, 2] p_t - p_{t-1}, 0 where either step invalid, disp[:, 0] = 0
    bos: torch.Tensor  #: [N, H] bool, first valid step of each agent
    theta: torch.Tensor  #: [N] local-frame heading theta_i
    last_step: torch.Tensor  #: [N, 2] (p_last - p_prev) / steps between them, last two valid history steps, scene frame
    rot: torch.Tensor  #: [N, 2, 2] R_i (`v @ rot` = R_i^T v)
    predictable: torch.Tensor  #: [N] bool: valid at the last history step and >= 2 valid history steps
    y: torch.Tensor | None  #: [N, F, 2] future minus last observed position, local frame (None: no future)
    y_valid: torch.Tensor | None  #: [N, F] bool, supervised steps
    scene: torch.Tensor  #: [N] scene index of each agent
    focal: torch.Tensor  #: [B] agent index of each scene's focal vehicle
    level: torch.Tensor  #: [B] interaction label
    origin: torch.Tensor  #: [B, 2] float64 world position of each scene's centre
    lane_start: torch.Tensor  #: [L, 2] scene-centred
    lane_vec: torch.Tensor  #: [L, 2]
    lane_cat: torch.Tensor  #: [L, 4] int64 (LANE_CATEGORICAL)
    lane_speed: torch.Tensor  #: [L, 1] speed limit / SPEED_LIMIT_SCALE
    aa_src: torch.Tensor  #: [E_aa] source node-step index n*H + t (agent-agent, eq. 3-4)
    aa_dst: torch.Tensor  #: [E_aa]
    al_lane: torch.Tensor  #: [E_al] lane index (agent-lane, eq. 5)
    al_agent: torch.Tensor  #: [E_al] agent index
    gi_src: torch.Tensor  #: [E_gi] agent index (global interactor, eq. 6)
    gi_dst: torch.Tensor  #: [E_gi]

    @property
    def num_agents(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_scenes(self) -> int:
        return int(self.focal.shape[0])

    def to(self, device: torch.device | str) -> "SceneBatch":
        moved = {}
        for f in fields(self):
            v = getattr(self, f.name)
            moved[f.name] = v.to(device) if isinstance(v, torch.Tensor) and f.name != "origin" else v
        return SceneBatch(**moved)


def _pairs_within(pos: torch.Tensor, ok: torch.Tensor, radius: float | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Directed pairs (src j, dst i), j != i, both `ok`, |p_j - p_i| <= radius. pos [n, 2], ok [n]."""
    idx = torch.nonzero(ok).squeeze(1)
    if idx.numel() < 2:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    p = pos[idx]
    keep = ~torch.eye(idx.numel(), dtype=torch.bool)
    if radius is not None:
        keep &= torch.cdist(p, p) <= radius
    dst, src = torch.nonzero(keep, as_tuple=True)
    return idx[src], idx[dst]


def _lane_tensors(sample: Mapping[str, Any], origin: np.ndarray) -> dict[str, torch.Tensor]:
    """The lane segments of one sample, L of them: lane_start [L, 2] (relative to origin [2]),
    lane_vec [L, 2], lane_cat [L, C] (LANE_CATEGORICAL codes, clipped to their cardinality),
    lane_speed [L, 1] (speed limit / SPEED_LIMIT_SCALE)."""
    lane_start = np.asarray(sample["lane_start"], dtype=np.float64).reshape(-1, 2) - origin
    lane_vec = np.asarray(sample["lane_vec"], dtype=np.float32).reshape(-1, 2)
    attr = np.asarray(sample["lane_attr"], dtype=np.float32).reshape(-1, len(LANE_ATTRS))
    cats = []
    for name in LANE_CATEGORICAL:
        col = np.rint(attr[:, LANE_ATTRS.index(name)]).astype(np.int64)
        cats.append(np.clip(col, 0, LANE_ATTR_CARDINALITY[name] - 1))
    speed = attr[:, LANE_ATTRS.index("speed_limit")] / SPEED_LIMIT_SCALE
    return {"lane_start": torch.from_numpy(lane_start.astype(np.float32)),
            "lane_vec": torch.from_numpy(lane_vec),
            "lane_cat": torch.from_numpy(np.stack(cats, 1) if cats else np.zeros((0, 4), np.int64)),
            "lane_speed": torch.from_numpy(speed.astype(np.float32)).unsqueeze(1)}


def scene_tensors(sample: Mapping[str, Any], local_radius: float, validate: bool = True) -> dict[str, torch.Tensor]:
    """One sample -> the per-scene tensors of a SceneBatch (indices local to the scene)."""
    if validate:
        validate_sample(sample)
    else:  # a NaN / inf at a valid step is an error naming the sample, never a silent 0
        check_finite_at_valid(sample, f"sample (scene {sample.get('scene', '?')}, seed {sample.get('seed', '?')}, "
                                      f"t0 {sample.get('t0', '?')})")
    pos64 = np.asarray(sample["agent_pos"], dtype=np.float64)
    valid_np = np.asarray(sample["agent_valid"], dtype=bool)
    n, total, _ = pos64.shape
    h = HISTORY_STEPS
    focal = int(sample["focal"])
    # The scene is centred on the focal agent's last observed position (any agent observed at
    # the last history step if the focal one is not; the origin only affects precision).
    observed_last = np.flatnonzero(valid_np[:, h - 1])
    centre = focal if valid_np[focal, h - 1] else (int(observed_last[0]) if observed_last.size else -1)
    origin = pos64[centre, h - 1].copy() if centre >= 0 else np.zeros(2)
    centred = np.where(valid_np[..., None], pos64 - origin, 0.0)
    pos = torch.from_numpy(centred.astype(np.float32))
    valid = torch.from_numpy(valid_np)
    heading = torch.from_numpy(np.nan_to_num(np.asarray(sample["agent_heading"], dtype=np.float32)))
    heading = torch.where(valid, heading, torch.zeros_like(heading))

    hist_pos, hist_valid = pos[:, :h], valid[:, :h]
    disp = torch.zeros_like(hist_pos)
    both = hist_valid[:, 1:] & hist_valid[:, :-1]
    disp[:, 1:] = torch.where(both.unsqueeze(-1), hist_pos[:, 1:] - hist_pos[:, :-1], torch.zeros(()))
    bos = hist_valid.clone()
    bos[:, 1:] = hist_valid[:, 1:] & ~hist_valid[:, :-1]
    theta = agent_headings(hist_pos, hist_valid, heading[:, :h])
    steps = torch.arange(h).expand(n, h)
    last = torch.where(hist_valid, steps, -1).amax(1)
    prev = torch.where(hist_valid & (steps < last.unsqueeze(1)), steps, -1).amax(1)
    rows = torch.arange(n)
    gap = (last - prev).clamp_min(1).unsqueeze(1).to(hist_pos.dtype)
    last_step = (hist_pos[rows, last.clamp_min(0)] - hist_pos[rows, prev.clamp_min(0)]) / gap
    last_step = torch.where((prev >= 0).unsqueeze(1), last_step, torch.zeros_like(last_step))
    rot = rotation_matrices(theta)
    predictable = hist_valid[:, h - 1] & (hist_valid.sum(1) >= 2)

    out: dict[str, torch.Tensor] = dict(
        positions=pos, valid=valid, disp=disp, bos=bos, theta=theta, last_step=last_step, rot=rot, predictable=predictable,
        origin=torch.from_numpy(origin), focal=torch.tensor(focal), level=torch.tensor(int(sample.get("level", -1))),
    )
    if total > h:
        fut = pos[:, h:h + FUTURE_STEPS] - pos[:, h - 1:h]
        out["y"] = rotate(fut, rot)
        out["y_valid"] = valid[:, h:h + FUTURE_STEPS] & predictable.unsqueeze(1)

    # Agent-agent edges at each history step t: both valid at t, within the local radius
    # (the distance test is done once here in preprocessing; attention only sees the edge list).
    pos_t = hist_pos.transpose(0, 1)  # [H, n, 2]
    ok_t = hist_valid.t()  # [H, n]
    near = (torch.cdist(pos_t, pos_t) <= local_radius) & ok_t.unsqueeze(1) & ok_t.unsqueeze(2)
    near &= ~torch.eye(n, dtype=torch.bool).unsqueeze(0)
    t_idx, dst, src = torch.nonzero(near, as_tuple=True)
    out["aa_src"], out["aa_dst"] = src * h + t_idx, dst * h + t_idx

    out.update(_lane_tensors(sample, origin))

    # Lane -> agent edges: agents valid at the last history step, lane start within the radius.
    last_ok = hist_valid[:, h - 1]
    if out["lane_start"].shape[0] and last_ok.any():
        d = torch.cdist(hist_pos[:, h - 1], out["lane_start"])  # [n, L]
        agent, lane = torch.nonzero((d <= local_radius) & last_ok.unsqueeze(1), as_tuple=True)
    else:
        agent = lane = torch.zeros(0, dtype=torch.long)
    out["al_lane"], out["al_agent"] = lane, agent
    # Global interactor: all pairs of agents valid at the last history step (no radius, HiVT).
    out["gi_src"], out["gi_dst"] = _pairs_within(hist_pos[:, h - 1], last_ok, None)
    return out


def collate(scenes: Sequence[Mapping[str, torch.Tensor]]) -> SceneBatch:
    """Concatenate per-scene tensors (from `scene_tensors`) into one SceneBatch."""
    if not scenes:
        raise ValueError("cannot collate an empty list of scenes")
    h = HISTORY_STEPS
    n_off = l_off = 0
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in (
        "aa_src", "aa_dst", "al_lane", "al_agent", "gi_src", "gi_dst", "scene", "focal")}
    has_future = all("y" in s for s in scenes)
    for b, s in enumerate(scenes):
        n, num_lanes = s["positions"].shape[0], s["lane_start"].shape[0]
        parts["aa_src"].append(s["aa_src"] + n_off * h)
        parts["aa_dst"].append(s["aa_dst"] + n_off * h)
        parts["al_lane"].append(s["al_lane"] + l_off)
        parts["al_agent"].append(s["al_agent"] + n_off)
        parts["gi_src"].append(s["gi_src"] + n_off)
        parts["gi_dst"].append(s["gi_dst"] + n_off)
        parts["scene"].append(torch.full((n,), b, dtype=torch.long))
        parts["focal"].append((s["focal"] + n_off).view(1))
        n_off += n
        l_off += num_lanes
    steps = {s["positions"].shape[1] for s in scenes}
    if len(steps) > 1:
        raise ValueError(f"cannot batch scenes with different step counts {sorted(steps)}")
    cat = lambda key: torch.cat([s[key] for s in scenes])  # noqa: E731
    return SceneBatch(
        positions=cat("positions"), valid=cat("valid"), disp=cat("disp"), bos=cat("bos"), theta=cat("theta"),
        last_step=cat("last_step"),
        rot=cat("rot"), predictable=cat("predictable"),
        y=cat("y") if has_future else None, y_valid=cat("y_valid") if has_future else None,
        scene=torch.cat(parts["scene"]), focal=torch.cat(parts["focal"]),
        level=torch.stack([s["level"] for s in scenes]), origin=torch.stack([s["origin"] for s in scenes]),
        lane_start=cat("lane_start"), lane_vec=cat("lane_vec"), lane_cat=cat("lane_cat"), lane_speed=cat("lane_speed"),
        aa_src=torch.cat(parts["aa_src"]), aa_dst=torch.cat(parts["aa_dst"]),
        al_lane=torch.cat(parts["al_lane"]), al_agent=torch.cat(parts["al_agent"]),
        gi_src=torch.cat(parts["gi_src"]), gi_dst=torch.cat(parts["gi_dst"]),
    )


class SampleDataset(torch.utils.data.Dataset):
    """A torch Dataset over in-memory samples; items are per-scene tensors for `collate`."""

    def __init__(self, samples: Sequence[Mapping[str, Any]], local_radius: float = 50.0) -> None:
        self.samples = samples
        self.local_radius = local_radius

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return scene_tensors(self.samples[i], self.local_radius, validate=False)


class SplitSamples(Sequence):
    """The samples of several shards as one read-only sequence; samples are sliced on access."""

    def __init__(self, shards: list) -> None:
        self.shards = shards
        self.offsets = np.cumsum([0] + [len(s) for s in shards])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, i: int) -> dict[str, Any]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        shard = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return self.shards[shard][i - int(self.offsets[shard])]


def load_split(data_dir: str | Path, split: str) -> SplitSamples:
    """All samples of one split of a dataset folder: manifest.json's "shards" entries of that
    split, read with predictor/shards.py, in manifest order."""
    from predictor.shards import read_shard

    entries = read_manifest(data_dir)["shards"]  # schema-checked: every entry has a "path" and a "split"
    splits = sorted({e["split"] for e in entries})
    if split not in splits:
        raise ManifestError(f"{Path(data_dir) / MANIFEST}: no shard of split {split!r}; it has "
                            f"{', '.join(splits) or 'no shards'}; choose one of those or re-generate the dataset")
    shards = []
    for i, entry in enumerate(entries):
        if entry["split"] != split:
            continue
        path = Path(data_dir) / entry["path"]
        if not path.is_file():
            raise ManifestError(f"{Path(data_dir) / MANIFEST}: shards[{i}].path {entry['path']!r} names no file "
                                f"({path} does not exist); restore the shard or re-generate the dataset")
        shards.append(read_shard(path))
    return SplitSamples(shards)


def spread_subset(samples: Sequence[Any], count: int) -> list[Any]:
    """`count` samples evenly spaced over the sequence (all scenes of a manifest-ordered split)."""
    if count <= 0 or count >= len(samples):
        return list(samples)
    return [samples[int(i)] for i in np.linspace(0, len(samples) - 1, count).round().astype(int)]


def focal_complete(samples: Iterable[Mapping[str, Any]]) -> list[int]:
    """Indices of samples whose focal agent has all FUTURE_STEPS future steps (metric set)."""
    keep = []
    for i, s in enumerate(samples):
        v = np.asarray(s["agent_valid"])[int(s["focal"])]
        if v.shape[0] >= HISTORY_STEPS + FUTURE_STEPS and v[HISTORY_STEPS:].all() and v[HISTORY_STEPS - 1]:
            keep.append(i)
    return keep
