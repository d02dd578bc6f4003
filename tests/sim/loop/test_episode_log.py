"""The episode log: recording, atomic save, pickle-free load, exact decoding."""
import numpy as np
import pytest

from sim.loop.episode_log import EpisodeRecorder, load_episode_log
from sim.scene.state import VehicleState
from tests.sim.episode_fixtures import build_log, constant_speed_track, straight_lanes


def test_roundtrip_keeps_states_predictions_and_meta(tmp_path):
    steps = 40
    tracks = {3: constant_speed_track(0.0, 0.0, 12.0, steps), 9: constant_speed_track(1500.0, 4.0, 30.0, steps)}
    starts = np.array([tracks[3][:5, :2], tracks[9][:5, :2]])  # [2 vehicles, 5 steps, 2]
    preds = {s: np.random.default_rng(s).normal(size=(2, 6, 30, 2)).cumsum(2) + starts[:, s, None, None]
             for s in range(5)}
    log = build_log(tracks, ego_id=3, predictions=preds)
    path = log.save(tmp_path / "ep.npz")
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no leftovers
    back = load_episode_log(path)
    assert back.meta["policy"] == "cv-planner" and back.ego == 0 and back.meta["ego_id"] == 3
    np.testing.assert_array_equal(back["state"], log["state"])
    ids, traj, probs = back.predictions_at(2)
    assert list(back["vehicle_id"][ids]) == [3, 9]
    assert np.abs(traj - preds[2]).max() <= 0.005 + 1e-9  # centimetre quantisation, no drift
    np.testing.assert_allclose(probs, 1.0 / 6.0)
    with np.load(path, allow_pickle=False) as data:  # no object arrays inside
        assert all(data[k].dtype != object for k in data.files)


def test_vehicles_appearing_later_are_absent_before(tmp_path):
    rec = EpisodeRecorder({"policy": "idm"}, ego_id=0, lanes=straight_lanes(), lane_widths=[4, 4],
                          route_line=straight_lanes()[0])
    rec.record_state(0, [VehicleState(0, 0, 0, 0, 10, 5, 2)], policy_active=False)
    rec.record_state(1, [VehicleState(0, 1, 0, 0, 10, 5, 2), VehicleState(7, 50, 4, 0, 10, 5, 2)],
                     policy_active=False)
    log = rec.finish("duration")
    assert log["present"].tolist() == [[True, False], [True, True]]
    assert np.isnan(log["state"][0, 1]).all()


def test_bad_input_is_named(tmp_path):
    rec = EpisodeRecorder({}, ego_id=0, lanes=[], lane_widths=[], route_line=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="ego"):
        rec.record_state(0, [VehicleState(5, 0, 0, 0, 1, 5, 2)], policy_active=False)
    rec.record_state(0, [VehicleState(0, 0, 0, 0, 1, 5, 2)], policy_active=True)
    with pytest.raises(ValueError, match="non-finite"):
        rec.record_decision(0, pred_vehicle_ids=np.array([0]), pred_traj=np.full((1, 6, 30, 2), np.nan))
    with pytest.raises(FileNotFoundError, match="pioformer run"):
        load_episode_log(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_episode_log(tmp_path / "junk.npz")


def _rewrite_as(path, version, drop=()):
    import json

    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k not in drop}
    meta = json.loads(arrays["meta_json"].tobytes().decode())
    meta["format_version"] = version
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez_compressed(path, **arrays)


def test_format_1_logs_load_without_speed_limits_and_others_fail_clearly(tmp_path):
    from sim.evaluation.metrics import episode_metrics
    from sim.evaluation.score import add_scores

    log = build_log({0: constant_speed_track(10.0, 0.0, 10.0, 30)}, speed_limit=8.0)
    path = log.save(tmp_path / "new.npz")
    m = episode_metrics(load_episode_log(path))
    # 10 m/s on an 8 m/s road the whole time: 1 - 2 / 2.23.
    assert m["speed_limit_compliance"] == pytest.approx(1.0 - 2.0 / 2.23, abs=1e-3)
    _rewrite_as(path, 1, drop=("lane_speed_limit",))
    old = load_episode_log(path)
    assert np.isnan(old["lane_speed_limit"]).all() and len(old["lane_speed_limit"]) == len(old["lane_width"])
    m = episode_metrics(old)
    assert m["speed_limit_compliance"] is None and m["drivable_area_ok"] is True
    assert add_scores([dict(m, scenario="s", seed=0, policy="p")])[0]["cls"] is None  # not scored, not guessed
    _rewrite_as(path, 99)
    with pytest.raises(ValueError, match="format version 99, this code reads 1, 2, 3; re-run"):
        load_episode_log(path)


def test_format_2_logs_load_without_realised_motion_and_judge_comfort_from_speed(tmp_path):
    from sim.evaluation.metrics import COMFORT_FROM_REALISED, COMFORT_FROM_SPEED, episode_metrics

    log = build_log({0: constant_speed_track(10.0, 0.0, 10.0, 30)}, warmup_steps=15, realised=True)
    path = log.save(tmp_path / "new.npz")
    assert episode_metrics(load_episode_log(path))["comfort_source"] == COMFORT_FROM_REALISED
    _rewrite_as(path, 2, drop=("ego_realised",))
    old = load_episode_log(path)
    assert old["ego_realised"].shape == (30, 2) and np.isnan(old["ego_realised"]).all()
    assert episode_metrics(old)["comfort_source"] == COMFORT_FROM_SPEED
