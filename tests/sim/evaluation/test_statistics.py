"""The statistics of policy comparisons against values computed by hand."""
import numpy as np
import pytest

from sim.evaluation import statistics as st
from sim.evaluation.experiment_file import load_experiment
from sim.evaluation.score import add_scores, closed_loop_score
from sim.evaluation.verdicts import compare_pair, headroom, primary_comparisons


def test_wilson_interval_by_hand():
    # 6 of 20: centre (0.3 + z^2/40) / (1 + z^2/20) = 0.3322, half-width 0.1867.
    assert st.wilson_interval(6, 20) == pytest.approx((0.1455, 0.5190), abs=5e-4)
    # 0 of 20: [0, z^2/20 / (1 + z^2/20)] = [0, 0.1611].
    assert st.wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=5e-4)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        st.wilson_interval(3, 2)


def test_exact_mcnemar_on_discordant_pairs():
    # 1 vs 6 discordant: p = 2 (C(7,0) + C(7,1)) / 2^7 = 16 / 128.
    assert st.mcnemar_exact(1, 6) == pytest.approx(0.125)
    assert st.mcnemar_exact(6, 1) == pytest.approx(0.125)
    assert st.mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert st.mcnemar_exact(3, 3) == 1.0  # 2 x 42/64 capped at 1
    assert st.mcnemar_exact(0, 0) == 1.0
    assert st.discordant_pairs([True, True, False, False], [True, False, True, True]) == (1, 2)


def test_holm_step_down_by_hand():
    # Sorted 0.01, 0.03, 0.04 times 3, 2, 1 = 0.03, 0.06, 0.04 -> running max 0.03, 0.06, 0.06.
    assert st.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert st.holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    assert st.holm([0.6, 0.7]) == pytest.approx([1.0, 1.0])
    assert st.holm([]) == []


def test_paired_bootstrap_matches_the_exact_resampling_distribution():
    # Differences (0, 0, 0, 1): a resample's mean is k/4 with k ~ Binomial(4, 1/4);
    # P(k = 0) = 0.316 > 2.5 % and P(k <= 2) = 0.949 < 97.5 % <= P(k <= 3) = 0.996: interval [0, 3/4].
    iv = st.paired_bootstrap([1.0, 1.0, 1.0, 2.0], [1.0, 1.0, 1.0, 1.0])
    assert (iv.value, iv.low, iv.high) == pytest.approx((0.25, 0.0, 0.75))
    assert st.paired_bootstrap([3.0, 4.0, 5.0], [1.0, 2.0, 3.0]) == st.Interval(2.0, 2.0, 2.0)
    # Seeded: the same call gives the same interval.
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=30), rng.normal(size=30)
    assert st.paired_bootstrap(a, b) == st.paired_bootstrap(a, b)


