"""Dataset generation (`pioformer generate`, sim/cli/generate.py): highway-env episodes -> shards of scene windows.

Each episode (scenario, episode seed) runs with every vehicle, the ego included, on
highway-env's own models (the ego an `IDMVehicle` along the scenario's route). Speeds never go
below 0 (`SpeedClamp`, sim/scene/env.py). Crashed background vehicles are towed away right
after their crash (`SceneEnv.remove_crashed`, setting `tow_crashed`), so the rest of a busy
scene stays usable. The episode is cut into 5 s windows (20 history + 30 future steps) every
`stride` steps. At each step the candidates (observed, on the road and never crashed at all 50
steps) are covered by windows (`window_centres`), and each window is one sample
(sim/data/extract.py `extract_window`):

* centred on a candidate (`focal` = its row): the ego first when it is one, then, in turn, the
  candidate nearest the ego that no earlier window scores; holding every vehicle whose last
  valid history position lies within `window_radius_m` of the centre's position at the last
  history step (WINDOW_RADIUS_M = 100 m: the closed loop's 50 m crop around the ego plus the
  predictor's 50 m local radius), and the lane segments within `lane_radius_m` of them;
* scoring the candidates within `score_radius_m` of its centre that no earlier window of the
  step scores (SCORE_RADIUS_M = 50 m = window radius less the local radius, so every scored agent
  has its whole neighbourhood in the window), each labelled on its own (`agent_level`,
  sim/data/labels.py `label_level`); every other agent is NO_LEVEL (context only, still
  supervised where observed). `level` is the centre's label. Every candidate of a step is scored
  by exactly one window: the episode's every vehicle, not only the ego's neighbours, and an
  episode whose ego crashed still has its windows.
* An agent that crashes keeps the track it drove before its crash, but its steps from its first
  crashed step on are invalid (`crash_masked`): nothing after a crash is supervised or scored.
  The window itself is kept: crashes happen where traffic is dense and interacting (most
  roundabout and intersection episodes), and a window holds every agent within 100 m, so
  dropping each window with a crash would drop the other agents' real, interacting motion and
  most strong windows with it. (Without `tow_crashed`, the windows that overlap or follow the
  first crash of any vehicle are dropped: the wrecks would stay on the road.)

Each shard's metadata counts the windows, the scored agents per level, the histograms of agents
and of scored agents per window and of each scored agent's neighbours within the predictor's
local radius per level (`window_statistics`), the speed clamps, the towed vehicles and the
agents that crashed inside a window.

One shard per episode (`shards/<scenario>-<seed>.npz`, predictor/shards.py), the split of an
episode is a hash of its seed (train / val / test), `manifest.json` holds the format version,
scenario settings, seeds, counts per scene / split / level (of scored agents) and of windows,
speed clamps, the histograms per scene, and the generation settings.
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

import copy
import hashlib
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from atomic_io import DiskFullError, disk_full_cause, write_text_atomic
from atomic_io.dir_lock import hold_directory
from predictor.manifest import MANIFEST, read_manifest
from sim.errors import ArgumentError
from predictor.sample import (AGENT_LEVEL_KEY, HISTORY_STEPS, NO_LEVEL, TOTAL_STEPS, agent_levels,
                              last_history_positions, scored_rows)
from predictor.shards import FORMAT_VERSION, ShardError, read_meta, read_shard, write_shard
from scenarios import SCENARIOS, InteractionLevel, Scenario, get_scenario
from sim.data.extract import LANE_RADIUS_M, LOCAL_RADIUS_M, SCORE_RADIUS_M, WINDOW_RADIUS_M
from sim.scene.process import fix_threads
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, check_traffic_mode

if TYPE_CHECKING:  # annotations only: highway-env loads where an episode runs, not for the settings or stats
    from sim.scene.env import HistoryBuffer
    from sim.scene.lanes import LaneMap

SPLITS = ("train", "val", "test")
SHARD_DIR = "shards"
#: The lock file a generation holds its output folder with, relative to that folder.
DATASET_LOCK_FILE = "generate.lock"
#: Bumped when the simulation or the labels change what a shard holds, so old shards are
#: regenerated on resume (2: no reversing, towed crashes, the labels that need 6 neighbours for strong;
#: 3: a sample is a window around the ego with every nearby agent labelled; 4: windows cover every
#: candidate of a step, the ego's first).
DATA_REVISION = 4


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
    #: [m] a window holds the vehicles within this distance of the ego (sim/data/extract.py).
    window_radius_m: float = WINDOW_RADIUS_M
    #: [m] a window labels (scores) its candidates within this distance of the ego.
    score_radius_m: float = SCORE_RADIUS_M
    lane_radius_m: float = LANE_RADIUS_M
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
        if not self.window_radius_m > 0:
            raise ArgumentError(f"GenerationSettings.window_radius_m must be > 0 m, got {self.window_radius_m}; "
                                f"the default is {WINDOW_RADIUS_M:g} m")
        if not 0 <= self.score_radius_m <= self.window_radius_m:
            raise ArgumentError(f"GenerationSettings.score_radius_m must be between 0 and window_radius_m "
                                f"({self.window_radius_m:g} m), got {self.score_radius_m} (an agent scored outside "
                                f"the window is not in it); the default is window radius - {LOCAL_RADIUS_M:g} m")
        if not self.lane_radius_m >= 0:
            raise ArgumentError(f"GenerationSettings.lane_radius_m must be >= 0 m, got {self.lane_radius_m}; "
                                f"the default is {LANE_RADIUS_M:g} m")


@dataclass(frozen=True)
class DefaultDataset:
    """The default dataset every later figure refers to (`pioformer generate` without arguments).

    Every scene, the dense ones weighted most: the dense scenes carry the windows
    with many agents and the strong interactions, the sparse ones keep slight agents and the
    original scenes in the data. `cost` [CPU-s per episode, measured] orders the work, most
    expensive first.
    """

    out: str = "data/default"
    seed: int = 0
    stride: int = 10
    episodes: Mapping[str, int] = field(default_factory=lambda: {
        "highway": 100, "highway-dense": 80, "merge": 100, "roundabout": 150, "intersection": 150,
        "intersection-dense": 200, "roundabout-dense": 200, "merge-dense": 150, "highway-cutin": 250,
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
def _rollout(scenario: Scenario, seed: int, settings: GenerationSettings):
    """Run one episode on highway-env's models; (history, lanes, ego id, info about the rollout)."""
    from sim.scene.env import SceneEnv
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
        info = {"towed_vehicles": towed, "speed_clamps": env.speed_clamp_events,
                "speed_clamped_vehicles": env.speed_clamped_vehicles}
        return env.history, env.lanes, env.ego_id, info
    finally:
        env.close()


