"""No reversing: every vehicle of our scenes has v <- max(0, v + a dt), counted, scoped
to our environments; highway-env itself keeps its own behaviour for other code."""
import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.road import Road

from scenarios import SCENARIOS, get_scenario
from sim.scene.env import SceneEnv, rollout_idm

ALL = list(SCENARIOS)
#: Default run: short rollouts, one seed; the slow test runs every scenario's full length.
SHORT_STEPS = 40
SLOW_SEEDS = range(5)
FULL_BRAKE = -1.0  # normalised action: highway-env's -5 m/s^2


def _min_logged_speed(env):
    h = env.history
    valid = h.valid[: h.num_steps, : h.num_vehicles]
    return float(h.speed[: h.num_steps, : h.num_vehicles][valid].min())


@pytest.mark.parametrize("name", ALL)
def test_no_logged_speed_below_zero_short(name, record_property):
    env = rollout_idm(get_scenario(name), seed=0, steps=SHORT_STEPS)
    record_property("speed_clamps", env.speed_clamp_events)
    assert _min_logged_speed(env) >= 0.0
    assert env.speed_clamped_vehicles <= env.speed_clamp_events


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_no_logged_speed_below_zero_long(name, record_property, capsys):
    clamps = []
    for seed in SLOW_SEEDS:
        env = rollout_idm(get_scenario(name), seed=seed)
        assert _min_logged_speed(env) >= 0.0, (name, seed)
        clamps.append((env.speed_clamp_events, env.speed_clamped_vehicles))
    record_property("speed_clamps_per_seed", clamps)
    with capsys.disabled():
        print(f"\n{name}: speed clamps (events, vehicles) per seed {list(SLOW_SEEDS)}: {clamps}")


def test_braking_ego_stops_at_zero_and_counts_once_per_step():
    """The controlled ego brakes fully from 3 m/s: v = max(0, v - 0.5) each step, the position
    moves with the old speed, and every step that would have reversed is one clamp event."""
    env = SceneEnv(get_scenario("highway"), seed=0)
    env.reset()
    env.make_ego_controlled()
    ego = env.ego
    env.road.vehicles[:] = [ego]  # nothing else to clamp or hit
    ego.speed = 3.0
    x, v = float(ego.position[0]), 3.0
    heading = float(ego.heading)
    for _ in range(12):
        env.step(np.array([FULL_BRAKE, 0.0]))
        x += v * np.cos(heading) * env.dt
        v = max(0.0, v - 5.0 * env.dt)
        assert ego.speed == pytest.approx(v, abs=1e-12) and ego.speed >= 0.0
        assert float(ego.position[0]) == pytest.approx(x, abs=1e-9)
    # 3.0 -> 0.0 in 6 steps, exactly; the next 6 steps would each have gone to -0.5.
    assert env.speed_clamp_events == 6 and env.speed_clamped_vehicles == 1


def test_clamp_is_scoped_to_our_envs():
    """highway-env's classes are untouched: a plain highway-env env still reverses."""
    original_step = Road.step
    SceneEnv(get_scenario("intersection"), seed=0).reset()
    assert Road.step is original_step
    env = gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, "simulation_frequency": 10,
                                         "policy_frequency": 10, "vehicles_count": 1, "duration": 100})
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    env.unwrapped.road.vehicles = [ego]
    ego.speed = 1.0
    for _ in range(5):
        env.step(np.array([FULL_BRAKE, 0.0]))
    env.close()
    assert ego.speed < 0.0  # highway-env's own MIN_SPEED (-40 m/s) still applies outside our scenes


def test_behaviour_mix_is_seeded_and_mixes_drivers():
    sc = get_scenario("highway-cutin")
    kinds = []
    for _ in range(2):
        env = SceneEnv(sc, seed=5)
        env.reset()
        kinds.append([type(v).__name__ for v in env.road.vehicles if v is not env.ego])
    assert kinds[0] == kinds[1]
    counts = {k: kinds[0].count(k) for k in set(kinds[0])}
    assert {"AggressiveVehicle", "DefensiveVehicle", "IDMVehicle"} <= set(counts)
    # every vehicle keeps one id and the history holds them all
    assert env.history.num_vehicles == len(env.road.vehicles)
