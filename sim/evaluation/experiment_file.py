"""The experiment file: which policies a comparison is about and what it is judged against (TOML).

`pioformer compare` and `pioformer report` read one with `--experiment FILE`; without it they read
the file shipped with the package (sim/evaluation/experiments/default.toml). The format:

    [policies]
    primary = "pioformer-planner"            # the policy the run is about; the targets are its own
    opponents = ["cv-planner", "pdm-closed"]  # its primary comparisons (Holm-corrected per scene)
    reference = "idm"                        # the baseline of every policy's paired difference

    [progress]
    reference = "free-flow"                  # the CLS progress reference (PROGRESS_REFERENCES): the
                                             # free-flow progress along the route at the lanes'
                                             # speed limits (sim/evaluation/progress_reference.py)

    [headroom]
    floor = "cv-planner"                     # headroom captured = (floor - policy) / (floor - ceiling)
    ceiling = "oracle-planner"

    [[targets]]                              # optional, any number, judged in this order
    metric = "at_fault_collision"            # see TARGET_METRICS
    scope = "scene"                          # "scene" or "level": per scenario or per interaction level
    where = ["highway", "merge"]             # optional: only these scenes / levels (default: every one)
    comparison = "<="                        # "<=" (a maximum) or ">=" (a minimum)
    threshold = 0.0                          # rates and headroom as fractions, CLS differences x1 (not x100)
    label = "0 at-fault collisions"          # optional; a format string over {threshold}, {versus}, {title}
    versus = "pdm-closed"                    # paired-difference metrics only: the other policy

    [[before_after.targets]]                 # optional: what `pioformer before-after` judges per half
    metric = "ego_collision"
    comparison = "<="
    threshold = 0.0
    thresholds = { intersection = 0.05 }     # optional per-scene thresholds overriding `threshold`

Every policy named must be registered (sim.loop.policies.registry), every metric one of TARGET_METRICS (or
BEFORE_AFTER_METRICS), every `where` entry a catalogue scene or interaction level; anything else
fails with ExperimentFileError naming the entry and the known names. A verdict is *confirmed* (the
95 % interval's far end meets the threshold), *met* (the point estimate does) or *missed*.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 reads TOML with the tomli backport
    import tomli as tomllib

from scenarios import SCENARIOS, InteractionLevel
from sim.errors import SimInputError
from sim.evaluation.progress_reference import FREE_FLOW


class ExperimentFileError(SimInputError):
    """An experiment file that cannot be read or names what does not exist."""


@dataclass(frozen=True)
class TargetMetric:
    """What a target's metric measures: `kind` picks how it is estimated, `title` names it in labels."""

    title: str
    #: "rate": share of the policy's episodes (Wilson interval); "paired_difference": policy - versus
    #: paired by seed (bootstrap interval); "headroom": headroom captured (bootstrap interval);
    #: "count": number of collisions of some types (no interval); "progress_ratio": mean progress over
    #: the reference's on the same seeds (bootstrap interval).
    kind: str
    #: The episode row's field (for headroom: the field whose headroom is captured).
    field: str


#: The metrics `pioformer compare` and `pioformer report` judge targets on.
TARGET_METRICS: dict[str, TargetMetric] = {
    "at_fault_collision": TargetMetric("at-fault collisions", "rate", "at_fault_collision"),
    "ego_collision": TargetMetric("ego collisions", "rate", "ego_collision"),
    "comfortable": TargetMetric("comfort", "rate", "comfortable"),
    "cls": TargetMetric("CLS", "paired_difference", "cls"),
    "headroom.ego_collision": TargetMetric("headroom captured (ego_collision)", "headroom", "ego_collision"),
    "headroom.progress_m": TargetMetric("headroom captured (progress_m)", "headroom", "progress_m"),
}
#: The metrics `pioformer before-after` judges on each half (one policy, one scene at a time).
BEFORE_AFTER_METRICS: dict[str, TargetMetric] = {
    "ego_collision": TargetMetric("ego collisions", "rate", "ego_collision"),
    "at_fault_collision": TargetMetric("at-fault collisions", "rate", "at_fault_collision"),
    "comfortable": TargetMetric("comfort", "rate", "comfortable"),
    "moving_into_collision": TargetMetric("collisions moving into a car", "count", "moving_into_collision"),
    "progress_of_reference": TargetMetric("progress", "progress_ratio", "progress_m"),
}
COMPARISONS = ("<=", ">=")
SCOPES = {"scene": "scenario", "level": "level"}
LEVELS = tuple(level.label for level in InteractionLevel)
#: The default label of each metric kind (format fields: title, comparison, threshold, versus).
DEFAULT_LABELS = {
    "rate": "{title} {comparison} {threshold:.0%}",
    "headroom": "{title} {comparison} {threshold:.0%}",
    "paired_difference": "{title} {comparison} {versus}'s (paired difference)",
    "count": "{title} {comparison} {threshold:.0f}",
    "progress_ratio": "{title} {comparison} {threshold:.0%} of {reference}'s",
}
DEFAULT_FILE = "default.toml"
#: What CLS progress can be measured against (`[progress] reference`; FREE_FLOW when absent).
PROGRESS_REFERENCES = (FREE_FLOW,)