def crash_masked(history: HistoryBuffer) -> HistoryBuffer:
    """A view of `history` whose `valid` [steps, vehicles] is False at and after each vehicle's first
    crashed step (the other arrays are shared): a crashed agent keeps the track it drove before
    its crash, and nothing after it is supervised or scored."""
    masked = copy.copy(history)
    masked.valid = history.valid & ~np.logical_or.accumulate(history.crashed, axis=0)
    return masked


def window_candidates(history: HistoryBuffer, t0: int) -> np.ndarray:
    """[vehicles] bool: observed, on the road and never crashed at all TOTAL_STEPS steps from t0
    (the vehicles a window may score)."""
    nv = history.num_vehicles
    w = slice(t0, t0 + TOTAL_STEPS)
    return history.valid[w, :nv].all(0) & history.on_road[w, :nv].all(0) & ~history.crashed[w, :nv].any(0)


def window_centres(history: HistoryBuffer, t0: int, ego_id: int, candidates: np.ndarray,
                   score_radius: float) -> list[tuple[int, np.ndarray]]:
    """[(centre vehicle id, ids of the candidates that window scores)]: a cover of the step's
    candidates (`candidates` [vehicles]) by windows, each candidate scored by exactly one. The
    centres are taken in turn: the ego first when it is a candidate, then the candidate nearest
    the ego (at the last history step; ids break ties) not yet within `score_radius` of an
    earlier centre; each centre scores the unassigned candidates within `score_radius` of it."""
    t_last = t0 + HISTORY_STEPS - 1
    ids = np.flatnonzero(candidates)
    if ids.size == 0:
        return []
    pos = history.pos[t_last, ids].astype(np.float64)  # [C, 2]
    ego_pos = history.pos[t_last, ego_id].astype(np.float64)
    order = np.lexsort((ids, ((pos - ego_pos) ** 2).sum(-1), ids != ego_id))  # ego, then by distance, then id
    assigned = np.zeros(ids.size, bool)
    out: list[tuple[int, np.ndarray]] = []
    for c in order:
        if assigned[c]:
            continue
        mine = ~assigned & (((pos - pos[c]) ** 2).sum(-1) <= score_radius * score_radius)
        assigned |= mine
        out.append((int(ids[c]), ids[mine]))
    return out