def test_wilcoxon_and_verdicts():
    # All five differences positive: exact two-sided p = 2 / 2^5.
    assert st.wilcoxon_p([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(0.0625)
    assert st.wilcoxon_p([0.0, 0.0]) == 1.0
    assert st.verdict(0.97, 0.955, 0.99, 0.95, at_least=True) == "confirmed"
    assert st.verdict(0.97, 0.90, 0.99, 0.95, at_least=True) == "met"
    assert st.verdict(0.01, 0.0, 0.05, 0.02, at_least=False) == "met"
    assert st.verdict(0.03, 0.01, 0.05, 0.02, at_least=False) == "missed"
    assert st.verdict(None, None, None, 0.02, at_least=False) is None


def _row(policy, seed, **metrics):
    base = {"scenario": "intersection", "level": "strong", "policy": policy, "seed": seed,
            "at_fault_collision": False, "ego_collision": False, "drivable_area_ok": True,
            "driving_direction_score": 1.0, "ttc_ok": True, "speed_limit_compliance": 1.0,
            "comfortable": True, "progress_m": 100.0}
    return base | metrics


def test_closed_loop_score_by_hand():
    assert closed_loop_score(_row("p", 0), 100.0)["cls"] == pytest.approx(1.0)
    # Half the reference's progress, TTC failed: (5 * 0 + 5 * 0.5 + 4 + 2) / 16.
    s = closed_loop_score(_row("p", 0, progress_m=50.0, ttc_ok=False), 100.0)
    assert s["cls"] == pytest.approx(8.5 / 16) and s["cls_progress_ratio"] == pytest.approx(0.5)
    # Multipliers: driving against traffic halves it, an at-fault collision or < 20 % progress zeroes it.
    assert closed_loop_score(_row("p", 0, driving_direction_score=0.5), 100.0)["cls"] == pytest.approx(0.5)
    assert closed_loop_score(_row("p", 0, at_fault_collision=True), 100.0)["cls"] == 0.0
    assert closed_loop_score(_row("p", 0, progress_m=19.0), 100.0)["cls"] == 0.0
    assert closed_loop_score(_row("p", 0, speed_limit_compliance=None), 100.0)["cls"] is None
    # The reference (idm here) on the same seed; without it the best progress on that seed.
    rows = add_scores([_row("idm", 0, progress_m=80.0), _row("cv-planner", 0, progress_m=40.0),
                       _row("cv-planner", 1, progress_m=40.0), _row("pdm-closed", 1, progress_m=60.0)], "idm")
    got = {(r["policy"], r["seed"]): (r["cls_progress_ratio"], r["cls_reference"]) for r in rows}
    assert got[("cv-planner", 0)] == (0.5, "idm")
    assert got[("cv-planner", 1)][0] == pytest.approx(40.0 / 60.0) and got[("cv-planner", 1)][1] != "idm"


def test_paired_comparisons_holm_and_headroom():
    rows = []
    for s in range(10):
        rows.append(_row("pioformer-planner", s, at_fault_collision=s == 0, ego_collision=s == 0, cls=0.9))
        rows.append(_row("cv-planner", s, at_fault_collision=s < 7, ego_collision=s < 7, cls=0.5 + 0.01 * s))
        rows.append(_row("oracle-planner", s, ego_collision=False, cls=0.95))
    c = compare_pair(rows, "pioformer-planner", "cv-planner", "at_fault_collision", "rate")
    assert c["discordant"] == [0, 6] and c["p"] == pytest.approx(2 / 64) and c["difference"] == pytest.approx(-0.6)
    primary = primary_comparisons(rows, load_experiment())
    assert [(p["versus"], p["metric"]) for p in primary] == [("cv-planner", "at_fault_collision"), ("cv-planner", "cls")]
    # CLS: ten positive differences, exact Wilcoxon p = 2 / 2^10; Holm: sorted (0.00195, 0.03125) x (2, 1).
    assert primary[1]["p"] == pytest.approx(2 / 1024)
    assert primary[1]["p_holm"] == pytest.approx(4 / 1024) and primary[0]["p_holm"] == pytest.approx(2 / 64)
    # Headroom on collisions: (cv 70 % - pioformer 10 %) / (cv 70 % - oracle 0 %) = 6 / 7.
    h = headroom(rows, "pioformer-planner", load_experiment())
    assert h["ego_collision"]["value"] == pytest.approx(6 / 7)
    assert h["ego_collision"]["low"] <= 6 / 7 <= h["ego_collision"]["high"]
    # Progress is the same for all three: the oracle is not measurably better, so n/a.
    assert h["progress_m"]["value"] is None


def test_comparison_json_holds_every_pair_the_primary_family_and_the_cells():
    import json

    from sim.evaluation.compare import comparison
    from sim.loop.run_dir import json_safe

    rows = []
    for s in range(6):
        rows.append(_row("pioformer-planner", s, comfort_lon_accel_ok=s != 0, collision_types=[]))
        rows.append(_row("ctn-planner", s, ego_collision=s < 2, at_fault_collision=s < 2,
                         collision_types=["ACTIVE_FRONT"] if s < 2 else [],
                         at_fault_collision_types=["ACTIVE_FRONT"] if s < 2 else []))
        rows.append(_row("idm", s))
    comp = json.loads(json.dumps(json_safe(comparison(rows, load_experiment())), allow_nan=False))
    pairs = comp["pairs"]["by_scenario"]["intersection"]
    # 3 policies -> 3 pairs, each on 2 rates + 3 continuous metrics, less min TTC (not in these rows).
    assert len(pairs) == 3 * 4 and {(p["policy"], p["versus"]) for p in pairs} == {
        ("ctn-planner", "idm"), ("ctn-planner", "pioformer-planner"), ("idm", "pioformer-planner")}
    primary = comp["primary"]["by_scenario"]["intersection"]
    assert [p["versus"] for p in primary] == ["ctn-planner", "ctn-planner"] and all("p_holm" in p for p in primary)
    cell = next(e for e in comp["by_scenario"] if e["policy"] == "ctn-planner")
    assert cell["collisions by type"]["ACTIVE_FRONT"] == 2 and cell["at-fault collisions by type"]["ACTIVE_FRONT"] == 2
    assert cell["CLS"]["value"] == pytest.approx(4 / 6) and cell["CLS progress reference"] == ["idm"]
    main = next(e for e in comp["by_scenario"] if e["policy"] == "pioformer-planner")
    assert main["comfort failures by check"]["lon_accel"] == 1 and main["headroom captured"] is None
    # These rows name no comfort source: scored before it was named, from the speed derivative.
    assert main["comfort source"] == ["speed_derivative"]
    assert any(t["target"] == "at-fault collisions <= 2%" for t in comp["targets"])
    assert comp["by_level"][0]["level"] == "strong"


def test_a_level_pairs_within_each_scenario():
    # Seeds 0-3 in two scenarios of one level: 8 pairs (scenario, seed), not 4 seeds.
    rows = [_row(p, s, scenario=scenario, at_fault_collision=p == "cv-planner" and scenario == "roundabout",
                 cls=0.5 if scenario == "roundabout" else 0.9)
            for scenario in ("intersection", "roundabout") for s in range(4) for p in ("pioformer-planner", "cv-planner")]
    c = compare_pair(rows, "pioformer-planner", "cv-planner", "at_fault_collision", "rate")
    assert c["paired_seeds"] == 8 and c["discordant"] == [0, 4] and c["difference"] == pytest.approx(-0.5)
    # The CLS of one scenario is never paired with the other's: every paired difference is 0.
    assert compare_pair(rows, "pioformer-planner", "cv-planner", "cls", "continuous")["difference"] == 0.0


def test_an_episode_crashed_in_the_warm_up_is_void_for_every_policy():
    """The ego crashed while highway-env drove it (before the takeover): no policy was judged, so the
    episode is left out of every rate, pair and cell, and counted per scenario."""
    from sim.evaluation.compare import comparison

    rows = []
    for s in range(4):
        warmup_crash = s == 0
        for p in ("pioformer-planner", "cv-planner"):
            rows.append(_row(p, s, ego_collision=False, at_fault_collision=False, cls=0.9,
                             ego_collision_in_warmup=warmup_crash))
    rows.append(_row("cv-planner", 4, ego_collision=True, at_fault_collision=True, cls=0.0))
    rows.append(_row("pioformer-planner", 4, ego_collision=False, at_fault_collision=False, cls=0.9))
    comp = comparison(rows, load_experiment())
    assert comp["void_episodes"] == {"intersection": 2}
    cv = next(e for e in comp["by_scenario"] if e["policy"] == "cv-planner")
    assert cv["episodes"] == 4 and cv["collision rate"]["value"] == pytest.approx(1 / 4)  # not 1 / 5
    pair = next(c for c in comp["primary"]["by_scenario"]["intersection"] if c["metric"] == "at_fault_collision")
    assert pair["paired_seeds"] == 4
