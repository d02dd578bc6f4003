"""Every ego policy by name: one `PolicyEntry` line each, building a `Policy` (sim/loop/policy.py).

    policy = build_policy("pdm-closed")            # closed-loop planner config by default
    policy = build_policy("cv-planner", planner_config=planner_config({"max_neighbours": 6}))

Adding a policy is one class (a `Policy`) and one line in `_ENTRIES`. Heavy parts (CasADi
Functions, checkpoints) are built by `build_policy`, never at import.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

from sim.loop.policy import Policy


@dataclass(frozen=True)
class PolicyEntry:
    name: str
    description: str
    #: planner config (None: sim.loop.policies.planner_config()) -> the policy
    build: Callable[[Any], Policy]


def _predictor(kind: str):
    """The predictor of the existing policy spec `kind` (its loader and its missing-checkpoint message)."""
    from sim.loop.policies import build_predictor, get_policy

    return build_predictor(get_policy(kind))


def _closed_loop(config: Any) -> Any:
    from sim.loop.policies import planner_config

    return config if config is not None else planner_config()


def dipp_planner_config(config: Any = None) -> Any:
    """The closed-loop planner config with DIPP's safety selection (closest interactive neighbour
    ahead, its top mode, in the cost); everything else, the planner's own checks included, kept."""
    from planner.config import SAFETY_DIPP_CLOSEST_AHEAD

    return replace(_closed_loop(config), safety_selection=SAFETY_DIPP_CLOSEST_AHEAD)


def _planner(name: str, description: str, kind: str, config_of: Callable[[Any], Any] = _closed_loop) -> PolicyEntry:
    def build(config: Any) -> Policy:
        from sim.loop.planner_policy import PlannerPolicy

        return PlannerPolicy(name, description, _predictor(kind), config_of(config))

    return PolicyEntry(name, description, build)


def _idm(config: Any) -> Policy:
    from sim.loop.idm_policy import IdmPolicy

    return IdmPolicy()


def _oracle(config: Any) -> Policy:
    from sim.loop.oracle import OraclePlannerPolicy

    return OraclePlannerPolicy(planner_config=_closed_loop(config))


def _pdm(config: Any) -> Policy:
    from sim.loop.pdm import PdmClosedPolicy

    return PdmClosedPolicy()


def _pdm_pioformer(config: Any) -> Policy:
    from sim.loop.pdm import PdmClosedPolicy

    return PdmClosedPolicy("pdm-closed-pioformer", PDM_PIOFORMER, scoring_predictor=_predictor("pioformer-planner"))


PDM_PIOFORMER = "PDM-Closed's proposals scored against Pioformer's forecasts (all modes by probability)"

_ENTRIES: tuple[PolicyEntry, ...] = (
    _planner("pioformer-planner", "CasADi planner on Pioformer's forecasts (shipped checkpoint)", "pioformer-planner"),
    _planner("ctn-planner", "CasADi planner on the CTN (stage-1 / HiVT) baseline's forecasts", "ctn-planner"),
    _planner("cv-planner", "CasADi planner on constant-velocity forecasts", "cv-planner"),
    _planner("static-planner", "CasADi planner with neighbours held still; ego initial plan from constant velocity",
             "static-planner"),
    _planner("pioformer-planner-dipp", "pioformer-planner with DIPP's safety selection (closest neighbour ahead, "
             "top mode) in the cost", "pioformer-planner", dipp_planner_config),
    PolicyEntry("oracle-planner", "CasADi planner on privileged forecasts: highway-env rolled forward 3 s", _oracle),
    PolicyEntry("pdm-closed", "PDM-Closed: IDM proposals along the centre line scored with nuPlan's terms "
                "against constant-velocity forecasts", _pdm),
    PolicyEntry("pdm-closed-pioformer", PDM_PIOFORMER, _pdm_pioformer),
    PolicyEntry("idm", "highway-env's own IDM/MOBIL ego along its route", _idm),
)

REGISTRY: dict[str, PolicyEntry] = {e.name: e for e in _ENTRIES}


def build_policy(name: str, planner_config: Any = None) -> Policy:
    """The policy registered as `name`, built (unknown names: ValueError listing the known ones)."""
    entry = REGISTRY.get(name)
    if entry is None:
        raise ValueError(f"unknown policy {name!r}; known policies: {', '.join(REGISTRY)}")
    policy = entry.build(planner_config)
    policy.name, policy.description = entry.name, entry.description
    return policy
