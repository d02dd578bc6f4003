"""Malformed input at the remaining boundaries: dataset manifests, CLI arguments,
--planner-config overrides, run directories (episodes.jsonl, failed episodes and their retries).

Each case is generated from a seed, alone or in combination, and is judged the same way: an
error of the project's own type naming the problem (for the CLI: exit status non-zero, one line
on stderr, no traceback), or the same result as the undamaged input where the damage does not
matter; never another exception, never exit 0 with a different result. Everything runs
in-process except a small sample of subprocess CLI calls; the one real episode is shared.
"""
from __future__ import annotations

import copy
import json
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from predictor.data import load_split
from predictor.errors import ManifestError
from predictor.manifest import LEVELS, MANIFEST, read_manifest
from predictor.synthetic import write_synthetic_dataset
from sim import cli
from sim.errors import ArgumentError, PlannerOverrideError
from sim.evaluation.experiment import all_failed, run_grid, write_summary
from sim.loop import runner
from sim.loop.policies.closed_loop_config import planner_config
from sim.loop.run_dir import EPISODES_FILE, MAX_ATTEMPTS, done_keys, read_episodes
from sim.loop.runner import EpisodeTask, make_tasks, read_planner_overrides
from tests.malformed import judge_outcome

SEED = 14
MAX_STEPS = 24  # takeover at 19: a handful of policy steps
rng_of = np.random.default_rng


@dataclass(frozen=True)
class Case:
    """One damage: what it is, the words an error about it must contain (any one), harmless or not."""

    what: str
    apply: Callable[[Any], Any]
    names: tuple[str, ...] = ()
    harmless: bool = False


def combine(cases: list[Case], rng: np.random.Generator, count: int) -> list[list[Case]]:
    """Every case alone, then `count` random combinations of 2 or 3 distinct cases."""
    out = [[c] for c in cases]
    for _ in range(count):
        out.append([cases[i] for i in rng.choice(len(cases), size=int(rng.integers(2, 4)), replace=False)])
    return out


def apply_group(group: list[Case], undamaged: Any) -> tuple[Any, str, tuple[str, ...], bool]:
    """Apply the cases in turn (one an earlier one made inapplicable is left out)."""
    damaged, applied = copy.deepcopy(undamaged), []
    for c in group:
        try:
            damaged = c.apply(damaged)
        except (KeyError, IndexError, TypeError, AttributeError):  # building the damage, not the code under test
            continue
        applied.append(c)
    names = tuple(n for c in applied if not c.harmless for n in c.names)
    return damaged, " + ".join(c.what for c in applied), names, all(c.harmless for c in applied)


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


# =========================================================================== manifests


def _with_counts(manifest: dict) -> dict:
    """The synthetic manifest plus the "counts" block `pioformer generate` writes (what dataset-stats reads)."""
    per_split = {s: {"episodes": 0, "samples": 0, **{lv: 0 for lv in LEVELS}} for s in ("train", "val", "test")}
    for e in manifest["shards"]:
        per_split[e["split"]]["samples"] += e["samples"]
        per_split[e["split"]]["episodes"] += 1
        per_split[e["split"]]["slight"] += e["samples"]
    total = sum(e["samples"] for e in manifest["shards"])
    levels = {lv: (total if lv == "slight" else 0) for lv in LEVELS}
    scene = {"episodes": len(manifest["shards"]), "samples": total, "crashed_episodes": 0,
             "splits": {s: v["samples"] for s, v in per_split.items()}, "levels": levels}
    return dict(manifest, counts={"samples": total, "episodes": len(manifest["shards"]),
                                  "per_scene": {"synthetic": scene}, "per_split": per_split,
                                  "per_level": dict(levels)})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("dataset")
    manifest = _with_counts(write_synthetic_dataset(folder, {"train": 6, "val": 3}, per_shard=3))
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return folder, manifest


