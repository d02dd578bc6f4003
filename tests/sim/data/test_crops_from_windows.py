"""The crop sampler (predictor/crops.py) cuts from a dataset window what sim/data/extract.py cuts
from the episode itself around the same agent: the same agents, tracks and lane segments."""
import numpy as np
import pytest

from predictor.crops import crop_around
from predictor.sample import scored_rows
from scenarios import get_scenario
from sim.data.dataset import GenerationSettings, _rollout, crash_masked, episode_samples
from sim.data.extract import extract_sample

SCENE, SEED = "roundabout-dense", 7


@pytest.mark.slow
def test_a_crop_of_a_window_is_the_sample_cut_around_that_agent():
    scenario, settings = get_scenario(SCENE), GenerationSettings()
    windows, _ = episode_samples(scenario, SEED, settings)
    history, lanes, _, _ = _rollout(scenario, SEED, settings)  # the same episode again (deterministic)
    h = crash_masked(history)
    window = max(windows, key=lambda w: scored_rows(w).size)
    t0 = int(window["t0"])
    for row in scored_rows(window):
        vid = int(window["agent_id"][row])
        direct = extract_sample(h, lanes, vid, t0, scene=SCENE, seed=SEED, level=0)
        crop = crop_around(window, int(row))
        assert crop["agent_id"].tolist() == direct["agent_id"].tolist()
        assert int(crop["focal"]) == int(direct["focal"])
        for key in ("agent_pos", "agent_heading", "agent_valid", "agent_size"):
            assert np.array_equal(crop[key], direct[key]), key
        # lane midpoints are recomputed from float32 starts / vectors: equal up to segments whose
        # midpoint lies within a millimetre of the lane radius
        a = {tuple(r) for r in np.concatenate([crop["lane_start"], crop["lane_vec"]], 1).tolist()}
        b = {tuple(r) for r in np.concatenate([direct["lane_start"], direct["lane_vec"]], 1).tolist()}
        assert len(a ^ b) <= 2 and len(a & b) > 0, (len(a ^ b), len(a & b))
