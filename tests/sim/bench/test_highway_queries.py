"""sim/bench/highway_queries.py: both query modes drive the same episode, and the bench says so."""
import numpy as np

from scenarios import get_scenario
from sim.bench.highway_queries import bench_scene, episode_arrays, same_arrays
from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode
from sim.loop.policies.registry import build_policy


def test_pruned_queries_log_the_same_episode_as_highway_envs():
    policy = build_policy("idm")
    logs = [run_episode(get_scenario("intersection-dense"), policy, 7,
                        EpisodeConfig(max_steps=TAKEOVER_STEP + 15, pruned_queries=pruned)) for pruned in (False, True)]
    a, b = (episode_arrays(log) for log in logs)
    assert same_arrays(a, b)
    assert not any(k.startswith("time") for k in a) and "state" in a


def test_same_arrays_sees_a_difference():
    a = {"state": np.zeros((3, 2)), "x": np.array([np.nan, 1.0])}
    assert same_arrays(a, {k: v.copy() for k, v in a.items()})
    b = {"state": np.zeros((3, 2)), "x": np.array([np.nan, 1.5])}
    assert not same_arrays(a, b) and not same_arrays(a, {"state": a["state"]})


def test_bench_scene_reports_both_modes():
    result = bench_scene(get_scenario("roundabout"), build_policy("idm"), steps=3, repeats=1, seed=5)
    assert set(result["median_s"]) == {"highway_env", "pruned"} and result["same_logs"] is True
    assert result["pruned_over_highway_env"] > 0
