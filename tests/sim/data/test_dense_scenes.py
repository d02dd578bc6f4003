"""The dense scenes build, extract and label; agents-per-sample statistics."""
import numpy as np
import pytest

from predictor.sample import TOTAL_STEPS, validate_sample
from scenarios import SCENARIOS, InteractionLevel, get_scenario
from sim.data.extract import extract_sample
from sim.data.labels import label_vehicle
from sim.data.stats import agents_distribution, agents_table, format_stats, strong_scenes
from sim.scene.env import rollout_idm

DENSE = ["intersection-dense", "roundabout-dense", "merge-dense", "highway-cutin"]


def test_the_original_five_are_kept_and_the_dense_ones_added():
    assert {"highway", "highway-dense", "merge", "roundabout", "intersection"} | set(DENSE) <= set(SCENARIOS)
    assert get_scenario("intersection-dense").level is InteractionLevel.STRONG
    assert get_scenario("highway-cutin").traffic.behaviour_mix


@pytest.mark.parametrize("name", DENSE)
def test_dense_scenario_builds_extracts_and_labels(name):
    env = rollout_idm(get_scenario(name), seed=1, steps=TOTAL_STEPS)
    h = env.history
    ok = np.flatnonzero(h.valid[:TOTAL_STEPS, : h.num_vehicles].all(0))
    assert env.ego_id in ok and ok.size >= 8  # dense: many vehicles observed over the whole window
    for vid in ok[:5]:
        label = label_vehicle(h, env.lanes, int(vid), 0, TOTAL_STEPS)
        sample = extract_sample(h, env.lanes, int(vid), 0, scene=name, seed=1, level=label.level, ego_id=env.ego_id)
        validate_sample(sample, TOTAL_STEPS)
        assert sample["agent_valid"][sample["focal"]].all() and len(sample["lane_start"]) > 0


def test_agents_distribution_from_a_histogram():
    # 2 samples with 3 agents, 5 with 8, 3 with 13: median 8, p90 13, >= 8: 80 %, > 12: 30 %
    hist = [0, 0, 0, 2, 0, 0, 0, 0, 5, 0, 0, 0, 0, 3]
    d = agents_distribution(hist)
    assert d == {"n": 10, "median": 8.0, "p90": 13.0, "share_ge_8": 0.8, "share_gt_12": pytest.approx(0.3)}
    assert agents_distribution([])["median"] is None


def _manifest():
    scene = {"episodes": 1, "samples": 2, "windows": 2, "scored_agents": 3, "crashed_episodes": 0,
             "splits": {"train": 3, "val": 0, "test": 0}, "split_windows": {"train": 2, "val": 0, "test": 0},
             "levels": {"slight": 1, "moderate": 0, "strong": 2}, "speed_clamps": 4, "episodes_with_clamps": 1,
             "agents": [0, 0, 0, 1, 0, 1], "scored": [0, 1, 1],
             "neighbours": {"slight": [0, 0, 1], "moderate": [], "strong": [0] * 14 + [2]}}
    other = dict(scene, scored_agents=3, levels={"slight": 3, "moderate": 0, "strong": 0}, speed_clamps=0,
                 episodes_with_clamps=0, agents=[0, 0, 0, 0, 2], scored=[0, 1, 1],
                 neighbours={"slight": [0, 0, 0, 3], "moderate": [], "strong": []})
    counts = {"samples": 4, "windows": 4, "scored_agents": 6, "episodes": 2, "per_scene": {"a": scene, "b": other},
              "speed_clamps": 4, "episodes_with_clamps": 1,
              "per_split": {k: {"samples": w, "windows": w, "scored_agents": v}
                            for k, w, v in (("train", 4, 6), ("val", 0, 0), ("test", 0, 0))},
              "per_level": {"slight": 4, "moderate": 0, "strong": 2}}
    return {"counts": counts}


def test_stats_table_per_scene_and_level():
    m = _manifest()
    t = agents_table(m)
    assert t["a"]["neighbours"]["strong"]["median"] == 14 and t["a"]["neighbours"]["strong"]["share_gt_12"] == 1.0
    assert t["all"]["neighbours"]["slight"]["n"] == 4 and t["all"]["neighbours"]["all"]["n"] == 6
    # windows of 3, 5, 4 and 4 agents; 1, 2, 1, 2 scored
    assert t["all"]["agents_per_window"] == {"n": 4, "median": 4.0, "p90": 5.0, "share_ge_8": 0.0, "share_gt_12": 0.0}
    assert t["all"]["scored_per_window"]["n"] == 4 and t["b"]["agents_per_window"]["median"] == 4.0
    assert strong_scenes(m) == ["a"]
    text = format_stats(m)
    assert "per window" in text and "clamps" in text and "strong agents from 1 scenes: a" in text
    assert "train (windows / scored)" in text and "4 / 6" in text  # all: 4 windows, 6 scored agents in train


@pytest.mark.slow
def test_windows_with_a_crash_are_kept_and_the_crashed_agents_futures_are_invalid():
    from sim.data.dataset import GenerationSettings, episode_samples
    from sim.scene.env import SceneEnv
    from predictor.sample import HISTORY_STEPS, NO_LEVEL, scored_rows

    sc, seed = get_scenario("roundabout-dense"), 424242  # background crash at about 8.3 s
    samples, info = episode_samples(sc, seed, GenerationSettings())
    assert info["first_crash_step"] is not None and info["towed_vehicles"] >= 2 and info["crashed_agents"] >= 2
    env = SceneEnv(sc, seed)  # the same rollout again, to read its crash flags
    env.reset()
    env.make_ego_idm()
    for _ in range(sc.steps):
        env.step(None)
        env.remove_crashed()
        assert not any(v.crashed for v in env.road.vehicles if v is not env.ego)
    crashed = env.history.crashed
    with_crash = 0
    for s in samples:
        ids, t0 = s["agent_id"], int(s["t0"])
        assert s["ego"] < 0 or ids[s["ego"]] == env.ego_id
        hit = crashed[t0: t0 + TOTAL_STEPS, ids]  # [T, N]
        for row in np.flatnonzero(hit.any(0)):
            first = int(np.argmax(hit[:, row]))
            assert not s["agent_valid"][row, first:].any() and s["agent_level"][row] == NO_LEVEL
            assert s["agent_valid"][row, :first].any()  # its track before the crash stays, as context
            with_crash += 1
        rows = scored_rows(s)
        d = np.linalg.norm(s["agent_pos"][rows, HISTORY_STEPS - 1] - s["agent_pos"][s["focal"], HISTORY_STEPS - 1], axis=-1)
        assert (d <= GenerationSettings().score_radius_m).all()
    assert with_crash == info["crashed_agents"] >= 2