@dataclass(frozen=True)
class Target:
    """One target of the primary policy: `metric` compared (`comparison`) with `threshold` in each
    group of `scope` (scene or level) named in `where` (every group when empty)."""

    metric: str
    scope: str
    comparison: str
    threshold: float
    where: tuple[str, ...] = ()
    versus: str | None = None
    label: str | None = None
    #: Per-group thresholds overriding `threshold` (group name -> threshold).
    thresholds: Mapping[str, float] = field(default_factory=dict)

    @property
    def at_least(self) -> bool:
        return self.comparison == ">="

    @property
    def group_key(self) -> str:
        """The row field the scope groups by: scenario or level."""
        return SCOPES[self.scope]

    def applies_to(self, group: str) -> bool:
        return not self.where or group in self.where

    def threshold_for(self, group: str) -> float:
        return float(self.thresholds.get(group, self.threshold))

    def describe(self, metrics: Mapping[str, TargetMetric], group: str, reference: str = "") -> str:
        """The target's label for one group (its `label` template, else its kind's default)."""
        metric = metrics[self.metric]
        template = self.label if self.label is not None else DEFAULT_LABELS[metric.kind]
        return template.format(title=metric.title, comparison=self.comparison, threshold=self.threshold_for(group),
                               versus=self.versus or "", reference=reference)


@dataclass(frozen=True)
class Experiment:
    """The policies a comparison is about and its targets (see the module docstring for the file)."""

    primary: str
    opponents: tuple[str, ...]
    reference: str
    floor: str
    ceiling: str
    targets: tuple[Target, ...] = ()
    before_after_targets: tuple[Target, ...] = ()
    #: What CLS progress is measured against (PROGRESS_REFERENCES).
    progress_reference: str = FREE_FLOW
    #: Where it was read from (for messages).
    source: str = ""

    @property
    def policies(self) -> tuple[str, ...]:
        """The policies `pioformer compare` runs with no --policies: primary, opponents, reference."""
        return tuple(dict.fromkeys((self.primary, *self.opponents, self.reference)))


def _fail(source: str, entry: str, message: str) -> ExperimentFileError:
    return ExperimentFileError(f"{source}: {entry}: {message}")


def _known(name: str, known: Sequence[str], source: str, entry: str, what: str) -> str:
    if name not in known:
        raise _fail(source, entry, f"unknown {what} {name!r}; known: {', '.join(known)}")
    return name