def _set(path: tuple, value: Any) -> Callable[[dict], dict]:
    def apply(m: dict) -> dict:
        obj = m
        for k in path[:-1]:
            obj = obj[k]
        if isinstance(obj, dict) and path[-1] not in obj:
            raise KeyError(path[-1])  # an earlier damage removed it: nothing to retype
        obj[path[-1]] = value
        return m
    return apply


def _delete(path: tuple) -> Callable[[dict], dict]:
    def apply(m: dict) -> dict:
        obj = m
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]
        return m
    return apply


def _dotted(path: tuple) -> str:
    text = ""
    for k in path:
        text += f"[{k}]" if isinstance(k, int) else (f".{k}" if text else k)
    return text


#: Wrong values for a field of each JSON type (every one of another type, or out of range).
WRONG_VALUES: dict[type, tuple] = {
    str: (None, 3, 1.5, True, [], {}),
    int: (None, "3", 1.5, True, [], {}, -1),
    dict: (None, "x", 3, [], True),
    list: (None, "x", 3, {}, True),
}


def manifest_cases(manifest: dict, rng: np.random.Generator) -> list[Case]:
    """Structural damages of a manifest (missing fields, wrong types, bad paths) and harmless ones."""
    fields_by_path: list[tuple[tuple, type]] = [(("shards",), list), (("counts",), dict)]
    for i in range(len(manifest["shards"])):
        fields_by_path += [(("shards", i, "path"), str), (("shards", i, "split"), str),
                           (("shards", i, "samples"), int), (("shards", i, "scene"), str)]
    for k, t in (("samples", int), ("episodes", int), ("per_scene", dict), ("per_split", dict), ("per_level", dict)):
        fields_by_path.append((("counts", k), t))
    for k, t in (("episodes", int), ("samples", int), ("splits", dict), ("levels", dict)):
        fields_by_path.append((("counts", "per_scene", "synthetic", k), t))
    fields_by_path += [(("counts", "per_split", "train", "samples"), int), (("counts", "per_split", "val", "strong"), int),
                       (("counts", "per_level", "moderate"), int),
                       (("counts", "per_scene", "synthetic", "splits", "val"), int),
                       (("counts", "per_scene", "synthetic", "levels", "slight"), int)]
    required = {("shards",), ("counts",)} | {p for p, _ in fields_by_path if p[0] == "counts" or p[-1] in ("path", "split")}
    cases = []
    for path, kind in fields_by_path:
        name = _dotted(path)
        for value in WRONG_VALUES[kind]:
            cases.append(Case(f"{name} = {value!r}", _set(path, value), (name,)))
        if path in required:
            cases.append(Case(f"{name} missing", _delete(path), (name,)))
    i = int(rng.integers(len(manifest["shards"])))
    for bad in ("/etc/passwd", "../outside.npz", ""):
        cases.append(Case(f"shards[{i}].path = {bad!r}", _set(("shards", i, "path"), bad), (f"shards[{i}].path",)))
    cases.append(Case(f"shards[{i}] = 7", _set(("shards", i), 7), (f"shards[{i}]",)))
    cases.append(Case("shards[0] = null", _set(("shards", 0), None), ("shards[0]",)))
    cases += [
        Case("an unknown top-level field", lambda m: dict(m, comment="hand-edited"), harmless=True),
        Case("an unknown shard field", lambda m: (m["shards"][0].update(note="x"), m)[1], harmless=True),
        Case("keys in another order", lambda m: dict(reversed(list(m.items()))), harmless=True),
    ]
    return cases


