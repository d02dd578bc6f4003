"""Dataset generation (`pioformer generate`, sim/cli/generate.py): highway-env episodes -> shards of scene samples.

Each episode (scenario, episode seed) runs with every vehicle, the ego included, on
highway-env's own models (the ego an `IDMVehicle` along the scenario's route). Speeds never go
below 0 (`SpeedClamp`, sim/scene/env.py). Crashed background vehicles are towed away right
after their crash (`SceneEnv.remove_crashed`, setting `tow_crashed`), so the rest of a busy
scene stays usable. The episode is cut into 5 s windows (20 history + 30 future steps) every
`stride` steps. In each window the focal candidates are the vehicles observed, on the road and
never crashed at all 50 steps; `focal_per_window` of them (a seeded subsample, 0 = all) become
samples (sim/data/extract.py), labelled by sim/data/labels.py; a sample is dropped when any of
its agents is crashed at any step of its window. (Without `tow_crashed`, the windows that
overlap or follow the first crash of any vehicle are dropped.) Each shard's metadata
counts the speed clamps, the towed vehicles and the agents per sample by level.

One shard per episode (`shards/<scenario>-<seed>.npz`, predictor/shards.py), the split of an
episode is a hash of its seed (train / val / test), `manifest.json` holds the format version,
scenario settings, seeds, counts per scene / split / level, speed clamps, agents-per-sample
histograms per scene and level, and the generation settings.
Results do not depend on the number of workers; re-running skips episodes whose shard exists,
is valid and was made with the same settings; the manifest is rebuilt from the shards.
One generation writes into a folder at a time: it holds `generate.lock` there while it runs.

The traffic mode (`--traffic`, sim/scene/traffic_mode.py) is a generation setting: the manifest's
"traffic" names it (a manifest without it holds default traffic), and a generation into a folder
whose manifest names another mode is refused (`check_dataset_traffic`).

`pioformer generate` with no scenario / episode arguments builds the default dataset
(`DEFAULT_DATASET`) into `data/default`.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
import zlib
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from atomic_io import DiskFullError, disk_full_cause, write_text_atomic
from atomic_io.dir_lock import hold_directory
from predictor.manifest import MANIFEST, read_manifest
from sim.errors import ArgumentError
from predictor.sample import TOTAL_STEPS
from predictor.shards import FORMAT_VERSION, ShardError, read_meta, read_shard, write_shard
from scenarios import SCENARIOS, InteractionLevel, Scenario, get_scenario
from sim.scene.process import fix_threads
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, check_traffic_mode

SPLITS = ("train", "val", "test")
SHARD_DIR = "shards"
#: The lock file a generation holds its output folder with, relative to that folder.
DATASET_LOCK_FILE = "generate.lock"
#: Bumped when the simulation or the labels change what a shard holds, so old shards are
#: regenerated on resume (2: no reversing, towed crashes, the labels that need 6 neighbours for strong).
DATA_REVISION = 2


@dataclass(frozen=True)
class SplitConfig:
    """Deterministic split of episode seeds: percent of a seed hash (sha256) below the cut-offs."""

    train_percent: int = 80
    val_percent: int = 10  # the rest is test

    def split_of(self, seed: int) -> str:
        h = int(hashlib.sha256(f"pioformer-split:{int(seed)}".encode()).hexdigest()[:8], 16) % 100
        if h < self.train_percent:
            return "train"
        if h < self.train_percent + self.val_percent:
            return "val"
        return "test"


@dataclass(frozen=True)
class GenerationSettings:
    """Everything that determines a shard's contents besides the scenario and the seed."""

    stride: int = 10  #: steps between window starts (10 = 1 s)
    focal_per_window: int = 0  #: focal vehicles per window (seeded subsample); 0 = all candidates
    crop_radius_m: float = 50.0
    lane_radius_m: float = 50.0
    segment_length_m: float = 2.0
    #: Crashed background vehicles leave the road right after their crash.
    tow_crashed: bool = True
    format_version: int = FORMAT_VERSION
    revision: int = DATA_REVISION
    #: Background traffic (sim/scene/traffic_mode.py); left out of the shards' settings when default,
    #: so shards made before the mode existed stay valid.
    traffic: str = DEFAULT_TRAFFIC

    def validate(self) -> None:
        check_traffic_mode(self.traffic)
        if self.stride < 1:
            raise ArgumentError(f"--stride must be >= 1 step, got {self.stride}")
        if self.focal_per_window < 0:
            raise ArgumentError(f"--focal-per-window must be >= 0 (0 = all), got {self.focal_per_window}")


