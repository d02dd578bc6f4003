"""predictor/scored_agents.py and predictor/crops.py on synthetic windows (no simulator)."""
import numpy as np

from predictor.crops import CropConfig, CropSamples, crop_around
from predictor.sample import AGENT_LEVEL_KEY, HISTORY_STEPS, NO_LEVEL, agent_levels, scored_rows, validate_sample
from predictor.scored_agents import scored_agents, spread_agents
from predictor.synthetic import synthetic_scene


def _window(n=6, seed=0, levels=(0, 1, NO_LEVEL, 2, 1, 0)):
    s = synthetic_scene(n, seed=seed)
    s[AGENT_LEVEL_KEY] = np.array(levels[:n], np.int64)
    s["agent_valid"] = s["agent_valid"].copy()
    return s


def test_scored_rows_need_a_label_the_last_history_step_and_the_whole_future():
    s = _window()
    s["agent_valid"][0, 30] = False  # a future step missing: labelled, not scored
    s["agent_valid"][4, HISTORY_STEPS - 1] = False  # not observed now
    s["agent_valid"][5, :5] = False  # an early history gap does not matter
    assert scored_rows(s).tolist() == [1, 3, 5]
    del s[AGENT_LEVEL_KEY]  # a sample without labels scores its focal agent, at `level`
    s["focal"], s["level"] = np.int64(3), np.int64(2)
    assert agent_levels(s).tolist() == [NO_LEVEL, NO_LEVEL, NO_LEVEL, 2, NO_LEVEL, NO_LEVEL]
    assert scored_rows(s).tolist() == [3]
    assert scored_rows({**s, "agent_valid": s["agent_valid"][:, :HISTORY_STEPS]}).size == 0  # closed-loop scene


def test_scored_agents_in_order_with_their_levels_scenes_and_spread():
    a, b, c = _window(), _window(4, seed=1, levels=(NO_LEVEL,) * 4), _window(3, seed=2, levels=(2, NO_LEVEL, 0))
    a["scene"], c["scene"] = "roundabout", "merge"
    agents = scored_agents([a, b, c])
    assert agents.refs.tolist() == [[0, 0], [0, 1], [0, 3], [0, 4], [0, 5], [2, 0], [2, 2]]
    assert agents.levels().tolist() == [0, 1, 2, 1, 0, 2, 0]
    assert agents.scenes().tolist() == ["roundabout"] * 5 + ["merge"] * 2
    assert [(i, r.tolist()) for i, r in agents.by_sample()] == [(0, [0, 1, 3, 4, 5]), (2, [0, 2])]
    # 7 agents in 2 windows: 3 agents at 3.5 a window is 1 window, the first
    assert spread_agents(agents, 3).refs.tolist() == agents.refs[:5].tolist()
    assert spread_agents(agents, 4).refs.tolist() == agents.refs.tolist()
    assert spread_agents(agents, 0) is agents and len(scored_agents([b])) == 0


def test_a_crop_holds_the_agents_and_lanes_near_its_focal_agent():
    s = _window(6)
    pos = s["agent_pos"].astype(np.float64)
    last = pos[:, HISTORY_STEPS - 1]
    radius = 20.0
    crop = crop_around(s, 3, CropConfig(radius_m=radius, lane_radius_m=10.0))
    validate_sample(crop, 50)
    near = np.flatnonzero(np.linalg.norm(last - last[3], axis=1) <= radius)  # every agent is observed now
    assert crop["agent_id"].tolist() == s["agent_id"][near].tolist()
    assert int(crop["focal"]) == near.tolist().index(3) and int(crop["level"]) == 2 and AGENT_LEVEL_KEY not in crop
    assert np.array_equal(crop["agent_pos"], s["agent_pos"][near])
    mid = s["lane_start"] + 0.5 * s["lane_vec"]
    d = np.linalg.norm(mid[:, None] - last[near][None], axis=-1).min(1)
    assert np.array_equal(crop["lane_start"], s["lane_start"][d <= 10.0]) and 0 < len(crop["lane_start"]) < len(mid)
    assert int(crop["ego"]) == (near.tolist().index(int(s["ego"])) if int(s["ego"]) in near else -1)


def test_crop_samples_cut_one_crop_per_scored_agent():
    windows = [_window(), _window(3, seed=2, levels=(2, NO_LEVEL, 0))]
    crops = CropSamples(windows)
    assert len(crops) == 7 and [int(c["level"]) for c in crops[5:]] == [2, 0]
    assert crops[6]["agent_id"][int(crops[6]["focal"])] == windows[1]["agent_id"][2]