def text_cases(text: str, rng: np.random.Generator) -> list[tuple[str, bytes, tuple[str, ...], bool]]:
    """(what, damaged file bytes, names, harmless): not JSON, truncated, another top-level shape, re-indented."""
    cases = [(f"truncated to {n} of {len(text)} characters", text[:n].encode(), ("truncated", "invalid JSON"), False)
             for n in sorted(rng.integers(0, len(text) - 1, 8))]
    for pos in rng.integers(1, len(text) - 2, 6):
        cases.append((f"a '}}' inserted at {pos}", (text[:pos] + "}" + text[pos:]).encode(), (MANIFEST,), False))
    for top in ("[1, 2]", "null", '"manifest"', "42", "[]", "{}"):
        cases.append((f"the manifest is {top}", top.encode(), ("manifest", "shards"), False))
    cases += [("not UTF-8", b"\xff\xfe" + text.encode()[2:], ("UTF-8",), False),
              ("empty file", b"", ("JSON",), False),
              ("re-indented", json.dumps(json.loads(text), indent=None).encode(), (), True)]
    return cases


def _manifest_outcome(folder: Path) -> tuple[Any, Exception | None]:
    """(what the readers return, None) or (None, ManifestError); any other exception fails the test."""
    try:
        split = load_split(folder, "train")
        return (json.dumps(read_manifest(folder, with_counts=True)["counts"], sort_keys=True),
                len(split), np.asarray(split[0]["agent_pos"]).tobytes()), None
    except ManifestError as exc:
        return None, exc


def test_damaged_manifests_are_named_manifest_errors(dataset, tmp_path):
    folder, manifest = dataset
    undamaged, error = _manifest_outcome(folder)
    assert error is None
    rng = rng_of(SEED)
    work = tmp_path / "data"
    shutil.copytree(folder, work)
    problems, count = [], 0
    for group in combine(manifest_cases(manifest, rng), rng, 40):
        damaged, what, names, harmless = apply_group(group, manifest)
        (work / MANIFEST).write_text(json.dumps(damaged))
        result, error = _manifest_outcome(work)
        if error is not None and MANIFEST not in str(error):
            problems.append(f"{what}: the message does not name the file: {error}")
        problems.append(judge_outcome(what, error, names, harmless, result == undamaged))
        count += 1
    for what, data, names, harmless in text_cases((folder / MANIFEST).read_text(), rng):
        (work / MANIFEST).write_bytes(data)
        result, error = _manifest_outcome(work)
        problems.append(judge_outcome(what, error, names, harmless, result == undamaged))
        count += 1
    problems = [p for p in problems if p]
    assert not problems, f"{len(problems)} of {count} manifest cases wrong:\n" + "\n".join(problems[:20])
    assert count >= 150


def test_damaged_manifest_through_the_cli_is_one_line(dataset, tmp_path, capsys):
    folder, _ = dataset
    work = tmp_path / "data"
    shutil.copytree(folder, work)
    for damage in ("[1, 2]", '{"shards": [{"split": "train"}]}', '{"shards": [], "counts": {'):
        (work / MANIFEST).write_text(damage)
        for argv in (["dataset-stats", str(work)], ["evaluate", "--data", str(work), "--predictor", "cv"]):
            code, out, err = run_cli(argv, capsys)
            assert code == 2 and MANIFEST in err and "Traceback" not in err, (argv, damage, err)
            assert len(err.strip().splitlines()) == 1


# =========================================================================== CLI arguments

#: (command argv prefix, option, smallest accepted value); every value below it, and non-integers, are usage errors.
INT_OPTIONS: tuple[tuple[tuple[str, ...], str, int], ...] = (
    (("run",), "--max-steps", 1), (("run",), "--seed", 0), (("run",), "--episodes", 1), (("run",), "--workers", 1),
    (("compare", "--out", "x"), "--episodes", 1), (("compare", "--out", "x"), "--seed", 0),
    (("generate",), "--episodes", 1), (("generate",), "--workers", 1), (("generate",), "--stride", 1),
    (("generate",), "--seed", 0),
    (("train", "--data", "d", "--out", "o"), "--batch-size", 1), (("train", "--data", "d", "--out", "o"), "--epochs", 1),
    (("train", "--data", "d", "--out", "o"), "--threads", 0), (("train", "--data", "d", "--out", "o"), "--seed", 0),
    (("train", "--data", "d", "--out", "o"), "--train-samples", 0),
    (("train", "--data", "d", "--out", "o"), "--val-samples", 0),
    (("train", "--data", "d", "--out", "o"), "--max-steps", 0),
    (("evaluate", "--data", "d"), "--batch-size", 1), (("evaluate", "--data", "d"), "--threads", 1),
    (("evaluate-planning", "--data", "d"), "--samples", 1), (("model-info",), "--dim", 1),
)