def window_levels(sample: Mapping[str, Any], history: HistoryBuffer, lanes: LaneMap, scored_ids: np.ndarray
                  ) -> np.ndarray:
    """[N agents] int64 label of each agent of window `sample`: `label_level` over the window for
    the vehicles of `scored_ids` (the window's share of window_centres' cover), NO_LEVEL for every
    other agent."""
    from sim.data.labels import label_level

    ids = np.asarray(sample["agent_id"])
    t0 = int(sample["t0"])
    out = np.full(ids.size, NO_LEVEL, np.int64)
    for row in np.flatnonzero(np.isin(ids, scored_ids)):
        out[row] = label_level(history, lanes, int(ids[row]), t0, t0 + TOTAL_STEPS)
    return out


def episode_samples(scenario: Scenario, seed: int, settings: GenerationSettings) -> tuple[list[dict], dict]:
    """Roll out one episode and cut it into windows (the module docstring). Returns (samples, info)."""
    from sim.data.extract import extract_window

    h, lanes, ego_id, info = _rollout(scenario, seed, settings)
    crash = h.first_crash_step()
    masked = crash_masked(h)
    samples: list[dict] = []
    steps_without_candidates = ego_centred = crashed_agents = 0
    for t0 in range(0, h.num_steps - TOTAL_STEPS + 1, settings.stride):
        if not settings.tow_crashed and crash is not None and t0 + TOTAL_STEPS > crash:
            break
        centres = window_centres(h, t0, ego_id, window_candidates(h, t0), settings.score_radius_m)
        steps_without_candidates += not centres
        for centre, scored_ids in centres:
            sample = extract_window(masked, lanes, centre, t0, TOTAL_STEPS, scene=scenario.name, seed=seed,
                                    ego_id=ego_id, radius=settings.window_radius_m, lane_radius=settings.lane_radius_m)
            levels = window_levels(sample, h, lanes, scored_ids)
            sample[AGENT_LEVEL_KEY] = levels
            sample["level"] = np.int64(levels[int(sample["focal"])])
            ego_centred += centre == ego_id
            crashed_agents += int(h.crashed[t0:t0 + TOTAL_STEPS, sample["agent_id"]].any(0).sum())
            samples.append(sample)
    info = {"steps": int(h.num_steps), "vehicles": int(h.num_vehicles), "first_crash_step": crash,
            "windows": len(samples), "ego_centred_windows": ego_centred,
            "steps_without_candidates": steps_without_candidates, "crashed_agents": crashed_agents, **info}
    return samples, info


def _agents_per_level(levels: np.ndarray) -> dict[str, int]:
    """{level name: agents of that level} of the labels `levels` (NO_LEVEL not counted)."""
    return {level.label: int((levels == int(level)).sum()) for level in InteractionLevel}


def _histogram(values: Sequence[int]) -> list[int]:
    """[k] = how many of `values` equal k, k = 0 .. max."""
    return np.bincount(np.asarray(values, np.int64), minlength=1).tolist() if len(values) else []


