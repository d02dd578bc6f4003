"""Every ego policy by name: the one place a policy's name and description are defined.

    policy = build_policy("pdm-closed")            # closed-loop planner config by default
    policy = build_policy("cv-planner", planner_config=planner_config({"max_neighbours": 6}))

Adding a policy is a `Policy` class (sim/loop/policy.py) in the module of its family and one
builder here, registered under its name and description:

    @register_policy("my-policy", "what it does, in one line")
    def _my_policy(planner_config):               # the run's planner config, None for the default
        from sim.loop.policies.my_family import MyPolicy
        return MyPolicy()

`build_policy` then sets the built policy's `name` and `description` from the registration, so
the policy class defines neither. Builders import their policy inside the function: importing
the registry loads neither torch, CasADi nor highway-env (reports list the names without them),
and the heavy parts (CasADi Functions, checkpoints) are built by `build_policy`, never at import.
The episode runner's worker processes import this module afresh, so a policy that runs through
`pioformer run` / `pioformer compare` is registered here, at import.

The CLI's --policy lists are parsed and checked here too (`parse_policies`, `check_policies`,
`resolve_policies`).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from sim.errors import ArgumentError
from sim.loop.policy import Policy

#: A policy's builder: the run's planner config (None: the closed loop's, closed_loop_config.planner_config()) -> the policy.
PolicyBuilder = Callable[[Any], Policy]


@dataclass(frozen=True)
class PolicyEntry:
    """One registered policy: its name (the --policy key, in logs and reports), a one-line
    description, its builder and the predictor kinds it loads."""

    name: str
    description: str
    build: PolicyBuilder
    #: The predictor kinds (predictors.PredictorKind) the policy loads; the learned ones are
    #: checked before a run (check_policies: a missing checkpoint fails early).
    predictors: tuple[str, ...] = ()


#: Every registered policy by name, in registration order (the order of --policy all).
REGISTRY: dict[str, PolicyEntry] = {}


def register_policy(name: str, description: str, predictors: tuple[str, ...] = ()) -> Callable[[PolicyBuilder],
                                                                                              PolicyBuilder]:
    """Decorator: registers `build(planner_config) -> Policy` as the policy `name` with `description`
    (and the predictor kinds it loads); returns the builder unchanged.

    ArgumentError if `name` is registered already or is not a lower-case --policy key.
    """
    if not name or name != name.strip().lower() or "," in name or " " in name:
        raise ArgumentError(f"policy name {name!r} must be a lower-case key without spaces or commas, e.g. 'my-policy'")
    if name in REGISTRY:
        raise ArgumentError(f"policy {name!r} is registered already ({REGISTRY[name].description})")

    def register(build: PolicyBuilder) -> PolicyBuilder:
        REGISTRY[name] = PolicyEntry(name, description, build, tuple(predictors))
        return build

    return register


def _planner_policy(name: str, description: str, kind: str, hold_neighbours_still: bool = False,
                    config_of: Callable[[Any], Any] | None = None) -> None:
    """Registers a PlannerPolicy on the predictor `kind` (predictors.build_predictor); `config_of`
    turns the run's planner config into the policy's (default: the closed loop's where None)."""
    @register_policy(name, description, (kind,))
    def build(config: Any) -> Policy:
        from sim.loop.policies.closed_loop_config import planner_config
        from sim.loop.policies.planner_based import PlannerPolicy
        from sim.loop.policies.predictors import build_predictor

        if config_of is not None:
            config = config_of(config)
        return PlannerPolicy(name, description, build_predictor(kind, hold_neighbours_still),
                             config if config is not None else planner_config())


def _dipp_config(config: Any) -> Any:
    from sim.loop.policies.closed_loop_config import dipp_planner_config

    return dipp_planner_config(config)


def _contingency_config(config: Any) -> Any:
    from sim.loop.policies.closed_loop_config import contingency_planner_config

    return contingency_planner_config(config)


_planner_policy("pioformer-planner", "CasADi planner on Pioformer's forecasts (shipped checkpoint)", "pioformer")
_planner_policy("ctn-planner", "CasADi planner on the CTN (stage-1 / HiVT) baseline's forecasts", "ctn")
_planner_policy("cv-planner", "CasADi planner on constant-velocity forecasts", "cv")
_planner_policy("static-planner", "CasADi planner with neighbours held still; ego initial plan from constant velocity",
                "cv", hold_neighbours_still=True)
_planner_policy("pioformer-planner-dipp", "pioformer-planner with DIPP's safety selection (closest neighbour ahead, "
                "top mode) in the cost", "pioformer", config_of=_dipp_config)
_planner_policy("pioformer-contingency", "pioformer-planner with the planner in contingency mode: a shared first "
                "second, then one branch per probable joint mode of the neighbours whose modes ask different "
                "things of the ego",
                "pioformer", config_of=_contingency_config)
_planner_policy("ctn-contingency", "ctn-planner with the planner in contingency mode", "ctn",
                config_of=_contingency_config)


@register_policy("oracle-planner", "CasADi planner on privileged forecasts: highway-env rolled forward 3 s")
def _oracle(config: Any) -> Policy:
    from sim.loop.policies.closed_loop_config import planner_config
    from sim.loop.policies.oracle import OraclePlannerPolicy

    return OraclePlannerPolicy(planner_config=config if config is not None else planner_config())


@register_policy("oracle-in-modes", "contingency planner on Pioformer's modes, the one nearest highway-env's roll-out "
                 "(by ADE) replaced by it, probabilities unchanged", ("pioformer",))
def _oracle_in_modes(config: Any) -> Policy:
    from sim.loop.policies.oracle_in_modes import OracleInModesPolicy
    from sim.loop.policies.predictors import build_predictor

    return OracleInModesPolicy(build_predictor("pioformer"), planner_config=_contingency_config(config))


@register_policy("pdm-closed", "PDM-Closed as published: 15 IDM proposals (centre line and +-1 m) tracked by "
                 "an LQR, scored with its terms against constant-velocity forecasts")
def _pdm(config: Any) -> Policy:
    from sim.loop.policies.pdm_closed.policy import PdmClosedPolicy

    return PdmClosedPolicy()


@register_policy("pdm-closed-pioformer", "PDM-Closed's proposals scored against Pioformer's forecasts "
                 "(all modes by probability)", ("pioformer",))
def _pdm_pioformer(config: Any) -> Policy:
    from sim.loop.policies.pdm_closed.policy import PdmClosedPolicy
    from sim.loop.policies.predictors import build_predictor

    return PdmClosedPolicy(scoring_predictor=build_predictor("pioformer"))


@register_policy("idm", "highway-env's own IDM/MOBIL ego along its route")
def _idm(config: Any) -> Policy:
    from sim.loop.policies.rule_based import IdmPolicy

    return IdmPolicy()


#: The built-in policies' names, in registration order (policy_names(): with any registered since).
POLICY_NAMES: tuple[str, ...] = tuple(REGISTRY)


def policy_names() -> tuple[str, ...]:
    """Every registered policy's name, in registration order."""
    return tuple(REGISTRY)


def policy_entry(name: str) -> PolicyEntry:
    """The registry line of `name` (unknown names: ArgumentError, a ValueError, listing the known ones)."""
    entry = REGISTRY.get(name)
    if entry is None:
        raise ArgumentError(f"unknown policy {name!r}; known policies: {', '.join(REGISTRY)}")
    return entry


def build_policy(name: str, planner_config: Any = None) -> Policy:
    """The policy registered as `name`, built, with the registry's name and description (unknown
    names: ArgumentError listing the known ones)."""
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
    from sim.loop.policies.predictors import LEARNED_PREDICTORS, build_predictor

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