def test_out_of_range_arguments_are_usage_errors(capsys, tmp_path):
    rng = rng_of(SEED)
    problems, count = [], 0
    for prefix, option, minimum in INT_OPTIONS:
        below = [minimum - 1, minimum - int(rng.integers(2, 1000))]
        for value in below + ["abc", "1.5", ""]:
            code, out, err = run_cli([*prefix, option, str(value), "--out", str(tmp_path / "never")]
                                     if prefix[0] in ("run", "generate") else [*prefix, option, str(value)], capsys)
            count += 1
            if code != 2 or option not in err or "must be an integer" not in err or "Traceback" in err:
                problems.append(f"{' '.join(prefix)} {option} {value!r}: exit {code}, stderr {err[-200:]!r}")
    assert not problems, f"{len(problems)} of {count} cases wrong:\n" + "\n".join(problems)
    assert not (tmp_path / "never").exists(), "a rejected command wrote its output folder"


def test_accepted_boundary_values_parse_to_themselves():
    import argparse
    import importlib

    for prefix, option, minimum in INT_OPTIONS:
        command = next(c for c in cli.COMMANDS if c.name == prefix[0])
        parser = argparse.ArgumentParser()
        importlib.import_module(command.module).add_arguments(parser)
        for value in (minimum, minimum + 7):
            args = parser.parse_args([*prefix[1:], option, str(value)] + (["--out", "o"] if prefix[0] == "run" else []))
            assert getattr(args, option.lstrip("-").replace("-", "_")) == value, (prefix, option, value)


def test_named_cli_cases_exit_2_before_any_episode(capsys, tmp_path):
    out = tmp_path / "run"
    for argv, needle in (
        (["run", "--max-steps", "-1"], "--max-steps: must be an integer >= 1, got -1"),
        (["run", "--seed", "-1"], "--seed: must be an integer >= 0, got -1"),
        (["run", "--policy", "cv-planner", "--planner-config", '{"horizon_steps": 40}'], "horizon_steps is 40; expected 30"),
        (["train", "--data", "d", "--out", "o", "--batch-size", "0"], "--batch-size: must be an integer >= 1, got 0"),
        (["evaluate", "--data", "d", "--batch-size", "0"], "--batch-size: must be an integer >= 1, got 0"),
    ):
        code, _, err = run_cli(argv + (["--out", str(out)] if argv[0] == "run" else []), capsys)
        assert code == 2 and needle in err and "Traceback" not in err, (argv, err)
    assert not (out / EPISODES_FILE).exists(), "no episode may run (or be recorded as done) on bad arguments"
    # The same ranges where the runner takes them from Python callers.
    for kwargs, needle in ((dict(seed=-1), "--seed"), (dict(seed=0, max_steps=0), "--max-steps"),
                           (dict(seed=0, episodes=0), "--episodes")):
        with pytest.raises(ArgumentError, match=needle):
            make_tasks(["merge"], ["idm"], **{"episodes": 1, **kwargs})


def test_an_unexpected_exception_keeps_its_traceback(monkeypatch, capsys):
    import sim.cli.scenarios as command

    def broken(args):
        raise ValueError("range() arg 3 must not be zero")  # a bug (a plain ValueError), not bad input

    monkeypatch.setattr(command, "main", broken)
    with pytest.raises(ValueError, match="range"):
        cli.main(["scenarios"])
    assert cli.is_bad_input(ManifestError("x")) and cli.is_bad_input(ArgumentError("x"))
    assert cli.is_bad_input(FileNotFoundError("x")) and not cli.is_bad_input(ValueError("x"))