def window_statistics(samples: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A shard's counts: windows, scored agents (in all and per level), and the histograms
    `agents` (agents per window), `scored` (scored agents per window) and `neighbours`
    ({level: agents within LOCAL_RADIUS_M of each scored agent at the last history step,
    itself included}: the neighbourhood the predictor sees around an agent, per level)."""
    levels, agents, scored = [], [], []
    neighbours: dict[str, list[int]] = {level.label: [] for level in InteractionLevel}
    for s in samples:
        lv = agent_levels(s)
        rows = scored_rows(s)
        agents.append(lv.size)
        scored.append(rows.size)
        levels.append(lv[rows])
        pos, has = last_history_positions(s)
        for row in rows:
            near = has & (((pos - pos[row]) ** 2).sum(-1) <= LOCAL_RADIUS_M * LOCAL_RADIUS_M)
            neighbours[InteractionLevel(int(lv[row])).label].append(int(near.sum()))
    all_levels = np.concatenate(levels) if levels else np.zeros(0, np.int64)
    return {"samples": len(samples), "windows": len(samples), "scored_agents": int(all_levels.size),
            "levels": _agents_per_level(all_levels), "agents": _histogram(agents), "scored": _histogram(scored),
            "neighbours": {name: _histogram(v) for name, v in neighbours.items()}}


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
        **window_statistics(samples),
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
    scenarios: Sequence[Scenario], episodes: Mapping[str, int], seed: int, stride: int,
    traffic: str = DEFAULT_TRAFFIC,
) -> list[Task]:
    """The (scenario, episode seed) tasks: seeds seed .. seed + episodes - 1 for each scenario."""
    settings = GenerationSettings(stride=stride, traffic=traffic)
    settings.validate()
    tasks = []
    for sc in scenarios:
        n = int(episodes[sc.name])
        if n <= 0:
            raise ArgumentError(f"--episodes must be >= 1, got {n} for scenario {sc.name!r}")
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


def _level_counts() -> dict[str, int]:
    return {level.label: 0 for level in InteractionLevel}


def _new_scene() -> dict[str, Any]:
    """A scene's manifest counts before its first shard is added."""
    return {"episodes": 0, "samples": 0, "windows": 0, "scored_agents": 0, "levels": _level_counts(),
            "splits": {s: 0 for s in SPLITS}, "split_windows": {s: 0 for s in SPLITS}, "seeds": [],
            "crashed_episodes": 0, "crashed_agents": 0, "ego_centred_windows": 0, "speed_clamps": 0,
            "speed_clamped_vehicles": 0, "episodes_with_clamps": 0, "towed_vehicles": 0,
            "agents": [], "scored": [], "neighbours": {lv: [] for lv in _level_counts()}}


def _add_shard(scene: dict[str, Any], split: dict[str, int], m: Mapping[str, Any]) -> None:
    """Add shard metadata `m` to its scene's counts and to its split's."""
    episode = m["episode"]
    scene["episodes"] += 1
    for key in ("samples", "windows", "scored_agents"):
        scene[key] += m[key]
        split[key] += m[key]
    scene["splits"][m["split"]] += m["scored_agents"]
    scene["split_windows"][m["split"]] += m["windows"]
    scene["crashed_episodes"] += int(episode["first_crash_step"] is not None)
    for key in ("speed_clamps", "speed_clamped_vehicles", "towed_vehicles", "crashed_agents", "ego_centred_windows"):
        scene[key] += int(episode.get(key, 0))
    scene["episodes_with_clamps"] += int(episode["speed_clamps"] > 0)
    scene["agents"] = merge_histograms([scene["agents"], m["agents"]])
    scene["scored"] = merge_histograms([scene["scored"], m["scored"]])
    for lv in scene["levels"]:
        scene["neighbours"][lv] = merge_histograms([scene["neighbours"][lv], m["neighbours"][lv]])
        scene["levels"][lv] += m["levels"][lv]
        split[lv] += m["levels"][lv]
    split["episodes"] += 1


def build_manifest(out: Path, tasks: Sequence[Task], metas: Mapping[tuple[str, int], dict], extra: Mapping[str, Any]) -> dict:
    """The manifest from the shards' metadata (independent of how they were produced). Its level and
    split counts count scored agents; `samples` = `windows` counts windows."""
    by_scene: dict[str, dict] = {}
    by_split = {s: {"episodes": 0, "samples": 0, "windows": 0, "scored_agents": 0, **_level_counts()} for s in SPLITS}
    shards = []
    for task in sorted(tasks, key=lambda t: (t.scenario, t.seed)):
        m = metas[(task.scenario, task.seed)]
        scene = by_scene.setdefault(task.scenario, _new_scene())
        _add_shard(scene, by_split[m["split"]], m)
        scene["seeds"].append(task.seed)
        shards.append({"path": f"{SHARD_DIR}/{task.shard_name}", "scene": task.scenario, "seed": task.seed,
                       "split": m["split"], "samples": m["samples"], "windows": m["windows"],
                       "scored_agents": m["scored_agents"], "levels": m["levels"]})
    for scene in by_scene.values():
        seeds = scene.pop("seeds")
        scene["seeds"] = {"first": min(seeds), "last": max(seeds), "count": len(seeds)}
    total = {key: sum(s[key] for s in by_scene.values())
             for key in ("samples", "windows", "scored_agents", "speed_clamps", "speed_clamped_vehicles",
                         "episodes_with_clamps")}
    return {
        "format_version": FORMAT_VERSION,
        "traffic": tasks[0].settings.traffic if tasks else DEFAULT_TRAFFIC,
        "scenarios": {name: SCENARIOS[name].summary() for name in by_scene},
        "settings": {name: _settings_dict(next(t.settings for t in tasks if t.scenario == name)) for name in by_scene},
        "splits": asdict(DEFAULT_SPLITS),
        "labels": _label_summary(),
        "generation": dict(extra),
        "counts": {
            "samples": total["samples"], "windows": total["windows"], "scored_agents": total["scored_agents"],
            "episodes": len(shards),
            "per_scene": by_scene,
            "per_split": by_split,
            "per_level": {lv: sum(s["levels"][lv] for s in by_scene.values()) for lv in _level_counts()},
            **{key: total[key] for key in ("speed_clamps", "speed_clamped_vehicles", "episodes_with_clamps")},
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
    windows_done = sum(m["windows"] for m in metas.values())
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
                    windows_done += meta["windows"]
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(windows=windows_done, refresh=False)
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
