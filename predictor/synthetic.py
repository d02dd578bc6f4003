"""Synthetic scenes in the sample format (predictor/sample.py), for tests and benchmarks only:
a straight multi-lane road with agents at random speeds, some changing lane, no simulator."""
from __future__ import annotations

import numpy as np

from predictor.sample import LANE_ATTR_DIM, STEP_S, TOTAL_STEPS

#: Road layout of the synthetic scenes.
LANE_WIDTH = 4.0  # [m]
SEGMENT_LENGTH = 2.0  # [m] lane centre-line segment length
AGENT_SPACING = 15.0  # [m] mean gap between agents along one lane (density independent of N)
ROAD_MARGIN = 60.0  # [m] lane beyond the first / last agent
SPEED_LIMIT = 30.0  # [m/s]
LANE_CHANGE_S = 2.0  # [s] duration of a synthetic lane change


def synthetic_scene(num_agents: int, seed: int = 0, num_lanes: int = 4, steps: int = TOTAL_STEPS,
                    heading: float = 0.0, offset: tuple[float, float] = (0.0, 0.0),
                    dtype: type = np.float32) -> dict[str, np.ndarray]:
    """One sample with `num_agents` agents (agent 0 focal) on a road rotated by `heading` and shifted.

    `dtype` float64 keeps positions exact enough that a rotated copy differs only by the
    rotation (for invariance tests; datasets store float32)."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * STEP_S
    lane = rng.integers(0, num_lanes, num_agents)
    span = num_agents * AGENT_SPACING / num_lanes
    x0 = rng.uniform(-span / 2, span / 2, num_agents)
    x0[0] = 0.0
    speed = rng.uniform(15.0, 30.0, num_agents)
    accel = rng.uniform(-1.5, 1.5, num_agents)
    x = x0[:, None] + speed[:, None] * t + 0.5 * accel[:, None] * t ** 2
    y = np.repeat((lane * LANE_WIDTH)[:, None], steps, 1).astype(np.float64)
    changes = rng.random(num_agents) < 0.3
    start = rng.uniform(0.5, 3.5, num_agents)
    direction = np.where(lane == 0, 1, np.where(lane == num_lanes - 1, -1, rng.choice([-1, 1], num_agents)))
    progress = np.clip((t[None, :] - start[:, None]) / LANE_CHANGE_S, 0, 1)
    smooth = 0.5 - 0.5 * np.cos(np.pi * progress)
    y += np.where(changes[:, None], direction[:, None] * LANE_WIDTH * smooth, 0.0)
    pos = np.stack((x, y), -1)
    vel = np.gradient(pos, STEP_S, axis=1)
    head = np.arctan2(vel[..., 1], vel[..., 0])
    valid = np.ones((num_agents, steps), bool)
    late = rng.random(num_agents) < 0.2
    late[0] = False
    valid[late, : rng.integers(1, 15)] = False
    # lanes: centre lines of every lane, SEGMENT_LENGTH segments
    xs = np.arange(-span / 2 - ROAD_MARGIN, span / 2 + ROAD_MARGIN + 100.0, SEGMENT_LENGTH)
    starts = np.concatenate([np.stack((xs, np.full_like(xs, k * LANE_WIDTH)), -1) for k in range(num_lanes)])
    vecs = np.tile([SEGMENT_LENGTH, 0.0], (starts.shape[0], 1))
    attr = np.zeros((starts.shape[0], LANE_ATTR_DIM), np.float32)
    attr[:, 3] = SPEED_LIMIT
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    pos = pos @ rot.T + np.asarray(offset)
    starts = starts @ rot.T + np.asarray(offset)
    vecs = vecs @ rot.T
    pos = np.where(valid[..., None], pos, 0.0)
    return dict(
        agent_pos=pos.astype(dtype), agent_heading=np.where(valid, head + heading, 0.0).astype(dtype),
        agent_valid=valid, agent_size=np.tile([5.0, 2.0], (num_agents, 1)).astype(np.float32),
        agent_type=np.zeros(num_agents, np.int64), agent_id=np.arange(num_agents, dtype=np.int64),
        focal=np.int64(0), ego=np.int64(-1), lane_start=starts.astype(dtype), lane_vec=vecs.astype(dtype),
        lane_attr=attr, level=np.int64(seed % 3), scene="synthetic", seed=np.int64(seed), t0=np.int64(0),
    )


def write_synthetic_dataset(folder, samples_per_split: dict[str, int], agents: tuple[int, int] = (4, 12),
                            seed: int = 0, per_shard: int = 16) -> dict:
    """A dataset folder of synthetic samples in the real on-disk format (manifest.json + shards)."""
    import json
    from pathlib import Path

    from atomic_io import write_text_atomic
    from predictor.manifest import MANIFEST
    from predictor.shards import FORMAT_VERSION, write_shard

    folder = Path(folder)
    (folder / "shards").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    entries = []
    k = 0
    for split, count in samples_per_split.items():
        for start in range(0, count, per_shard):
            samples = []
            for _ in range(min(per_shard, count - start)):
                n = int(rng.integers(agents[0], agents[1] + 1))
                samples.append(synthetic_scene(n, seed=seed * 100_000 + k, heading=float(rng.uniform(-np.pi, np.pi)),
                                               offset=tuple(rng.uniform(-500, 500, 2))))
                k += 1
            name = f"shards/synthetic-{split}-{start}.npz"
            write_shard(folder / name, samples, {"split": split})
            entries.append({"path": name, "scene": "synthetic", "split": split, "samples": len(samples)})
    manifest = {"format_version": FORMAT_VERSION, "shards": entries}
    write_text_atomic(folder / MANIFEST, json.dumps(manifest, indent=2))
    return manifest