# =========================================================================== --planner-config


def _leaf_fields(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted name, current value) of every leaf field of a (nested) planner configuration."""
    out = []
    for f in fields(obj):
        value = getattr(obj, f.name)
        if is_dataclass(value):
            out += _leaf_fields(value, f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, value))
    return out


def _nest(name: str, value: Any) -> dict:
    out: Any = value
    for part in reversed(name.split(".")):
        out = {part: out}
    return out


def _wrong_values(current: Any) -> tuple:
    if isinstance(current, bool):
        return (1, "yes", None)
    if isinstance(current, int):
        return (1.5, "3", True, None, [3])
    if isinstance(current, float):
        return ("0.1", True, None, [1.0])
    if isinstance(current, tuple):
        return (3.0, [1.0], [1.0, 2.0, 3.0], ["a", "b"], None)
    if isinstance(current, str):
        return (3, True, ["x"])
    return ({"a": 1}, [1])


def planner_override_cases(rng: np.random.Generator) -> list[tuple[str, Any, tuple[str, ...], bool]]:
    """(what, overrides, names, harmless): unknown fields, wrong types, values PlannerConfig or the closed loop rejects."""
    base = planner_config()
    cases = []
    for name, current in _leaf_fields(base):
        for value in _wrong_values(current):
            cases.append((f"{name} = {value!r}", _nest(name, value), (name.split(".")[-1],), False))
        if isinstance(current, (int, float)) and not isinstance(current, bool):
            value = -abs(current) - 1 if current else -1.0
            cases.append((f"{name} = {value!r}", _nest(name, value), (name.split(".")[-1],), None))
    for top in ("weights", "margins", "solver"):
        cases.append((f"{top} = 3", {top: 3}, (top,), False))
        cases.append((f"{top}.nonsense unknown", {top: {"nonsense": 1}}, ("nonsense",), False))
    for _ in range(6):
        word = "".join(rng.choice(list("abcdefghijklmnopqrstuvwxyz_"), size=int(rng.integers(3, 12))))
        cases.append((f"unknown field {word}", {word: 1}, (word,), False))
    for horizon in (1, 20, 29, 31, 40):
        cases.append((f"horizon_steps = {horizon}", {"horizon_steps": horizon}, ("horizon_steps",), False))
    cases += [("step_s = 0.2", {"step_s": 0.2}, ("step_s",), False),
              ("step_s = NaN", {"step_s": math.nan}, ("step_s",), False),
              ("acceleration_range inverted", {"acceleration_range": [2.0, -5.0]}, ("acceleration_range",), False)]
    cases += [("no overrides", {}, (), True), ("num_modes = 3", {"num_modes": 3}, (), True),
              ("weights.safety = 5", {"weights": {"safety": 5.0}}, (), True),
              ("acceleration_range = [-4, 2]", {"acceleration_range": [-4, 2]}, (), True)]
    return cases


def _same_config(overrides: dict, canonical: str) -> bool:
    """The accepted overrides build the configuration asked for (each field as given)."""
    config = planner_config(json.loads(canonical))
    for name, value in _leaf_fields(config):
        want = overrides
        for part in name.split("."):
            want = want.get(part, {}) if isinstance(want, dict) else {}
        if want != {} and (tuple(want) if isinstance(want, list) else want) != value:
            return False
    return True


def test_planner_overrides_are_checked_up_front(tmp_path):
    rng = rng_of(SEED)
    problems, count = [], 0
    for what, overrides, names, harmless in planner_override_cases(rng):
        for as_file in (False, True):
            spec = json.dumps(overrides)
            if as_file:
                path = tmp_path / f"overrides{count}.json"
                path.write_text(spec)
                spec = str(path)
            try:
                canonical, error = read_planner_overrides(spec), None
            except PlannerOverrideError as exc:
                canonical, error = None, exc
            count += 1
            if error is not None and "--planner-config" not in str(error):
                problems.append(f"{what}: the message does not name --planner-config: {error}")
            if harmless is None:  # a negative value: some fields take it, then the config must hold it
                harmless = error is None
            problems.append(judge_outcome(what, error, names, harmless, error is not None or _same_config(overrides, canonical)))
    for text in ("[1, 2]", "null", '"x"', '{"horizon_steps": 30', "{'a': 1}"):
        path = tmp_path / "bad.json"
        path.write_text(text)
        for spec in (text, str(path)) if text.startswith(("{", "[")) else (str(path),):
            with pytest.raises(PlannerOverrideError, match="--planner-config.*expected a JSON object"):
                read_planner_overrides(spec)
            count += 1
    problems = [p for p in problems if p]
    assert not problems, f"{len(problems)} of {count} override cases wrong:\n" + "\n".join(problems[:20])
    assert count >= 100


# =========================================================================== run directories


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A run directory with one real (short) idm episode and its report."""
    out = tmp_path_factory.mktemp("run")
    assert run_grid([EpisodeTask("merge", "idm", 3, MAX_STEPS)], out, progress=False) == (1, 0)
    return out


