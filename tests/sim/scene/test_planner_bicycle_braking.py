"""The planner's bicycle (planner/dynamics.py) equals the simulator on a braking-to-stop case:
our scenes clamp every speed at 0, so the planner's model must too."""
import numpy as np

from planner.dynamics import rollout
from scenarios import get_scenario
from sim.scene.env import SceneEnv

STEPS = 30
START_SPEED = 6.0  # [m/s]: full braking (-5 m/s^2) stops after 1.2 s, the rest would reverse
STEERING = 0.05  # [rad]: a slight curve, so heading and both coordinates are compared


def test_planner_bicycle_equals_simulator_braking_to_stop():
    env = SceneEnv(get_scenario("highway"), seed=0)
    env.reset()
    env.make_ego_controlled()
    ego = env.ego
    env.road.vehicles[:] = [ego]
    ego.speed = START_SPEED
    bounds = env.control_bounds()
    a_min = bounds.acceleration_range[0]
    controls = np.tile([a_min, STEERING], (STEPS, 1))
    state0 = np.array([*ego.position, ego.heading, ego.speed], float)
    sim = []
    for a, delta in controls:
        env.step(bounds.to_normalised(a, delta))
        sim.append([*ego.position, ego.heading, ego.speed])
    sim = np.array(sim)
    assert sim[:, 3].min() == 0.0 and env.speed_clamp_events > 0  # the case really stops
    ours = rollout(state0, controls, env.dt, float(ego.LENGTH))
    np.testing.assert_allclose(ours[:, :2], sim[:, :2], atol=1e-6, rtol=0)
    np.testing.assert_allclose(ours[:, 2:], sim[:, 2:], atol=1e-9, rtol=0)
