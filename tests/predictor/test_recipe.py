"""The predictor study driver: stage-by-stage training kept in results/, restored on a fresh machine."""
import json
import shutil

import pytest

from predictor.recipe import Evaluation, RecipeRun, Study, mean_interval, recipe
from predictor.synthetic import write_synthetic_dataset

TINY = ("--dim", "16", "--max-steps", "1", "--epochs", "1")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("synthetic")
    write_synthetic_dataset(folder, {"train": 8, "val": 4, "test": 4}, agents=(2, 4), per_shard=8)
    return folder


def test_finished_stages_survive_a_fresh_machine(dataset, tmp_path, monkeypatch):
    monkeypatch.setattr("predictor.evaluate.write_reliability", lambda path, result: "")  # no PNG: matplotlib is slow
    study = Study(dataset, tmp_path / "runs", tmp_path / "results", eval_threads=1)
    first = RecipeRun("pioformer", TINY, (1, 2))
    study.train(first)
    kept = study.results / "pioformer" / "stage2" / "best.pt"
    assert kept.is_file() and study.stage_done("pioformer", 1) and study.stage_done("pioformer", 2)
    history = (study.results / "pioformer" / "stage1" / "history.jsonl").read_text()
    shutil.rmtree(study.runs_dir)  # a fresh machine: runs/ is gone, results/ was committed
    study.train(RecipeRun("pioformer", TINY, (1, 2, 3), evaluations=(Evaluation("full"), Evaluation("prn-off", output_stage=2))))
    assert (study.results / "pioformer" / "stage1" / "history.jsonl").read_text() == history  # not trained twice
    assert json.loads((study.runs_dir / "pioformer" / "stage3" / "done.json").read_text())["stage"] == 3
    study.evaluate(RecipeRun("pioformer", TINY, (1, 2, 3), evaluations=(Evaluation("full"), Evaluation("prn-off", output_stage=2))))
    full = json.loads((study.results / "pioformer" / "eval-full.json").read_text())
    off = json.loads((study.results / "pioformer" / "eval-prn-off.json").read_text())
    assert full["stage"] == 3 and off["stage"] == 2 and full["overall"]["minFDE6"] != off["overall"]["minFDE6"]
    control = RecipeRun("control", ("--variant", "no-prn", *TINY), (3,), starts_from=(("--stage2-from", "pioformer", 2),))
    study.train(control)
    assert study.stage_done("control", 3)


def test_a_run_waits_for_the_run_it_starts_from(dataset, tmp_path):
    study = Study(dataset, tmp_path / "runs", tmp_path / "results")
    with pytest.raises(ValueError, match="has not finished"):
        study.train(RecipeRun("gnn", ("--variant", "gnn", *TINY), (2, 3), starts_from=(("--stage1-from", "base", 1),)))


def test_recipe_orders_dependencies_and_interval():
    names = [r.name for r in recipe([0, 1, 2], [0])]
    controls = {r.name: r for r in recipe([0], [0, 1, 2])}
    assert controls["no-prn-offsets-64-s2"].train_args[:2] == ("--variant", "no-prn-offsets")
    assert controls["no-prn-offsets-64-s2"].starts_from == (("--stage2-from", "pioformer-64-s2", 2),)
    assert controls["pairwise-gnn-64-s1"].stages == (2, 3)
    assert controls["pairwise-gnn-64-s1"].starts_from == (("--stage1-from", "pioformer-64-s1", 1),)
    for r in recipe([0, 1, 2], [0]):
        for _, other, _ in r.starts_from:
            assert names.index(other) < names.index(r.name)
    est = mean_interval([1.0, 2.0, 3.0])
    assert est["mean"] == 2.0 and est["ci95"] == pytest.approx([2.0 - 4.303 / 3 ** 0.5, 2.0 + 4.303 / 3 ** 0.5])


def _eval_json(path, minfde, strong, mr=0.2, brier=2.0, stride=None):
    from predictor.recipe import EVAL_SAMPLE_STRIDE

    group = lambda fde: {"count": 10, "minADE6": fde / 2, "minFDE6": fde, "MR6": mr, "brier_minFDE6": brier}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"sample_stride": EVAL_SAMPLE_STRIDE if stride is None else stride,
                                "overall": group(minfde), "by_level": {"slight": group(minfde), "strong": group(strong)}}))


def test_summary_changes_and_target_verdicts_by_hand(tmp_path):
    """Pioformer 11 / 13 / 9 % below the CTN in minFDE6 on three seeds; verdicts follow from hand values."""
    from predictor.recipe import summarise_study, summary_markdown

    for k, (ours, ctn) in enumerate([(0.89, 1.0), (0.87, 1.0), (0.91, 1.0)]):
        _eval_json(tmp_path / f"pioformer-64-s{k}" / "eval-full.json", ours, 1.2 * ours, mr=0.1)
        _eval_json(tmp_path / f"ctn-64-s{k}" / "eval-full.json", ctn, 1.2 * ctn, mr=0.2)
    _eval_json(tmp_path / "eval-cv.json", 4.0, 5.0)
    _eval_json(tmp_path / "pairwise-gnn-64-s0" / "eval-full.json", 0.89, 1.2 * 0.89 / 0.9)  # strong: Pioformer -10 % vs the GNN
    _eval_json(tmp_path / "ctn-position-64-s0" / "eval-full.json", 1.1, 1.3, stride=1)  # another stride: ignored
    s = summarise_study(tmp_path, [0, 1, 2], [0])
    main = s["comparisons"]["pioformer_vs_ctn"]["by_group"]["overall"]["minFDE6"]["change_pct"]
    assert main["values"] == pytest.approx([-11.0, -13.0, -9.0]) and main["mean"] == pytest.approx(-11.0)
    assert main["ci95"] == pytest.approx([-11.0 - 4.303 * 2 / 3 ** 0.5, -11.0 + 4.303 * 2 / 3 ** 0.5])
    verdicts = {(t["group"], t["metric"], t["at_most_pct"]): t["verdict"] for t in s["targets"]}
    assert verdicts[("overall", "minFDE6", -10.0)] == "met"  # mean -11 meets <= -10, the interval's -6.0 does not
    assert verdicts[("overall", "MR6", -15.0)] == "confirmed"  # -50 % on every seed
    assert verdicts[("overall", "brier_minFDE6", -6.0)] == "missed"  # no change
    assert verdicts[("overall", "minFDE6", -50.0)] == "confirmed"  # vs CV: -78 %, every seed
    hgnn = next(t for t in s["targets"] if t.get("note"))
    assert hgnn["mean_pct"] == pytest.approx(-10.0) and hgnn["verdict"] == "met"  # one control seed: no interval
    assert s["comparisons"]["position_output"]["seeds"] == []
    assert s["levels_where_pioformer_is_worse_beyond_the_seeds"] == []
    md = summary_markdown(s)
    assert "position_output" in md and "not yet run" in md and "**confirmed**" in md
