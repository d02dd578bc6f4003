"""One policy before and after a change, paired by seed, on hand-built episode rows."""
import json

import pytest

from sim.errors import ArgumentError
from sim.evaluation.before_after import before_after, format_markdown, load_rows, with_moving_into
from sim.rules.collisions import ACTIVE_FRONT, ACTIVE_REAR, STOPPED_TRACK
from sim.evaluation.statistics import mcnemar_exact

SEEDS = range(100000, 100010)


def _rows(policy_collisions: dict[int, list[str]], comfortable: set[int], progress: float, idm_progress: float,
          scenario: str = "intersection") -> list[dict]:
    rows = []
    for i, seed in enumerate(SEEDS):
        types = policy_collisions.get(i, [])
        rows.append(with_moving_into({
            "scenario": scenario, "policy": "pioformer-planner", "seed": seed, "ego_collision": bool(types),
            "at_fault_collision": any(t in (ACTIVE_FRONT, STOPPED_TRACK) for t in types), "collision_types": types,
            "comfortable": i in comfortable, "comfort_lon_jerk_ok": i in comfortable, "progress_m": progress + i}))
        rows.append(with_moving_into({
            "scenario": scenario, "policy": "idm", "seed": seed, "ego_collision": False, "at_fault_collision": False,
            "collision_types": [], "comfortable": False, "progress_m": idm_progress + i}))
    return rows


def test_rates_changes_and_targets_paired_by_seed():
    before = _rows({0: [ACTIVE_FRONT], 1: [STOPPED_TRACK], 2: [ACTIVE_REAR]}, comfortable=set(range(5)),
                   progress=40.0, idm_progress=50.0)
    after = _rows({2: [ACTIVE_REAR]}, comfortable=set(range(10)), progress=50.0, idm_progress=50.0)
    out = before_after(before, after, "pioformer-planner")["scenarios"]["intersection"]
    assert out["before"]["ego collision"]["value"] == pytest.approx(0.3)
    assert out["after"]["moving into a car"]["value"] == 0.0
    change = out["change"]["ego collision"]
    assert change["difference"] == pytest.approx(-0.2)
    assert change["discordant"] == [0, 2] and change["p"] == pytest.approx(mcnemar_exact(0, 2))
    assert out["change"]["comfortable"]["difference"] == pytest.approx(0.5)
    # Progress: mean(40..49) / mean(50..59) before, 1 after.
    assert out["before"]["progress of idm"]["value"] == pytest.approx(44.5 / 54.5)
    assert out["after"]["progress of idm"]["value"] == pytest.approx(1.0)
    verdicts = {t["target"]: t["verdict"] for t in out["after"]["targets"]}
    assert verdicts["no collision moving into a car"] == "met"  # a zero target is never confirmed
    assert verdicts["ego collisions <= 5%"] == "missed"  # 1 of 10
    assert verdicts["comfort >= 95%"] == "met"  # 10 of 10, but the Wilson interval reaches below
    before_verdicts = {t["target"]: t["verdict"] for t in out["before"]["targets"]}
    assert before_verdicts["no collision moving into a car"] == "missed"
    assert before_verdicts["progress >= 90% of idm's"] == "missed"
    text = format_markdown(before_after(before, after, "pioformer-planner"), "old", "new")
    assert "| intersection | 10 / 10 |" in text and "ACTIVE_FRONT 1 -> 0" in text


def test_a_policy_missing_from_a_run_is_named():
    before = _rows({}, set(), 40.0, 50.0)
    with pytest.raises(ArgumentError, match="no 'ctn-planner' episode"):
        before_after(before, before, "ctn-planner")


def test_episodes_scored_by_an_older_version_without_their_logs_are_refused(tmp_path):
    line = {"key": "highway__idm__seed100000", "scenario": "highway", "policy": "idm", "seed": 100000,
            "level": "slight", "collision_kind": None, "log": "logs/highway__idm__seed100000.npz"}
    (tmp_path / "episodes.jsonl").write_text(json.dumps(line) + "\n")
    with pytest.raises(ArgumentError, match="scored by an older version"):
        load_rows(tmp_path)
