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


def test_finished_stages_survive_a_fresh_machine(dataset, tmp_path):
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
    for r in recipe([0, 1, 2], [0]):
        for _, other, _ in r.starts_from:
            assert names.index(other) < names.index(r.name)
    est = mean_interval([1.0, 2.0, 3.0])
    assert est["mean"] == 2.0 and est["ci95"] == pytest.approx([2.0 - 4.303 / 3 ** 0.5, 2.0 + 4.303 / 3 ** 0.5])
