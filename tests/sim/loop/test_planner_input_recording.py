"""A planner policy given an input recording records every plan() call of its episodes, and the
recording replays to the same robust plans (sim/bench/planner_recorded.py, planner/bench_replay.py)."""
import numpy as np
import pytest

#: Policy steps of the recorded episode.
RECORDED_STEPS = 4


@pytest.mark.slow
def test_a_recorded_episode_replays_to_the_plans_it_drove(tmp_path):
    from dataclasses import asdict

    from planner import Planner
    from planner.bench_inputs import InputRecording
    from scenarios import SCENARIOS
    from sim.loop.episode import TAKEOVER_STEP, EpisodeConfig, run_episode
    from sim.loop.policies.registry import build_policy

    policy = build_policy("cv-planner")
    recording = InputRecording(policy=policy.name, config=asdict(policy.planner_config))
    policy.input_recording = recording
    log = run_episode(SCENARIOS["highway"], policy, seed=1000,
                      config=EpisodeConfig(max_steps=TAKEOVER_STEP + RECORDED_STEPS))
    assert recording.episodes == 1 and len(recording.calls) >= RECORDED_STEPS
    assert {c.scene for c in recording.calls} == {"highway"}
    path = tmp_path / "inputs.npz"
    recording.save(str(path))
    back = InputRecording.load(str(path))
    assert back.planner_config() == policy.planner_config
    # Replayed in order on a fresh planner, the recorded calls give back the plans the episode drove
    # (each step plans its lane and, when it is slow, the adjacent ones: the driven one is among them).
    planner = Planner(back.planner_config())
    replayed = np.stack([planner.plan(c.inp, warm_start_key=c.key).controls[0] for c in back.calls]).astype(np.float32)
    driven = log["ego_control"][np.isfinite(log["time_step"])]
    assert len(driven) == RECORDED_STEPS
    for control in driven:
        assert np.any(np.all(replayed == control, axis=1)), control