MALFORMED_LINES = ("[1, 2]", "null", '{"key": "merge__idm__se', "{}", '{"key": 5}', '"a string"', "42", "true",
                   '{"key": "k", "scenario": "merge", "policy": "idm", "seed": "3", "level": "moderate"}',
                   '{"key": "k", "scenario": "merge", "policy": "idm", "level": "moderate"}', "\udcff garbage")


def _damage_lines(text: str, rng: np.random.Generator) -> tuple[str, int]:
    """`text` (lines of episodes.jsonl) with 1-4 malformed lines inserted at random places; (text, how many)."""
    lines = text.splitlines()
    k = int(rng.integers(1, 5))
    for line in rng.choice(MALFORMED_LINES, size=k):
        lines.insert(int(rng.integers(0, len(lines) + 1)), str(line))
    return "\n".join(lines) + "\n", k


def test_malformed_episode_lines_are_skipped_and_counted(finished_run, tmp_path, capsys):
    rng = rng_of(SEED)
    undamaged = read_episodes(finished_run)
    keys = done_keys(finished_run)
    text = (finished_run / EPISODES_FILE).read_text()
    capsys.readouterr()
    work = tmp_path / "run"
    shutil.copytree(finished_run, work)
    count = 0
    for _ in range(60):
        damaged, k = _damage_lines(text, rng)
        (work / EPISODES_FILE).write_text(damaged, errors="surrogateescape")
        assert read_episodes(work) == undamaged
        warning = capsys.readouterr().err
        assert warning.count("warning:") == 1 and f"{k} malformed line" in warning, warning
        assert done_keys(work) == keys  # what a resumed run does: the same episodes done, the file cleaned
        assert (work / EPISODES_FILE).read_text() == text
        capsys.readouterr()
        count += 1
    assert count == 60


def test_report_skips_malformed_lines_with_one_warning(finished_run, tmp_path, capsys):
    assert cli.main(["report", str(finished_run), "--no-gif"]) == 0
    expected = (finished_run / "report.md").read_text()
    capsys.readouterr()
    for bad in ("[1, 2]", "null"):
        work = tmp_path / bad.replace(" ", "").replace(",", "_").strip("[]")
        shutil.copytree(finished_run, work)
        with open(work / EPISODES_FILE, "a") as fh:
            fh.write(bad + "\n")
        code, _, err = run_cli(["report", str(work), "--no-gif"], capsys)
        assert code == 0 and "1 malformed line skipped" in err and "Traceback" not in err, err
        assert (work / "report.md").read_text() == expected


