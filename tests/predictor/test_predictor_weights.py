"""The shipped checkpoints load (config and sha256 checked) and predict finite, normalised outputs."""
import json

import numpy as np
import pytest

from predictor import load_pretrained
from predictor.inference import PioformerPredictor, shipped_paths
from predictor.sample import history_only
from predictor.synthetic import synthetic_scene


@pytest.mark.parametrize("kind", ["pioformer", "ctn"])
def test_shipped_weights_predict(kind):
    pt, meta = shipped_paths(kind)
    if not pt.exists():
        pytest.skip(f"{pt.name} not shipped in this checkout")
    predictor = load_pretrained(kind)
    assert predictor.model.cfg.to_dict() == json.loads(meta.read_text())["model_config"]
    p = predictor.predict(history_only(synthetic_scene(8, seed=1)))
    assert np.isfinite(p.traj[p.predicted]).all()
    np.testing.assert_allclose(p.probs[p.predicted].sum(1), 1.0, atol=1e-6)


def test_corrupted_shipped_file_is_rejected(tmp_path, monkeypatch):
    import predictor.inference as inference
    from predictor.checkpoint import CheckpointError

    pt, meta = shipped_paths("ctn")
    if not pt.exists():
        pytest.skip("ctn weights not shipped in this checkout")
    (tmp_path / pt.name).write_bytes(pt.read_bytes()[:-10] + b"0123456789")
    (tmp_path / meta.name).write_text(meta.read_text())
    monkeypatch.setattr(inference, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(CheckpointError, match="sha256"):
        load_pretrained("ctn")


def test_shipped_pioformer_is_rotation_translation_invariant():
    pt, _ = shipped_paths("pioformer")
    if not pt.exists():
        pytest.skip("pioformer weights not shipped in this checkout")
    predictor = load_pretrained("pioformer")
    theta, shift = -2.3, np.array([-64.0, 18.0])
    a = predictor.predict(history_only(synthetic_scene(10, seed=7, dtype=np.float64)))
    b = predictor.predict(history_only(synthetic_scene(10, seed=7, heading=theta, offset=tuple(shift), dtype=np.float64)))
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    ok = a.predicted
    np.testing.assert_allclose(a.traj[ok] @ rot.T + shift, b.traj[ok], atol=1e-4)
    np.testing.assert_allclose(a.probs[ok], b.probs[ok], atol=1e-4)


@pytest.mark.slow
def test_compiled_inference_matches_eager_and_keeps_the_state_dict():
    import copy

    from predictor.inference import compile_for_inference, load_shipped_model

    eager, info = load_shipped_model("pioformer")
    fast = compile_for_inference(copy.deepcopy(eager))
    assert list(fast.state_dict()) == list(eager.state_dict())
    for n in (5, 12):  # two scene sizes: dynamic shapes, no wrong specialisation
        scene = synthetic_scene(n, seed=n)
        a = PioformerPredictor(model=eager, stage=info["stage"]).predict(scene)
        b = PioformerPredictor(model=fast, stage=info["stage"]).predict(scene)
        np.testing.assert_allclose(a.traj, b.traj, atol=1e-4)
        np.testing.assert_allclose(a.probs, b.probs, atol=1e-5)


def test_weights_folder_from_the_environment(tmp_path, monkeypatch):
    """$PIOFORMER_SIM_WEIGHTS: the same files elsewhere load (a previous release's weights)."""
    from predictor.inference import WEIGHTS_ENV

    pt, meta = shipped_paths("ctn")
    if not pt.exists():
        pytest.skip("ctn weights not shipped in this checkout")
    (tmp_path / pt.name).write_bytes(pt.read_bytes())
    (tmp_path / meta.name).write_text(meta.read_text())
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path))
    assert shipped_paths("ctn")[0] == tmp_path / pt.name
    assert load_pretrained("ctn").model.cfg.variant == "ctn"
    monkeypatch.setenv(WEIGHTS_ENV, str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match="missing"):
        load_pretrained("ctn")
