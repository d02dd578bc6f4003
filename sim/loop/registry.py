"""Every ego policy by name: one `PolicyEntry` line each, building a `Policy` (sim/loop/policy.py).

    policy = build_policy("pdm-closed")            # closed-loop planner config by default
    policy = build_policy("cv-planner", planner_config=planner_config({"max_neighbours": 6}))

Adding a policy is one class (a `Policy`) and one line in `_ENTRIES`. The CLI's --policy lists
are parsed and checked here too (`parse_policies`, `check_policies`, `resolve_policies`). Heavy
parts (CasADi Functions, checkpoints) are built by `build_policy`, never at import.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

from sim.errors import ArgumentError
from sim.loop.policy import Policy


@dataclass(frozen=True)
class PolicyEntry:
    name: str
    description: str
    #: planner config (None: sim.loop.policies.planner_config()) -> the policy
    build: Callable[[Any], Policy]
    #: The predictor kinds (sim.loop.policies.PredictorKind) the policy loads; the learned ones are
    #: checked before a run (check_policies: a missing checkpoint fails early).
    predictors: tuple[str, ...] = ()


def _closed_loop(config: Any) -> Any:
    from sim.loop.policies import planner_config

    return config if config is not None else planner_config()


def dipp_planner_config(config: Any = None) -> Any:
    """The closed-loop planner config with DIPP's safety selection (closest interactive neighbour
    ahead, its top mode, in the cost); everything else, the planner's own checks included, kept."""
    from planner.config import SAFETY_DIPP_CLOSEST_AHEAD

    return replace(_closed_loop(config), safety_selection=SAFETY_DIPP_CLOSEST_AHEAD)


def _planner(name: str, description: str, kind: str, config_of: Callable[[Any], Any] = _closed_loop,
             hold_neighbours_still: bool = False) -> PolicyEntry:
    """A PlannerPolicy on the predictor `kind` (sim.loop.policies.build_predictor)."""
    def build(config: Any) -> Policy:
        from sim.loop.planner_policy import PlannerPolicy
        from sim.loop.policies import build_predictor

        return PlannerPolicy(name, description, build_predictor(kind, hold_neighbours_still), config_of(config))

    return PolicyEntry(name, description, build, (kind,))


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
    from sim.loop.policies import build_predictor

    return PdmClosedPolicy("pdm-closed-pioformer", PDM_PIOFORMER, scoring_predictor=build_predictor("pioformer"))


PDM_PIOFORMER = "PDM-Closed's proposals scored against Pioformer's forecasts (all modes by probability)"

_ENTRIES: tuple[PolicyEntry, ...] = (
    _planner("pioformer-planner", "CasADi planner on Pioformer's forecasts (shipped checkpoint)", "pioformer"),
    _planner("ctn-planner", "CasADi planner on the CTN (stage-1 / HiVT) baseline's forecasts", "ctn"),
    _planner("cv-planner", "CasADi planner on constant-velocity forecasts", "cv"),
    _planner("static-planner", "CasADi planner with neighbours held still; ego initial plan from constant velocity",
             "cv", hold_neighbours_still=True),
    _planner("pioformer-planner-dipp", "pioformer-planner with DIPP's safety selection (closest neighbour ahead, "
             "top mode) in the cost", "pioformer", dipp_planner_config),
    PolicyEntry("oracle-planner", "CasADi planner on privileged forecasts: highway-env rolled forward 3 s", _oracle),
    PolicyEntry("pdm-closed", "PDM-Closed: IDM proposals along the centre line scored with nuPlan's terms "
                "against constant-velocity forecasts", _pdm),
    PolicyEntry("pdm-closed-pioformer", PDM_PIOFORMER, _pdm_pioformer, ("pioformer",)),
    PolicyEntry("idm", "highway-env's own IDM/MOBIL ego along its route", _idm),
)

REGISTRY: dict[str, PolicyEntry] = {e.name: e for e in _ENTRIES}
POLICY_NAMES: tuple[str, ...] = tuple(REGISTRY)


def policy_entry(name: str) -> PolicyEntry:
    """The registry line of `name` (unknown names: ValueError listing the known ones)."""
    entry = REGISTRY.get(name)
    if entry is None:
        raise ArgumentError(f"unknown policy {name!r}; known policies: {', '.join(POLICY_NAMES)}")
    return entry


def build_policy(name: str, planner_config: Any = None) -> Policy:
    """The policy registered as `name`, built (unknown names: ValueError listing the known ones)."""
    entry = policy_entry(name)
    policy = entry.build(planner_config)
    policy.name, policy.description = entry.name, entry.description
    return policy


#: What `pioformer run` runs with no --policy, and its fallback while no checkpoint ships.
RUN_POLICIES: tuple[str, ...] = ("pioformer-planner", "idm")
FALLBACK_POLICIES: tuple[str, ...] = ("cv-planner", "idm")


def parse_policies(spec: str | None, default: tuple[str, ...] = RUN_POLICIES) -> list[PolicyEntry]:
    """A comma-separated list of policy names (None/empty: `default`, "all": every registered one), each checked."""
    if spec is None or not spec.strip():
        return [policy_entry(n) for n in default]
    if spec.strip() == "all":
        return list(REGISTRY.values())
    names = [n.strip() for n in spec.split(",") if n.strip()]
    out = [policy_entry(n) for n in names]
    if len({p.name for p in out}) != len(out):
        raise ArgumentError(f"--policy lists a policy twice: {spec!r}")
    return out


def check_policies(policies: Sequence[PolicyEntry]) -> None:
    """Fail early, in the main process, if a policy's learned predictor cannot be built (missing checkpoint)."""
    from sim.loop.policies import LEARNED_PREDICTORS, build_predictor

    for kind in dict.fromkeys(k for entry in policies for k in entry.predictors):
        if kind in LEARNED_PREDICTORS:
            build_predictor(kind)


def resolve_policies(spec: str | None) -> list[PolicyEntry]:
    """The policies to run; with no --policy, RUN_POLICIES, or FALLBACK_POLICIES while no
    checkpoint ships (said loudly on stderr)."""
    policies = parse_policies(spec)
    if spec is None:
        try:
            check_policies(policies)
        except FileNotFoundError as exc:
            print(f"WARNING: {exc}\nWARNING: running {', '.join(FALLBACK_POLICIES)} instead of the default "
                  f"{','.join(RUN_POLICIES)}", file=sys.stderr)
            policies = parse_policies(",".join(FALLBACK_POLICIES))
    else:
        check_policies(policies)
    return policies