def _failing(fail_first: int):
    """A stand-in for runner.simulate_task that raises on the first `fail_first` calls per task, then runs it."""
    calls: dict[str, int] = {}
    real = runner.simulate_task

    def simulate(task, scenario):
        calls[task.key] = calls.get(task.key, 0) + 1
        if calls[task.key] <= fail_first:
            raise RuntimeError(f"broken on attempt {calls[task.key]}")
        return real(task, scenario)

    return simulate, calls


def test_a_failing_episode_is_retried_at_most_twice(monkeypatch, tmp_path, capsys):
    simulate, calls = _failing(fail_first=10)
    monkeypatch.setattr(runner, "simulate_task", simulate)
    task = EpisodeTask("merge", "idm", 3, MAX_STEPS)
    for attempt in range(1, MAX_ATTEMPTS + 1):
        assert run_grid([task], tmp_path, progress=False) == (1, 0)
        (line,) = read_episodes(tmp_path)
        assert line["attempts"] == attempt and f"broken on attempt {attempt}" in line["error"]
    assert run_grid([task], tmp_path, progress=False) == (0, 1), "failed for good: never run a fourth time"
    assert calls[task.key] == MAX_ATTEMPTS
    assert "all 1 episodes failed" in all_failed(tmp_path, [task]) and "0 of them run again" in all_failed(tmp_path, [task])
    summary = json.loads(write_summary(tmp_path).read_text())
    assert (summary["episodes"], summary["failed"]) == (0, 1)


def test_a_flaky_episode_counts_once_when_it_finishes(monkeypatch, finished_run, tmp_path):
    simulate, calls = _failing(fail_first=1)
    monkeypatch.setattr(runner, "simulate_task", simulate)
    task = EpisodeTask("merge", "idm", 3, MAX_STEPS)
    assert run_grid([task], tmp_path, progress=False) == (1, 0)
    assert all_failed(tmp_path, [task]) is not None
    assert run_grid([task], tmp_path, progress=False) == (1, 0)  # retried on resume, and finishes
    assert all_failed(tmp_path, [task]) is None and done_keys(tmp_path) == {task.key}
    (line,) = read_episodes(tmp_path)
    (expected,) = read_episodes(finished_run)
    def measured(row: dict) -> dict:  # what the episode did, not how long it took
        return {k: v for k, v in row.items() if k not in ("wall_s", "provenance") and not k.startswith("time_")}

    assert "error" not in line and measured(line) == measured(expected)
    assert json.loads(write_summary(tmp_path).read_text())["failed"] == 0


def test_a_run_whose_episodes_all_failed_exits_non_zero(monkeypatch, tmp_path, capsys):
    simulate, _ = _failing(fail_first=10)
    monkeypatch.setattr(runner, "simulate_task", simulate)
    argv = ["run", "--scenario", "merge", "--policy", "idm", "--episodes", "2", "--max-steps", str(MAX_STEPS),
            "--workers", "1", "--out", str(tmp_path), "--no-report"]
    code, _, err = run_cli(argv, capsys)
    assert code == cli.EXIT_ALL_FAILED and "all 2 episodes failed" in err and "2 of them run again" in err
    assert done_keys(tmp_path) == set(), "failed episodes are not done: the next run retries them"


# =========================================================================== a sample through a real process


@pytest.mark.parametrize("argv,needle", [
    (["run", "--max-steps", "-1", "--out", "{tmp}"], "--max-steps: must be an integer >= 1"),
    (["run", "--policy", "cv-planner", "--planner-config", '{"horizon_steps": 40}', "--out", "{tmp}"],
     "horizon_steps is 40"),
])
def test_subprocess_bad_input_is_one_line_without_traceback(argv, needle, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path / "run")) for a in argv]
    done = subprocess.run([sys.executable, "-m", "sim.cli", *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and needle in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "run" / EPISODES_FILE).exists()
