"""The rule-based policies: `idm`, highway-env's own IDM/MOBIL ego along its route, behind the policy seam.

The ego stays the `IDMVehicle` the loop made it for the history (`SceneEnv.make_ego_idm`); the
decision has no control, so the loop calls `env.step(None)` and the road drives the ego. The
loop logs the control the ego then applied (`env.ego.action`: acceleration, steering).
"""
from __future__ import annotations

from sim.loop.policy import Decision, Observation, Policy, PolicyContext


class IdmPolicy(Policy):
    """highway-env drives the ego (its IDM for the speed, MOBIL for lane changes); the policy only checks that it can."""

    drives_ego = False

    def reset(self, context: PolicyContext) -> None:
        if context.route is None:
            raise ValueError("IdmPolicy.reset: the context has no route; build it with context_from_env(env, route)")

    def act(self, observation: Observation) -> Decision:
        if not observation.env.ego_is_idm:
            raise RuntimeError("the idm policy needs the ego on highway-env's IDM (SceneEnv.make_ego_idm)")
        return Decision(control=None)
