"""sim/data/dataset.py's windows on tiny hand-made histories: the crash mask, which agents a window
holds and scores, the shard statistics and the manifest's counts (numpy only, no simulator)."""
import json

import numpy as np
import pytest

from predictor.manifest import MANIFEST
from predictor.sample import HISTORY_STEPS, NO_LEVEL, TOTAL_STEPS, scored_rows
from sim import cli
from sim.data import dataset
from sim.data.dataset import (GenerationSettings, Task, build_manifest, crash_masked, window_candidates, window_centres,
                              window_levels, window_statistics)
from sim.data.extract import SCORE_RADIUS_M, WINDOW_RADIUS_M, extract_window
from sim.errors import ArgumentError
from sim.scene.env import HistoryBuffer


class NoLanes:
    """A lane map without segments (extract_window's `crop` / `segments`)."""

    def crop(self, points, radius):
        return np.zeros(0, np.int64)

    def segments(self, indices):
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), np.zeros((0, 5), np.float32)


def _history(xs, steps=TOTAL_STEPS):
    """Vehicles standing still at x = xs[i] (y = 0), observed and on the road at every step."""
    h = HistoryBuffer(steps, len(xs))
    h.num_steps, h.num_vehicles = steps, len(xs)
    h.pos[:steps, :, 0] = np.asarray(xs, float)
    h.valid[:steps] = h.on_road[:steps] = True
    h.size[:] = (5.0, 2.0)
    return h


def test_the_radii_name_the_closed_loop_crop_and_the_local_radius():
    assert WINDOW_RADIUS_M == 100.0 and SCORE_RADIUS_M == 50.0
    s = GenerationSettings()
    assert (s.window_radius_m, s.score_radius_m) == (WINDOW_RADIUS_M, SCORE_RADIUS_M)
    assert not hasattr(s, "focal_per_window") and dataset.DATA_REVISION == 4


def test_a_crashed_agent_is_invalid_from_its_first_crashed_step_on():
    h = _history([0.0, 10.0, 20.0], steps=8)
    h.crashed[5, 1] = True  # vehicle 1 crashes at step 5 and stays where it is (not towed)
    h.crashed[6:8, 1] = True
    m = crash_masked(h)
    assert m.valid[:5, 1].all() and not m.valid[5:8, 1].any()
    assert m.valid[:8, [0, 2]].all() and h.valid[:8].all()  # the history itself is untouched
    assert m.pos is h.pos


def test_a_window_holds_the_vehicles_within_its_radius_and_scores_those_within_the_score_radius(monkeypatch):
    # ego (id 0) at x = 0; others at 30, 49, 60, 99, 101 m
    h = _history([0.0, 30.0, 49.0, 60.0, 99.0, 101.0])
    h.on_road[30, 1] = False  # vehicle 1 leaves the road for a step: not a candidate
    monkeypatch.setattr("sim.data.labels.label_level", lambda history, lanes, vid, t0, t1: 2)
    s = extract_window(h, NoLanes(), 0, 0, TOTAL_STEPS, scene="x", seed=0, ego_id=0, radius=WINDOW_RADIUS_M)
    assert s["agent_id"].tolist() == [0, 1, 2, 3, 4] and s["focal"] == s["ego"] == 0  # 101 m is outside
    centres = window_centres(h, 0, 0, window_candidates(h, 0), SCORE_RADIUS_M)
    assert [(c, ids.tolist()) for c, ids in centres] == [(0, [0, 2]), (3, [3, 4, 5])]  # 99 and 101 m: within 50 of 60
    levels = window_levels(s, h, NoLanes(), centres[0][1])
    assert levels.tolist() == [2, NO_LEVEL, 2, NO_LEVEL, NO_LEVEL]


def test_windows_cover_every_candidate_once_from_the_ego_outwards():
    """Candidates at x = -70, -30, 0 (ego, id 2), 45, 52, 140 m: the ego scores -30..45; then the
    nearest unscored (52) scores itself; then -70; then 140. Without the ego as a candidate the
    cover starts at the candidate nearest the ego's position."""
    h = _history([-70.0, -30.0, 0.0, 45.0, 52.0, 140.0])
    cover = window_centres(h, 0, 2, window_candidates(h, 0), SCORE_RADIUS_M)
    assert [(c, ids.tolist()) for c, ids in cover] == [(2, [1, 2, 3]), (4, [4]), (0, [0]), (5, [5])]
    scored = np.concatenate([ids for _, ids in cover])
    assert sorted(scored.tolist()) == list(range(6))  # each candidate exactly once
    h.on_road[25, 2] = False  # the ego leaves the road: no longer a candidate, nor a centre
    cover = window_centres(h, 0, 2, window_candidates(h, 0), SCORE_RADIUS_M)
    assert [(c, ids.tolist()) for c, ids in cover] == [(1, [0, 1]), (3, [3, 4]), (5, [5])]
    assert window_centres(h, 0, 2, np.zeros(6, bool), SCORE_RADIUS_M) == []


