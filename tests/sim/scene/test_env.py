"""sim/scene/env.py on the real highway-env: ids, history, ego switching, process-state guard."""
import numpy as np
import pytest

from scenarios import SCENARIOS, get_scenario
from sim.scene.env import ID_ATTR, PRISTINE_CONSTANTS, ClassConstantGuard, SceneEnv

ALL = list(SCENARIOS)


def _truth_rollout(name, seed, steps, idm=True):
    env = SceneEnv(get_scenario(name), seed)
    env.reset()
    if idm:
        env.make_ego_idm()
    truth = {}

    def grab():
        for v in env.road.vehicles:
            truth[(env.step_index, getattr(v, ID_ATTR))] = (v.position.copy(), float(v.heading), float(v.speed))

    grab()
    for _ in range(steps):
        env.step(None)
        grab()
    return env, truth


@pytest.mark.parametrize("name", ALL)
def test_history_matches_simulator(name):
    env, truth = _truth_rollout(name, seed=2, steps=25)
    h = env.history
    assert h.num_steps == 26
    for t in range(h.num_steps):
        present = {vid for (tt, vid) in truth if tt == t}
        assert set(np.flatnonzero(h.valid[t, : h.num_vehicles])) == present
        for vid in present:
            pos, heading, speed = truth[(t, vid)]
            assert np.allclose(h.pos[t, vid], pos, atol=0, rtol=0)
            assert h.heading[t, vid] == heading and h.speed[t, vid] == speed
    env.close()


@pytest.mark.parametrize("name", ALL)
def test_ids_stable_and_ego_keeps_id(name):
    env = SceneEnv(get_scenario(name), 1)
    env.reset()
    ids = [getattr(v, ID_ATTR) for v in env.road.vehicles]
    assert len(set(ids)) == len(ids) and sorted(ids) == list(range(len(ids)))
    ego_id = env.ego_id
    env.make_ego_idm()
    from highway_env.vehicle.behavior import IDMVehicle

    assert isinstance(env.ego, IDMVehicle) and env.ego_is_idm and env.ego_id == ego_id
    assert env.ego in env.road.vehicles and env.ego is env.env.controlled_vehicles[0]
    if SCENARIOS[name].route.destination is not None:
        assert env.ego.route[-1][1] == SCENARIOS[name].route.destination
    for _ in range(5):
        env.step(None)
    env.make_ego_controlled()
    assert not env.ego_is_idm and env.ego_id == ego_id
    env.step(np.zeros(2))
    assert env.history.valid[env.step_index, ego_id] and env.history.is_ego[env.step_index, ego_id]
    env.close()


def test_step_with_action_on_idm_ego_is_refused():
    env = SceneEnv(get_scenario("highway"), 0)
    env.reset()
    env.make_ego_idm()
    with pytest.raises(ValueError, match="IDMVehicle"):
        env.step(np.zeros(2))


def test_control_bounds_and_normalised_action():
    env = SceneEnv(get_scenario("highway"), 0)
    env.reset()
    b = env.control_bounds()
    assert b.acceleration_range == (-5.0, 5.0)
    assert b.steering_range == pytest.approx((-np.pi / 4, np.pi / 4))
    for a, d in [(0.0, 0.0), (2.0, 0.1), (-4.0, -0.3)]:
        assert b.to_physical(b.to_normalised(a, d)) == pytest.approx((a, d))
    v0 = env.ego.speed
    env.step(b.to_normalised(2.0, 0.0))
    assert env.ego.speed == pytest.approx(v0 + 2.0 * 0.1)


def test_same_seed_same_rollout_different_seed_differs():
    a, _ = _truth_rollout("merge", 4, 20)
    b, _ = _truth_rollout("merge", 4, 20)
    c, _ = _truth_rollout("merge", 5, 20)
    n = a.history.num_vehicles
    assert b.history.num_vehicles == n
    assert np.array_equal(a.history.pos[:21, :n], b.history.pos[:21, :n])
    m = min(n, c.history.num_vehicles)
    assert not np.array_equal(a.history.pos[:21, :m], c.history.pos[:21, :m])


def test_intersection_does_not_leak_idm_constants():
    from highway_env.vehicle.behavior import IDMVehicle

    before, _ = _truth_rollout("highway-dense", 3, 40)
    inter, _ = _truth_rollout("intersection", 0, 5)
    # The intersection runs with its own constants, but the process keeps the pristine ones.
    assert inter._constants[IDMVehicle]["DISTANCE_WANTED"] == 7
    assert IDMVehicle.DISTANCE_WANTED == PRISTINE_CONSTANTS[IDMVehicle]["DISTANCE_WANTED"] == 10.0
    after, _ = _truth_rollout("highway-dense", 3, 40)
    n = before.history.num_vehicles
    assert np.array_equal(before.history.pos[:41, :n], after.history.pos[:41, :n])
    # Interleaving steps of two scenes gives each one its own constants.
    inter.step(None)
    assert IDMVehicle.DISTANCE_WANTED == 10.0


def test_guard_removes_constants_added_on_subclasses():
    from highway_env.vehicle.behavior import AggressiveVehicle

    snap = ClassConstantGuard.snapshot()
    AggressiveVehicle.DISTANCE_WANTED = 1.0  # what the intersection does to a custom behaviour class
    ClassConstantGuard.apply(snap)
    assert "DISTANCE_WANTED" not in vars(AggressiveVehicle)


def test_intersection_vehicles_appear_and_vanish_as_invalid():
    env, truth = _truth_rollout("intersection", 1, 60)
    h = env.history
    v = h.valid[: h.num_steps, : h.num_vehicles]
    appeared = np.flatnonzero(~v[0])
    assert appeared.size > 0  # spawned later
    for vid in appeared:
        first = int(np.argmax(v[:, vid]))
        assert not v[:first, vid].any() and np.all(h.pos[:first, vid] == 0)
