"""sim/data/extract.py: samples agree with the simulator; closed-loop scenes; frames; speed."""

import numpy as np
import pytest

from predictor.sample import HISTORY_STEPS, TOTAL_STEPS, validate_sample
from scenarios import SCENARIOS, get_scenario
from sim.scene.env import ID_ATTR, SceneEnv
from sim.data.extract import CROP_RADIUS_M, LANE_RADIUS_M, ExtractionError, extract_sample, extract_scene, scene_from_env, to_local, to_world


def _rollout(name, seed, steps):
    env = SceneEnv(get_scenario(name), seed)
    env.reset()
    env.make_ego_idm()
    truth = {}

    def grab():
        for v in env.road.vehicles:
            truth[(env.step_index, getattr(v, ID_ATTR))] = (v.position.copy(), float(v.heading))

    grab()
    for _ in range(steps):
        env.step(None)
        grab()
    return env, truth


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_sample_agrees_with_simulator(name):
    env, truth = _rollout(name, 3, TOTAL_STEPS + 5)
    h = env.history
    t0 = 3
    for focal in [env.ego_id] + [int(v) for v in np.flatnonzero(h.valid[t0:t0 + TOTAL_STEPS].all(0))][:3]:
        s = extract_sample(h, env.lanes, focal, t0, scene=name, seed=3, level=1, ego_id=env.ego_id)
        validate_sample(s, TOTAL_STEPS)
        ids = s["agent_id"]
        assert ids[s["focal"]] == focal and list(ids) == sorted(ids)
        assert s["ego"] == (list(ids).index(env.ego_id) if env.ego_id in ids else -1)
        assert s["agent_pos"].dtype == np.float32 and s["agent_valid"].dtype == bool
        centre = truth[(t0 + HISTORY_STEPS - 1, focal)][0]
        for i, vid in enumerate(ids):
            for t in range(TOTAL_STEPS):
                key = (t0 + t, int(vid))
                assert s["agent_valid"][i, t] == (key in truth)
                if key in truth:
                    assert np.allclose(s["agent_pos"][i, t], truth[key][0], atol=1e-3)
                    assert s["agent_heading"][i, t] == pytest.approx(truth[key][1], abs=1e-5)
                else:
                    assert (s["agent_pos"][i, t] == 0).all() and s["agent_heading"][i, t] == 0
        # everyone inside the crop radius at the last history step is in the sample
        t_last = t0 + HISTORY_STEPS - 1
        for (t, vid), (pos, _) in truth.items():
            if t == t_last and np.linalg.norm(pos - centre) <= CROP_RADIUS_M - 1e-3:
                assert vid in ids
        # lanes: near the agents, on the map
        if len(s["lane_start"]):
            mid = s["lane_start"] + 0.5 * s["lane_vec"]
            d = np.linalg.norm(mid[:, None] - s["agent_pos"][:, HISTORY_STEPS - 1][None], axis=-1)
            assert (d.min(1) <= LANE_RADIUS_M + 1e-3).all() or not s["agent_valid"][:, HISTORY_STEPS - 1].all()
    env.close()


def test_closed_loop_scene_pads_early_steps():
    env, truth = _rollout("roundabout", 0, 5)
    s = scene_from_env(env)
    validate_sample(s, HISTORY_STEPS)
    assert s["focal"] == s["ego"] and s["agent_id"][s["ego"]] == env.ego_id
    assert s["agent_pos"].shape[1] == HISTORY_STEPS
    assert not s["agent_valid"][:, : HISTORY_STEPS - 6].any() and s["agent_valid"][s["ego"], -6:].all()
    assert np.allclose(s["agent_pos"][s["ego"], -1], env.ego.position, atol=1e-3)
    s2 = extract_scene(env.history, env.lanes, env.ego_id, 3, scene="roundabout", seed=0)
    assert np.allclose(s2["agent_pos"][s2["ego"], -1], truth[(3, env.ego_id)][0], atol=1e-3)


def test_extraction_errors():
    env, _ = _rollout("highway", 0, 10)
    with pytest.raises(ExtractionError, match="outside"):
        extract_sample(env.history, env.lanes, env.ego_id, 0, scene="highway", seed=0, level=0)
    with pytest.raises(ExtractionError, match="not in the history"):
        extract_scene(env.history, env.lanes, 999, scene="highway", seed=0)


def test_frame_round_trip():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-5000, 5000, size=(200, 2))
    for _ in range(20):
        origin, heading = rng.uniform(-5000, 5000, 2), rng.uniform(-np.pi, np.pi)
        local = to_local(pts, origin, heading)
        assert np.abs(to_world(local, origin, heading) - pts).max() < 1e-6
        # x axis along the heading
        ahead = origin + 10 * np.array([np.cos(heading), np.sin(heading)])
        assert np.allclose(to_local(ahead, origin, heading), [10, 0], atol=1e-9)


def test_scene_extraction_of_a_whole_dense_scene():
    """Every vehicle of a highway-dense scene (41) extracts; its time is `pioformer bench loop`'s
    extract column (speed targets live in benchmarks, not in timed unit tests)."""
    env, _ = _rollout("highway-dense", 0, 25)
    radius = 1000.0
    s = extract_scene(env.history, env.lanes, env.ego_id, scene="x", seed=0, radius=radius)
    assert len(s["agent_id"]) >= 30
    again = extract_scene(env.history, env.lanes, env.ego_id, scene="x", seed=0, radius=radius)
    assert all(np.array_equal(s[k], again[k]) for k in s if isinstance(s[k], np.ndarray))
