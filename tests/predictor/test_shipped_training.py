"""predictor/shipped_training.py: chunked stages whose progress in RESULTS survives a fresh machine."""
import json
import shutil

import pytest
import torch

from predictor.checkpoint import read_checkpoint
from predictor.shipped_training import ChunkedStudy, ShippedRecipe, total_steps
from predictor.synthetic import write_synthetic_dataset

TINY = dict(min_steps=4, max_steps=6, patience=1, validate_every_steps=2, batch_size=4, val_agents=4, chunk_steps=3)


def test_the_recipe_trains_windows_on_the_selection_metric_with_an_equal_step_ctn():
    recipe = ShippedRecipe()
    args = recipe.pioformer().train_args
    for flag, value in (("--sampler", "windows"), ("--select-metric", "brier_minFDE6"), ("--min-steps", "2000"),
                        ("--max-steps", "6000"), ("--patience", "3"), ("--epoch-samples", "6400")):
        assert args[args.index(flag) + 1] == value
    ctn = recipe.ctn(4321).train_args
    assert ctn[ctn.index("--max-steps") + 1] == "4321" and "--patience" not in ctn


@pytest.mark.slow
def test_a_stage_continues_from_the_progress_kept_in_results(tmp_path):
    data = tmp_path / "data"
    write_synthetic_dataset(data, {"train": 12, "val": 4, "test": 4}, agents=(2, 4), per_shard=8)
    recipe = ShippedRecipe(**TINY)
    spec = recipe.ctn(6)
    reference = ChunkedStudy(data, tmp_path / "runs-a", tmp_path / "results-a", chunk_steps=100)
    reference.train_stage_in_chunks(spec, 1)  # one chunk: uninterrupted

    study = ChunkedStudy(data, tmp_path / "runs-b", tmp_path / "results-b", chunk_steps=recipe.chunk_steps)
    answers = iter([False, True])  # the first chunk runs, then the session ends
    study.stage_done = lambda run, s: next(answers)
    study.train_stage_in_chunks(spec, 1)
    kept = tmp_path / "results-b" / spec.name / "stage1" / "progress"
    assert read_checkpoint(kept / "last.pt")["step"] == 3 and (kept / "history.jsonl").is_file()
    shutil.rmtree(tmp_path / "runs-b")  # a fresh machine: only RESULTS is left
    del study.stage_done
    study.train_stage_in_chunks(spec, 1)
    assert total_steps(tmp_path / "results-b", spec) == 6
    a = read_checkpoint(tmp_path / "results-a" / spec.name / "stage1" / "best.pt")["state_dict"]
    b = read_checkpoint(tmp_path / "results-b" / spec.name / "stage1" / "best.pt")["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    history = (tmp_path / "results-b" / spec.name / "stage1" / "history.jsonl").read_text().splitlines()
    assert [json.loads(h)["step"] for h in history] == [2, 4, 6]