def _table(data: Mapping[str, Any], key: str, source: str) -> Mapping[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise _fail(source, f"[{key}]", "must be a table")
    return value


def _string(table: Mapping[str, Any], key: str, source: str, entry: str) -> str:
    value = table.get(key)
    if not isinstance(value, str):
        raise _fail(source, f"{entry}.{key}", "missing or not a string")
    return value


def _parse_target(raw: Any, entry: str, metrics: Mapping[str, TargetMetric], policies: Sequence[str],
                  source: str, scene_only: bool) -> Target:
    if not isinstance(raw, Mapping):
        raise _fail(source, entry, "must be a table")
    allowed = {"metric", "scope", "where", "comparison", "threshold", "thresholds", "versus", "label"}
    if extra := sorted(set(raw) - allowed):
        raise _fail(source, entry, f"unknown key {extra[0]!r}; known: {', '.join(sorted(allowed))}")
    metric = _known(_string(raw, "metric", source, entry), tuple(metrics), source, f"{entry}.metric", "metric")
    scope = raw.get("scope", "scene")
    _known(scope, ("scene",) if scene_only else tuple(SCOPES), source, f"{entry}.scope", "scope")
    comparison = _known(_string(raw, "comparison", source, entry), COMPARISONS, source, f"{entry}.comparison",
                        "comparison")
    threshold = raw.get("threshold")
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)):
        raise _fail(source, f"{entry}.threshold", "missing or not a number")
    groups = tuple(SCENARIOS) if scope == "scene" else LEVELS
    where = raw.get("where", [])
    if not isinstance(where, list):
        raise _fail(source, f"{entry}.where", "must be a list")
    for name in where:
        _known(name, groups, source, f"{entry}.where", scope)
    thresholds = raw.get("thresholds", {})
    for name, value in thresholds.items():
        _known(name, groups, source, f"{entry}.thresholds", scope)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(source, f"{entry}.thresholds.{name}", "not a number")
    versus = raw.get("versus")
    if metrics[metric].kind == "paired_difference":
        _known(_string(raw, "versus", source, entry), policies, source, f"{entry}.versus", "policy")
    elif versus is not None:
        raise _fail(source, f"{entry}.versus", f"only paired-difference metrics take one ({metric!r} does not)")
    label = raw.get("label")
    if label is not None and not isinstance(label, str):
        raise _fail(source, f"{entry}.label", "not a string")
    return Target(metric=metric, scope=scope, comparison=comparison, threshold=float(threshold), where=tuple(where),
                  versus=versus, label=label, thresholds={k: float(v) for k, v in thresholds.items()})


def parse_experiment(data: Mapping[str, Any], source: str = "experiment file") -> Experiment:
    """The Experiment of a parsed TOML document; ExperimentFileError names a bad entry and the known names."""
    from sim.loop.policies.registry import policy_names

    known_policies = policy_names()  # read now: a policy registered after import counts
    if extra := sorted(set(data) - {"policies", "headroom", "progress", "targets", "before_after"}):
        raise _fail(source, f"[{extra[0]}]", "unknown table; known: policies, headroom, progress, targets, before_after")
    policies, headroom = _table(data, "policies", source), _table(data, "headroom", source)
    progress = _table(data, "progress", source)
    if extra := sorted(set(progress) - {"reference"}):
        raise _fail(source, f"progress.{extra[0]}", "unknown key; known: reference")
    progress_reference = progress.get("reference", FREE_FLOW)
    if not isinstance(progress_reference, str):
        raise _fail(source, "progress.reference", "not a string")
    _known(progress_reference, PROGRESS_REFERENCES, source, "progress.reference", "progress reference")

    def policy(table: Mapping[str, Any], key: str, entry: str) -> str:
        return _known(_string(table, key, source, entry), known_policies, source, f"{entry}.{key}", "policy")

    opponents = policies.get("opponents", [])
    if not isinstance(opponents, list):
        raise _fail(source, "policies.opponents", "must be a list")
    for name in opponents:
        _known(name, known_policies, source, "policies.opponents", "policy")
    targets = data.get("targets", [])
    after = _table(data, "before_after", source).get("targets", [])
    if not isinstance(targets, list) or not isinstance(after, list):
        raise _fail(source, "[[targets]]", "must be an array of tables")
    return Experiment(
        primary=policy(policies, "primary", "policies"), opponents=tuple(opponents),
        reference=policy(policies, "reference", "policies"),
        floor=policy(headroom, "floor", "headroom"), ceiling=policy(headroom, "ceiling", "headroom"),
        targets=tuple(_parse_target(t, f"targets[{i}]", TARGET_METRICS, known_policies, source, False)
                      for i, t in enumerate(targets)),
        before_after_targets=tuple(_parse_target(t, f"before_after.targets[{i}]", BEFORE_AFTER_METRICS, known_policies,
                                                 source, True) for i, t in enumerate(after)),
        progress_reference=progress_reference, source=source)


def parse_experiment_text(text: str, source: str = "experiment file") -> Experiment:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentFileError(f"{source}: not valid TOML: {exc}") from exc
    return parse_experiment(data, source)


def load_experiment(path: str | Path | None = None) -> Experiment:
    """The experiment of the file at `path`; None: the default shipped with the package."""
    if path is None:
        text = resources.files("sim.evaluation").joinpath("experiments", DEFAULT_FILE).read_text(encoding="utf-8")
        return parse_experiment_text(text, f"sim/evaluation/experiments/{DEFAULT_FILE}")
    path = Path(path)
    if not path.is_file():
        raise ExperimentFileError(f"{path}: no such experiment file")
    return parse_experiment_text(path.read_text(encoding="utf-8"), str(path))
