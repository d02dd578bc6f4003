"""predictor/target_study.py: the runs it adds to the study and the choice of a target."""
import json

from predictor.recipe import recipe
from predictor.target_study import summarise_targets, target_run_name, targets_markdown


def _eval(brier, ece_after, minfde=1.0):
    cal = lambda ece: {"overall": {"ECE": ece, "brier": 0.7, "endpoint_nll": 3.0, "p_best6": 0.3,  # noqa: E731
                                   "top1_accuracy": 0.5}}
    return {"overall": {"minFDE6": minfde, "brier_minFDE6": brier, "MR6": 0.1, "p_best6": 0.3, "top1_is_best6": 0.5},
            "calibration": {"temperature": 1.5, "before_temperature": cal(0.2), "after_temperature": cal(ece_after)}}


def _write(results, target, seed, val, test):
    run = results / target_run_name(target, seed)
    run.mkdir(parents=True)
    (run / "eval-val.json").write_text(json.dumps(val))
    (run / "eval-full.json").write_text(json.dumps(test))


def test_target_runs_start_from_each_seeds_stage_2_and_are_calibrated():
    runs = {r.name: r for r in recipe([0, 1], [0, 1])}
    wta = runs["target-wta-64-s1"]
    assert wta.stages == (3,) and wta.calibrate and ("--stage2-from", "pioformer-64-s1", 2) in wta.starts_from
    assert wta.train_args[wta.train_args.index("--cls-target") + 1] == "wta"
    assert [(e.name, e.split, e.calibrated) for e in wta.evaluations] == [("val", "val", True), ("full", "test", True)]
    names = list(runs)
    assert names.index("pioformer-64-s1") < names.index("target-soft-64-s1")


def test_the_choice_is_the_lowest_val_brier_among_the_calibrated_enough(tmp_path):
    for k in (0, 1):
        _write(tmp_path, "soft", k, _eval(1.40 + k * 0.02, 0.02), _eval(1.5, 0.02))
        _write(tmp_path, "wta", k, _eval(1.20, 0.08), _eval(1.3, 0.08))  # best brier, but ECE 0.08 > 0.05
        _write(tmp_path, "mixture-nll", k, _eval(1.30, 0.04 + k * 0.01), _eval(1.35, 0.04))
    summary = summarise_targets(tmp_path, [0, 1])
    assert summary["eligible"] == ["soft", "mixture-nll"] and summary["chosen"] == "mixture-nll"
    soft = summary["targets"]["soft"]
    assert soft["seeds"] == [0, 1] and abs(soft["val_brier_minFDE6"]["mean"] - 1.41) < 1e-12
    assert soft["val_brier_minFDE6"]["ci95"][0] < 1.41 < soft["val_brier_minFDE6"]["ci95"][1]
    assert "Chosen: **mixture-nll**" in targets_markdown(summary)
    assert summarise_targets(tmp_path / "none", [0])["chosen"] is None
