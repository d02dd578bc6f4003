"""The policy registry, and the policies driving highway-env through `Policy.act`."""
from dataclasses import replace

import numpy as np
import pytest

from planner.config import SAFETY_ALL_MODES, SAFETY_DIPP_CLOSEST_AHEAD
from scenarios import get_scenario
from sim.errors import PlannerOverrideError
from sim.loop.policies.closed_loop_config import dipp_planner_config, planner_config
from sim.loop.policy import Policy
from sim.loop.policies import registry
from sim.loop.policies.registry import POLICY_NAMES, REGISTRY, build_policy, register_policy
from tests.sim.loop.policy_driver import drive

#: Every registered policy with its description (what runs, logs and reports show).
POLICIES = {
    "pioformer-planner": "CasADi planner on Pioformer's forecasts (shipped checkpoint)",
    "ctn-planner": "CasADi planner on the CTN (stage-1 / HiVT) baseline's forecasts",
    "cv-planner": "CasADi planner on constant-velocity forecasts",
    "static-planner": "CasADi planner with neighbours held still; ego initial plan from constant velocity",
    "pioformer-planner-dipp": "pioformer-planner with DIPP's safety selection (closest neighbour ahead, top mode) "
                              "in the cost",
    "pioformer-contingency": "pioformer-planner with the planner in contingency mode: a shared first second, "
                             "then one branch per probable joint mode of the neighbours whose modes ask different "
                             "things of the ego",
    "ctn-contingency": "ctn-planner with the planner in contingency mode",
    "oracle-planner": "CasADi planner on privileged forecasts: highway-env rolled forward 3 s",
    "oracle-in-modes": "contingency planner on Pioformer's modes, the one nearest highway-env's roll-out (by ADE) "
                       "replaced by it, probabilities unchanged",
    "pdm-closed": "PDM-Closed as published: 15 IDM proposals (centre line and +-1 m) tracked by an LQR, "
                  "scored with its terms against constant-velocity forecasts",
    "pdm-closed-pioformer": "PDM-Closed's proposals scored against Pioformer's forecasts (all modes by probability)",
    "idm": "highway-env's own IDM/MOBIL ego along its route",
}


def test_registry_has_every_policy_once_with_its_description():
    assert list(REGISTRY) == list(POLICIES) == list(POLICY_NAMES)
    for name, description in POLICIES.items():
        assert REGISTRY[name].description == description
    with pytest.raises(ValueError) as info:
        build_policy("warp-drive")
    assert "warp-drive" in str(info.value) and all(n in str(info.value) for n in REGISTRY)


def test_a_registered_builder_is_built_by_name_with_the_registry_s_name_and_description(monkeypatch):
    from sim.loop.policies.rule_based import IdmPolicy

    monkeypatch.setattr(registry, "REGISTRY", dict(REGISTRY))  # this test's registrations stay here

    @register_policy("idm-again", "the idm policy under another name")
    def build(planner_config):
        return IdmPolicy()

    policy = registry.build_policy("idm-again")
    assert isinstance(policy, IdmPolicy) and not policy.drives_ego
    assert (policy.name, policy.description) == ("idm-again", "the idm policy under another name")
    assert policy.metadata()["policy_description"] == "the idm policy under another name"
    assert registry.policy_names()[-1] == "idm-again" and "idm-again" not in POLICY_NAMES
    with pytest.raises(ValueError, match="registered already"):
        register_policy("idm-again", "twice")
    with pytest.raises(ValueError, match="lower-case key"):
        register_policy("My Policy", "spaces and capitals")


def test_dipp_config_changes_only_the_safety_selection():
    base = planner_config()
    dipp = dipp_planner_config()
    assert base.safety_selection == SAFETY_ALL_MODES and dipp.safety_selection == SAFETY_DIPP_CLOSEST_AHEAD
    assert replace(dipp, safety_selection=SAFETY_ALL_MODES) == base


def test_idm_policy_leaves_the_ego_to_highway_env():
    policy = build_policy("idm")
    assert isinstance(policy, Policy) and not policy.drives_ego
    result = drive(get_scenario("highway"), 100001, policy, 5)
    assert result.env.ego_is_idm and all(d.control is None for d in result.decisions)


def _check_planner_decisions(result, modes: int) -> None:
    for d in result.decisions:
        assert d.control.shape == (2,) and np.all(np.isfinite(d.control))
        assert d.plan_states.shape == (30, 4) and d.prediction.traj.shape[1:] == (modes, 30, 2)
        assert set(d.timings) == {"extract", "predict", "plan"}


def test_oracle_planner_drives_on_one_certain_mode_per_agent():
    policy = build_policy("oracle-planner")
    result = drive(get_scenario("highway"), 100001, policy, 4)
    _check_planner_decisions(result, modes=1)
    d = result.decisions[-1]
    np.testing.assert_array_equal(d.prediction.probs[d.prediction.predicted], 1.0)
    assert policy.metadata()["oracle_config"]["reforecast_every"] >= 1


@pytest.mark.slow  # its own planner problems (seconds); DIPP's selection: tests/planner/test_planner.py
def test_pioformer_planner_dipp_plans_with_dipps_selection():
    policy = build_policy("pioformer-planner-dipp")
    assert policy.planner.config.safety_selection == SAFETY_DIPP_CLOSEST_AHEAD
    result = drive(get_scenario("highway"), 100001, policy, 3)
    _check_planner_decisions(result, modes=6)
    assert policy.metadata()["checkpoint_sha256"]


def test_pdm_closed_pioformer_scores_the_predictors_modes():
    policy = build_policy("pdm-closed-pioformer")
    result = drive(get_scenario("intersection"), 100001, policy, 3)
    for d in result.decisions:
        assert d.prediction.traj.shape[1] == 6 and np.all(np.isfinite(d.control))
        assert d.info["scores"].total.shape == (15,)


def test_policy_driver_drives_as_run_episode():
    """The test driver (tests/sim/loop/policy_driver.py) is the episode loop: cv-planner through it
    applies the controls run_episode applies, on the same seed."""
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode

    steps = 8
    scenario = get_scenario("highway")
    log = run_episode(scenario, build_policy("cv-planner"), 100002,
                      EpisodeConfig(max_steps=TAKEOVER_STEP + steps))
    result = drive(scenario, 100002, build_policy("cv-planner"), steps)
    applied = np.array([d.control for d in result.decisions])
    np.testing.assert_allclose(log["ego_control"][TAKEOVER_STEP:TAKEOVER_STEP + steps], applied, atol=1e-5)
    ego_xy = result.env.history.positions(result.env.ego_id)
    np.testing.assert_allclose(log["state"][:, log.ego, :2], ego_xy[:log.num_steps], atol=1e-3)


def test_the_starts_can_be_overridden_by_name_and_bad_names_are_refused():
    """--planner-config '{"starts": [...]}': a list of names (any length), checked by PlannerConfig."""
    assert planner_config({"starts": ["warm", "initial"]}).starts == ("warm", "initial")
    with pytest.raises(PlannerOverrideError, match="starts is \\[1\\]; expected a list of names"):
        planner_config({"starts": [1]})
    with pytest.raises(PlannerOverrideError, match="starts"):
        planner_config({"starts": ["warm", "magic"]})
    assert planner_config().conflicts.mode_probability_threshold == 0.15  # the closed loop's, tuned