@dataclass(frozen=True)
class DefaultDataset:
    """The default dataset every later figure refers to (`pioformer generate` without arguments).

    Every scene, the dense ones weighted most: the dense scenes carry the samples
    with many agents and the strong interactions, the sparse ones keep slight samples and the
    original scenes in the data. Focal vehicles: all candidates, except the sparse highways and
    merge (many alike windows) and the dense merge (8 per window: it has many candidates).
    `cost` [CPU-s per episode, measured] orders the work, most expensive first.
    """

    out: str = "data/default"
    seed: int = 0
    stride: int = 10
    episodes: Mapping[str, int] = field(default_factory=lambda: {
        "highway": 100, "highway-dense": 80, "merge": 100, "roundabout": 150, "intersection": 150,
        "intersection-dense": 200, "roundabout-dense": 200, "merge-dense": 150, "highway-cutin": 250,
    })
    focal_per_window: Mapping[str, int] = field(default_factory=lambda: {
        "highway": 4, "highway-dense": 4, "merge": 4, "roundabout": 0, "intersection": 0,
        "intersection-dense": 0, "roundabout-dense": 0, "merge-dense": 8, "highway-cutin": 0,
    })
    cost: Mapping[str, float] = field(default_factory=lambda: {
        "highway": 1.15, "highway-dense": 2.71, "merge": 0.95, "roundabout": 1.07, "intersection": 1.0,
        "intersection-dense": 1.95, "roundabout-dense": 2.12, "merge-dense": 2.71, "highway-cutin": 3.7,
    })


DEFAULT_DATASET = DefaultDataset()
DEFAULT_SPLITS = SplitConfig()


@dataclass(frozen=True)
class Task:
    scenario: str
    seed: int
    settings: GenerationSettings

    @property
    def shard_name(self) -> str:
        return f"{self.scenario}-{self.seed:07d}.npz"


# --------------------------------------------------------------------------- one episode
def episode_samples(scenario: Scenario, seed: int, settings: GenerationSettings) -> tuple[list[dict], dict]:
    """Roll out one episode and cut its samples. Returns (samples, info)."""
    from sim.scene.env import SceneEnv
    from sim.data.extract import extract_sample
    from sim.data.labels import label_level
    from sim.scene.lanes import LaneMap

    env = SceneEnv(scenario, seed, traffic=settings.traffic)
    try:
        env.reset()
        if settings.segment_length_m != env.lanes.segment_length:
            env.lanes = LaneMap(env.road.network, settings.segment_length_m)
        env.make_ego_idm()
        towed = 0
        for _ in range(scenario.steps):
            env.step(None)
            if settings.tow_crashed:
                towed += env.remove_crashed()
        h, lanes, ego_id = env.history, env.lanes, env.ego_id
        clamps, clamped = env.speed_clamp_events, env.speed_clamped_vehicles
    finally:
        env.close()
    crash = h.first_crash_step()
    nv = h.num_vehicles
    samples: list[dict] = []
    windows = dropped = 0
    scene_hash = zlib.crc32(scenario.name.encode())
    for t0 in range(0, h.num_steps - TOTAL_STEPS + 1, settings.stride):
        if not settings.tow_crashed and crash is not None and t0 + TOTAL_STEPS > crash:
            break
        w = slice(t0, t0 + TOTAL_STEPS)
        ok = h.valid[w, :nv].all(0) & h.on_road[w, :nv].all(0) & ~h.crashed[w, :nv].any(0)
        candidates = np.flatnonzero(ok)
        if candidates.size == 0:
            continue
        windows += 1
        k = settings.focal_per_window
        if 0 < k < candidates.size:
            rng = np.random.default_rng([int(seed), scene_hash, t0])
            candidates = np.sort(rng.choice(candidates, size=k, replace=False))
        crashed_in_window = h.crashed[w, :nv].any(0)  # [nv]
        for vid in candidates:
            level = label_level(h, lanes, int(vid), t0, t0 + TOTAL_STEPS)
            sample = extract_sample(
                h, lanes, int(vid), t0, scene=scenario.name, seed=seed, level=level, ego_id=ego_id,
                radius=settings.crop_radius_m, lane_radius=settings.lane_radius_m,
            )
            if crashed_in_window[sample["agent_id"]].any():
                dropped += 1
                continue
            samples.append(sample)
    info = {"steps": int(h.num_steps), "vehicles": int(nv), "first_crash_step": crash, "windows": windows,
            "towed_vehicles": towed, "samples_dropped_crash": dropped,
            "speed_clamps": clamps, "speed_clamped_vehicles": clamped}
    return samples, info