def test_a_vehicle_crashing_in_the_history_keeps_its_history_as_context(monkeypatch):
    h = _history([0.0, 20.0, 40.0])
    h.crashed[HISTORY_STEPS - 5, 2] = True  # vehicle 2 crashes 5 steps before the last history step
    h.valid[HISTORY_STEPS - 4:, 2] = False  # and is towed
    monkeypatch.setattr("sim.data.labels.label_level", lambda history, lanes, vid, t0, t1: 1)
    m = crash_masked(h)
    s = extract_window(m, NoLanes(), 0, 0, TOTAL_STEPS, scene="x", seed=0, ego_id=0, radius=WINDOW_RADIUS_M)
    (centre, scored), = window_centres(h, 0, 0, window_candidates(h, 0), SCORE_RADIUS_M)
    s["agent_level"] = window_levels(s, h, NoLanes(), scored)
    assert s["agent_id"].tolist() == [0, 1, 2]
    assert s["agent_valid"][2].sum() == HISTORY_STEPS - 5 and s["agent_level"].tolist() == [1, 1, NO_LEVEL]
    assert scored_rows(s).tolist() == [0, 1]


def _window(n_agents, levels, xs):
    """A window of `n_agents` standing at x = xs, observed at every step, labelled `levels`."""
    pos = np.zeros((n_agents, TOTAL_STEPS, 2), np.float32)
    pos[:, :, 0] = np.asarray(xs, np.float32)[:, None]
    return {"agent_pos": pos, "agent_valid": np.ones((n_agents, TOTAL_STEPS), bool),
            "agent_level": np.asarray(levels, np.int64), "focal": np.int64(0)}


def test_window_statistics_count_windows_scored_agents_and_neighbourhoods():
    # window 1: 3 agents at 0, 40, 90 m, two scored (0 slight, 1 strong); window 2: 2 agents, none scored
    w1 = _window(3, [0, 2, NO_LEVEL], [0.0, 40.0, 90.0])
    w2 = _window(2, [NO_LEVEL, NO_LEVEL], [0.0, 10.0])
    st = window_statistics([w1, w2])
    assert st["windows"] == st["samples"] == 2 and st["scored_agents"] == 2
    assert st["levels"] == {"slight": 1, "moderate": 0, "strong": 1}
    assert st["agents"] == [0, 0, 1, 1] and st["scored"] == [1, 0, 1]
    # agent at 0 m: itself and the one at 40 m within 50 m; agent at 40 m: all three
    assert st["neighbours"] == {"slight": [0, 0, 1], "moderate": [], "strong": [0, 0, 0, 1]}


def _meta(split, windows, scored, levels, crash=None):
    return {"split": split, "samples": windows, "windows": windows, "scored_agents": scored, "levels": levels,
            "agents": [0, windows], "scored": [0] * scored + [windows],
            "neighbours": {"slight": [scored], "moderate": [], "strong": []},
            "episode": {"first_crash_step": crash, "speed_clamps": 0, "speed_clamped_vehicles": 0, "towed_vehicles": 0,
                        "crashed_agents": 2 if crash else 0}}


def test_the_manifest_counts_scored_agents_per_scene_split_and_level_and_windows(tmp_path):
    tasks = [Task("roundabout", seed, GenerationSettings()) for seed in (1, 2)]
    metas = {("roundabout", 1): _meta("train", 3, 7, {"slight": 1, "moderate": 4, "strong": 2}, crash=40),
             ("roundabout", 2): _meta("test", 2, 5, {"slight": 0, "moderate": 5, "strong": 0})}
    c = build_manifest(tmp_path, tasks, metas, {})["counts"]
    assert c["windows"] == c["samples"] == 5 and c["scored_agents"] == 12
    assert c["per_level"] == {"slight": 1, "moderate": 9, "strong": 2}
    assert c["per_split"]["train"] == {"episodes": 1, "samples": 3, "windows": 3, "scored_agents": 7,
                                       "slight": 1, "moderate": 4, "strong": 2}
    scene = c["per_scene"]["roundabout"]
    assert scene["splits"] == {"train": 7, "val": 0, "test": 5} and scene["split_windows"] == {"train": 3, "val": 0, "test": 2}
    assert scene["agents"] == [0, 5] and scene["crashed_agents"] == 2 and scene["crashed_episodes"] == 1


@pytest.mark.parametrize("field, value", [("window_radius_m", 0.0), ("score_radius_m", 150.0), ("score_radius_m", -1.0)])
def test_bad_radii_name_the_field(field, value):
    with pytest.raises(ArgumentError, match=field):
        GenerationSettings(**{field: value}).validate()


def test_stats_of_a_manifest_of_the_old_format_say_how_to_regenerate(tmp_path, capsys):
    counts = {"samples": 0, "episodes": 0, "per_scene": {}, "per_level": {"slight": 0, "moderate": 0, "strong": 0},
              "per_split": {s: {"episodes": 0, "samples": 0, "slight": 0, "moderate": 0, "strong": 0}
                            for s in ("train", "val", "test")}}
    (tmp_path / MANIFEST).write_text(json.dumps({"format_version": 1, "shards": [], "counts": counts,
                                                 "generation": {"command": "pioformer generate"}}))
    assert cli.main(["dataset-stats", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "format version 1" in err and "one sample per focal agent" in err and "`pioformer generate`" in err