def _counts(samples: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    c = Counter(int(s["level"]) for s in samples)
    return {level.label: int(c.get(int(level), 0)) for level in InteractionLevel}


def agents_histogram(samples: Sequence[Mapping[str, Any]]) -> dict[str, list[int]]:
    """{level name: [number of samples with n agents, n = 0, 1, ...]}: agents per sample by level."""
    out: dict[str, list[int]] = {level.label: [] for level in InteractionLevel}
    for s in samples:
        hist = out[InteractionLevel(int(s["level"])).label]
        n = len(s["agent_id"])
        hist.extend([0] * (n + 1 - len(hist)))
        hist[n] += 1
    return out


def merge_histograms(hists: Sequence[Sequence[int]]) -> list[int]:
    """Element-wise sum of count lists of any lengths (`hist[k]` = samples with k agents)."""
    n = max((len(h) for h in hists), default=0)
    return [sum(h[i] for h in hists if i < len(h)) for i in range(n)]


def _settings_dict(settings: GenerationSettings) -> dict:
    out = asdict(settings)
    if out["traffic"] == DEFAULT_TRAFFIC:
        del out["traffic"]
    return out


def generate_shard(task: Task, out_dir: str) -> dict:
    """Generate one episode's shard; returns its metadata (what the manifest is built from)."""
    scenario = get_scenario(task.scenario)
    t = time.perf_counter()
    samples, info = episode_samples(scenario, task.seed, task.settings)
    meta = {
        "scene": scenario.name,
        "seed": int(task.seed),
        "split": DEFAULT_SPLITS.split_of(task.seed),
        "samples": len(samples),
        "levels": _counts(samples),
        "agents": agents_histogram(samples),
        "settings": _settings_dict(task.settings),
        "episode": info,
    }
    write_shard(Path(out_dir) / SHARD_DIR / task.shard_name, samples, meta)
    meta["_seconds"] = time.perf_counter() - t
    return meta


def _generate_shard_star(args: tuple[Task, str]) -> dict:
    return generate_shard(*args)


# --------------------------------------------------------------------------- the dataset
def plan_tasks(
    scenarios: Sequence[Scenario], episodes: Mapping[str, int], seed: int,
    stride: int, focal_per_window: Mapping[str, int], traffic: str = DEFAULT_TRAFFIC,
) -> list[Task]:
    """The (scenario, episode seed) tasks: seeds seed .. seed + episodes - 1 for each scenario."""
    tasks = []
    for sc in scenarios:
        n = int(episodes[sc.name])
        if n <= 0:
            raise ArgumentError(f"--episodes must be >= 1, got {n} for scenario {sc.name!r}")
        settings = GenerationSettings(stride=stride, focal_per_window=int(focal_per_window.get(sc.name, 0)),
                                      traffic=traffic)
        settings.validate()
        tasks += [Task(sc.name, seed + i, settings) for i in range(n)]
    return tasks


def _check_writable(out: Path) -> None:
    """Fail before anything is written when `out` cannot be created or written."""
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise PermissionError(f"output folder {out} cannot be created: {parent} is a file, not a folder")
    try:  # a real write, since permission bits alone do not tell (root, read-only mounts, /proc)
        fd, name = tempfile.mkstemp(dir=parent, prefix=".pioformer-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        if disk_full_cause(exc) is not None:
            raise DiskFullError(exc.errno, exc.strerror, str(out)) from None
        raise PermissionError(f"output folder {out} is not writable ({parent}: {exc.strerror or exc})") from None


def _existing_meta(path: Path, task: Task) -> dict | None:
    """Metadata of a finished, valid shard made with the same settings; None otherwise."""
    if not path.exists():
        return None
    try:
        read_shard(path)  # full read: CRC of every entry, offsets
        meta = read_meta(path)
    except (ShardError, FileNotFoundError):
        return None
    if meta.get("settings") != _settings_dict(task.settings) or meta.get("scene") != task.scenario or meta.get("seed") != task.seed:
        return None
    return meta


def build_manifest(out: Path, tasks: Sequence[Task], metas: Mapping[tuple[str, int], dict], extra: Mapping[str, Any]) -> dict:
    """The manifest from the shards' metadata (independent of how they were produced)."""
    by_scene: dict[str, dict] = {}
    levels = [level.label for level in InteractionLevel]
    by_split = {s: {"episodes": 0, "samples": 0, **{lv: 0 for lv in levels}} for s in SPLITS}
    by_level = {lv: 0 for lv in levels}
    shards = []
    for task in sorted(tasks, key=lambda t: (t.scenario, t.seed)):
        m = metas[(task.scenario, task.seed)]
        scene = by_scene.setdefault(task.scenario, {
            "episodes": 0, "samples": 0, "levels": {lv: 0 for lv in levels},
            "splits": {s: 0 for s in SPLITS}, "seeds": [], "crashed_episodes": 0,
            "speed_clamps": 0, "speed_clamped_vehicles": 0, "episodes_with_clamps": 0, "towed_vehicles": 0,
            "agents": {lv: [] for lv in levels},
        })
        scene["episodes"] += 1
        scene["samples"] += m["samples"]
        scene["splits"][m["split"]] += m["samples"]
        scene["seeds"].append(task.seed)
        scene["crashed_episodes"] += int(m["episode"]["first_crash_step"] is not None)
        for key in ("speed_clamps", "speed_clamped_vehicles", "towed_vehicles"):
            scene[key] += int(m["episode"][key])
        scene["episodes_with_clamps"] += int(m["episode"]["speed_clamps"] > 0)
        for lv in levels:
            scene["agents"][lv] = merge_histograms([scene["agents"][lv], m["agents"][lv]])
            scene["levels"][lv] += m["levels"][lv]
            by_split[m["split"]][lv] += m["levels"][lv]
            by_level[lv] += m["levels"][lv]
        by_split[m["split"]]["episodes"] += 1
        by_split[m["split"]]["samples"] += m["samples"]
        shards.append({"path": f"{SHARD_DIR}/{task.shard_name}", "scene": task.scenario, "seed": task.seed,
                       "split": m["split"], "samples": m["samples"], "levels": m["levels"]})
    for scene in by_scene.values():
        seeds = scene.pop("seeds")
        scene["seeds"] = {"first": min(seeds), "last": max(seeds), "count": len(seeds)}
    return {
        "format_version": FORMAT_VERSION,
        "traffic": tasks[0].settings.traffic if tasks else DEFAULT_TRAFFIC,
        "scenarios": {name: SCENARIOS[name].summary() for name in by_scene},
        "settings": {name: _settings_dict(next(t.settings for t in tasks if t.scenario == name)) for name in by_scene},
        "splits": asdict(DEFAULT_SPLITS),
        "labels": _label_summary(),
        "generation": dict(extra),
        "counts": {
            "samples": sum(s["samples"] for s in by_scene.values()),
            "episodes": len(shards),
            "per_scene": by_scene,
            "per_split": by_split,
            "per_level": by_level,
            "speed_clamps": sum(s["speed_clamps"] for s in by_scene.values()),
            "speed_clamped_vehicles": sum(s["speed_clamped_vehicles"] for s in by_scene.values()),
            "episodes_with_clamps": sum(s["episodes_with_clamps"] for s in by_scene.values()),
        },
        "shards": shards,
    }


def dataset_traffic(folder: str | os.PathLike) -> str | None:
    """The traffic mode a dataset's manifest names (a manifest without "traffic": the default); None
    where the folder has no manifest yet."""
    if not (Path(folder) / MANIFEST).is_file():
        return None
    return str(read_manifest(folder).get("traffic") or DEFAULT_TRAFFIC)


def check_dataset_traffic(folder: str | os.PathLike, traffic: str) -> None:
    """Refuse a dataset whose manifest names another traffic mode than `traffic` (one asked for)."""
    found = dataset_traffic(folder)
    if found is not None and found != traffic:
        raise ArgumentError(f"{Path(folder) / MANIFEST}: traffic is {found!r}, but --traffic {traffic} was asked for; "
                            f"use another folder for {traffic} traffic, or pass --traffic {found}")


def _label_summary() -> dict:
    from sim.data.labels import DEFAULT_LABELS

    return DEFAULT_LABELS.summary()


def _write_json_atomic(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def generate(
    out: str | os.PathLike,
    tasks: Sequence[Task],
    workers: int = 1,
    progress: bool = True,
    extra: Mapping[str, Any] | None = None,
) -> dict:
    """Generate (or resume) the shards of `tasks` into `out` and write the manifest; returns it.

    `out` is held for the whole generation (DATASET_LOCK_FILE, atomic_io.dir_lock): a second
    generation into the same folder fails at once, naming the holder, instead of writing every
    shard a second time and racing on the manifest. Worker processes do not take the lock."""
    out = Path(out)
    if not tasks:
        raise ArgumentError("nothing to generate: no episodes")
    if workers < 1:
        raise ArgumentError(f"--workers must be >= 1, got {workers}")
    _check_writable(out)
    for traffic in sorted({t.settings.traffic for t in tasks}):
        check_dataset_traffic(out, traffic)
    with hold_directory(out, DATASET_LOCK_FILE, "pioformer generate"):
        return _generate_held(out, tasks, workers, progress, extra)


def _generate_held(out: Path, tasks: Sequence[Task], workers: int, progress: bool,
                   extra: Mapping[str, Any] | None) -> dict:
    """generate()'s work, run while it holds `out`."""
    (out / SHARD_DIR).mkdir(parents=True, exist_ok=True)
    for stale in (out / SHARD_DIR).glob(".*.tmp"):  # left by a killed worker; shards are replaced atomically
        stale.unlink()

    metas: dict[tuple[str, int], dict] = {}
    todo: list[Task] = []
    for task in tasks:
        meta = _existing_meta(out / SHARD_DIR / task.shard_name, task)
        if meta is None:
            todo.append(task)
        else:
            metas[(task.scenario, task.seed)] = meta
    # Expensive scenes first, for load balance; results do not depend on the order.
    cost = DEFAULT_DATASET.cost
    todo.sort(key=lambda t: (-cost.get(t.scenario, 1.0), t.scenario, t.seed))
    t_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="episode", desc="generate",
                   dynamic_ncols=True, file=sys.stderr)
    samples_done = sum(m["samples"] for m in metas.values())
    try:
        if todo:
            if workers == 1:
                results = (generate_shard(t, str(out)) for t in todo)
                pool = None
            else:
                os.environ["OMP_NUM_THREADS"] = "1"
                pool = mp.get_context("spawn").Pool(workers, initializer=fix_threads)
                results = pool.imap_unordered(_generate_shard_star, [(t, str(out)) for t in todo], chunksize=1)
            try:
                for meta in results:
                    meta.pop("_seconds", None)
                    metas[(meta["scene"], meta["seed"])] = meta
                    samples_done += meta["samples"]
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(samples=samples_done, refresh=False)
            except BaseException:  # a full disk, a signal: the episodes not yet done are not started
                if pool is not None:
                    pool.terminate()
                raise
            finally:
                if pool is not None:
                    pool.close()
                    pool.join()
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t_start
    info = dict(extra or {})
    info.update({"workers": workers, "episodes_generated_now": len(todo), "episodes_resumed": len(tasks) - len(todo)})
    manifest = build_manifest(out, tasks, metas, info)
    _write_json_atomic(out / MANIFEST, manifest)
    manifest["_elapsed_s"] = elapsed
    return manifest


def shard_paths(folder: str | os.PathLike, split: str | None = None, scenes: Sequence[str] | None = None) -> list[Path]:
    """The shard files of a dataset folder (optionally one split / some scenes), manifest order."""
    folder = Path(folder)
    if split is not None and split not in SPLITS:
        raise ArgumentError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
    out = []
    for entry in read_manifest(folder)["shards"]:
        if split is not None and entry["split"] != split:
            continue
        if scenes is not None and entry.get("scene") not in scenes:
            continue
        out.append(folder / entry["path"])
    return out
