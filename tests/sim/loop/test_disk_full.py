"""A full disk is an ordinary error: at every write path (episode logs, episodes.jsonl, the summary,
the report and its charts and GIFs, dataset shards and the manifest, lock files, checkpoints) a
write that finds no room raises atomic_io.DiskFullError naming the file, leaves what was written
before whole, and the CLI ends with one line (the file, what is safe, the command that finishes)
and EXIT_DISK_FULL, no traceback; once there is room the same command finishes the work, each
episode once. The episodes are hand-built logs (tests/sim/episode_fixtures.py), not simulated;
the runs through the CLI but one, the report's and the dataset's are in the slow suite (their
imports and metrics take a second or more each)."""
import errno
import json
import os

import numpy as np
import pytest

from atomic_io import DiskFullError, write_atomic, write_text_atomic
from atomic_io.dir_lock import acquire
from sim import cli
from sim.loop import runner
from sim.loop.run_dir import EPISODES_FILE, SUMMARY_FILE, append_episode
from sim.loop.run_lock import RUN_LOCK_FILE
from tests.disk_full import FullDisk
from tests.sim.episode_fixtures import build_log, constant_speed_track

#: Steps of a hand-built episode: enough for the metrics, few enough to be instant.
FAKE_STEPS = 30
#: The grid of the CLI tests: 1 scene x 1 policy x EPISODES seeds.
EPISODES = 3
FIRST_SEED = 100_000


def _fake_episode(task, scenario):
    """A two-vehicle episode on a straight road instead of a simulated one (the runner's simulate_task)."""
    tracks = {0: constant_speed_track(0.0, 0.0, 20.0, FAKE_STEPS), 1: constant_speed_track(40.0, 4.0, 20.0, FAKE_STEPS)}
    log = build_log(tracks, policy=task.policy)
    log.meta.update(scenario=task.scenario, seed=task.seed)
    return log


@pytest.fixture
def fake_episodes(monkeypatch):
    runs = []

    def simulate(task, scenario):
        runs.append(task.key)
        return _fake_episode(task, scenario)

    monkeypatch.setattr(runner, "simulate_task", simulate)
    return runs


def _run_argv(out) -> list[str]:
    return ["run", "--scenario", "merge", "--policy", "idm", "--episodes", str(EPISODES), "--workers", "1",
            "--out", str(out), "--no-report"]


def _keys(out) -> list[str]:
    return [json.loads(line)["key"] for line in (out / EPISODES_FILE).read_text().splitlines()]


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and "episodes ->" not in line]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------------------------- atomic_io


def test_a_write_that_fills_the_disk_names_the_file_and_keeps_the_old_one(tmp_path):
    path = write_text_atomic(tmp_path / "summary.json", "old")

    def half_written(tmp: str) -> None:
        with open(tmp, "w") as fh:
            fh.write("ne")
        raise RuntimeError("the writer's own error") from OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(DiskFullError) as caught:
        write_atomic(path, half_written)
    assert caught.value.path == str(path) and caught.value.errno == errno.ENOSPC
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    with pytest.raises(RuntimeError, match="other"):  # any other error is left alone
        write_atomic(path, lambda tmp: (_ for _ in ()).throw(RuntimeError("other")))


def test_a_replace_that_fills_the_disk_keeps_the_old_file(tmp_path, monkeypatch):
    path = write_text_atomic(tmp_path / "report.html", "old")
    FullDisk(monkeypatch, tmp_path, "report.html")
    with pytest.raises(DiskFullError, match="report.html"):
        write_text_atomic(path, "new")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]


def test_a_lock_that_cannot_be_written_is_not_left_behind(tmp_path, monkeypatch):
    FullDisk(monkeypatch, tmp_path, RUN_LOCK_FILE)
    with pytest.raises(DiskFullError, match=RUN_LOCK_FILE):
        acquire(tmp_path, RUN_LOCK_FILE, "pioformer run")
    assert not (tmp_path / RUN_LOCK_FILE).exists()  # else the next command would read it as held


def test_an_append_that_fills_the_disk_takes_its_part_line_back(tmp_path, monkeypatch):
    line = {"key": "merge__idm__seed1", "scenario": "merge", "policy": "idm", "seed": 1, "level": "slight"}
    append_episode(tmp_path, line)
    before = (tmp_path / EPISODES_FILE).read_bytes()
    disk = FullDisk(monkeypatch, tmp_path, EPISODES_FILE)
    with pytest.raises(DiskFullError, match=EPISODES_FILE):
        append_episode(tmp_path, dict(line, key="merge__idm__seed2", seed=2))
    assert (tmp_path / EPISODES_FILE).read_bytes() == before
    disk.free()
    append_episode(tmp_path, dict(line, key="merge__idm__seed2", seed=2))
    assert _keys(tmp_path) == ["merge__idm__seed1", "merge__idm__seed2"]


# ------------------------------------------------------------------------------ closed-loop runs


@pytest.mark.parametrize("full_file, after", [pytest.param("*.npz", 1, marks=pytest.mark.slow),
                                              pytest.param(EPISODES_FILE, 1, marks=pytest.mark.slow),
                                              (SUMMARY_FILE, 0)])
def test_run_on_a_full_disk_ends_in_one_line_and_resumes_each_episode_once(
        full_file, after, fake_episodes, tmp_path, monkeypatch, capsys):
    """The second episode's log, the second line or the summary finds no room: one line naming the
    file, what is safe and the command; the first episode's line and log are whole; once there is
    room the same command runs every other episode once."""
    out = tmp_path / "run"
    disk = FullDisk(monkeypatch, tmp_path, full_file, after=after)
    assert cli.main(_run_argv(out)) == cli.EXIT_DISK_FULL
    message = _one_line_error(capsys)
    assert message.startswith("pioformer run: error: no space left on device writing ")
    assert full_file.strip("*") in message and "run `pioformer run --scenario merge" in message
    finished = EPISODES if full_file == SUMMARY_FILE else 1
    assert f"The {finished} finished episodes in {out / EPISODES_FILE}" in message
    assert len(_keys(out)) == finished and not (out / RUN_LOCK_FILE).exists()
    assert not list(out.rglob(".*.tmp"))
    disk.free()
    assert cli.main(_run_argv(out)) == 0
    keys = _keys(out)
    assert sorted(keys) == sorted(set(keys)) and len(keys) == EPISODES
    assert all((out / "logs" / f"{k}.npz").is_file() for k in keys)
    assert (out / SUMMARY_FILE).is_file()
    assert len(fake_episodes) == EPISODES + (full_file != SUMMARY_FILE)  # only the episode cut short ran twice


def test_a_full_disk_costs_an_episode_no_attempt(fake_episodes, tmp_path, monkeypatch):
    """An episode whose log finds no room is not recorded as failed: no attempt of its MAX_ATTEMPTS."""
    from sim.loop.run_dir import read_episodes

    FullDisk(monkeypatch, tmp_path, "*.npz")
    with pytest.raises(DiskFullError):
        runner.run_tasks(runner.make_tasks(["merge"], ["idm"], 2, FIRST_SEED), tmp_path, lambda log: {},
                         progress=False)
    assert read_episodes(tmp_path) == [] and len(fake_episodes) == 1  # the sweep stopped at once


# ------------------------------------------------------------------------- report, GIFs, dataset


@pytest.mark.slow
def test_report_on_a_full_disk_keeps_the_old_report(fake_episodes, tmp_path, monkeypatch, capsys):
    from sim.evaluation import report

    out = tmp_path / "run"
    assert cli.main(_run_argv(out)) == 0
    write_text_atomic(out / "report.html", "the old report")
    monkeypatch.setattr(report, "_charts", lambda *a: [])  # the charts: a write path of their own below
    disk = FullDisk(monkeypatch, tmp_path, "report.html")
    capsys.readouterr()
    assert cli.main(["report", str(out), "--no-gif"]) == cli.EXIT_DISK_FULL
    message = _one_line_error(capsys)
    assert f"writing {out / 'report.html'}" in message and f"`pioformer report {out} --no-gif` again" in message
    assert "episodes and logs" in message and (out / "report.html").read_text() == "the old report"
    disk.free()
    assert cli.main(["report", str(out), "--no-gif"]) == 0
    assert "the old report" not in (out / "report.html").read_text()


def test_a_chart_and_a_gif_on_a_full_disk(tmp_path, monkeypatch):
    from sim.evaluation import render, report
    from sim.evaluation.document import Figure

    monkeypatch.setattr(report, "_charts", lambda *a: [Figure("t", "report_files/bar.png", b"png", "image/png")])
    monkeypatch.setattr(render, "render_frames", lambda log, config: [np.zeros((8, 8, 3), np.uint8)] * 2)
    run = tmp_path / "run"
    _fake_episode(runner.EpisodeTask("merge", "idm", 1), None).save(run / "logs" / "merge__idm__seed1.npz")
    FullDisk(monkeypatch, tmp_path, "bar.png", "*.gif")
    with pytest.raises(DiskFullError, match="bar.png"):
        report.build_report(run, gifs=False)
    with pytest.raises(DiskFullError, match="ep.gif"):
        render.write_gif(_fake_episode(runner.EpisodeTask("merge", "idm", 1), None), run / "report_files" / "ep.gif")
    assert not list(run.rglob(".*.tmp"))


def _fake_samples(scenario, seed, settings):
    from predictor.synthetic import synthetic_scene

    info = {"first_crash_step": None, "speed_clamps": 0, "speed_clamped_vehicles": 0, "towed_vehicles": 0}
    return [synthetic_scene(3, seed=seed)], info


@pytest.mark.slow
def test_generate_on_a_full_disk_keeps_its_shards_and_finishes_after(tmp_path, monkeypatch, capsys):
    from sim.data import dataset

    made = []
    monkeypatch.setattr(dataset, "episode_samples", lambda *a: made.append(a[1]) or _fake_samples(*a))
    out = tmp_path / "data"
    argv = ["generate", "--scenarios", "merge", "--episodes", "3", "--workers", "1", "--out", str(out),
            "--no-progress"]
    disk = FullDisk(monkeypatch, tmp_path, "merge-*.npz", after=1)
    assert cli.main(argv) == cli.EXIT_DISK_FULL
    message = _one_line_error(capsys)
    assert "no space left on device writing" in message and f"The shards already in {out / 'shards'}" in message
    assert len(list((out / "shards").glob("*.npz"))) == 1 and not (out / dataset.DATASET_LOCK_FILE).exists()
    disk.free()
    assert cli.main(argv) == 0
    assert len(list((out / "shards").glob("*.npz"))) == 3 and (out / "manifest.json").is_file()
    assert len(made) == 4  # the shard that found no room was made again, the first one was not


def test_a_checkpoint_that_fills_the_disk_keeps_the_old_one(tmp_path, monkeypatch):
    """torch.save writes through a Python file: its ENOSPC reaches atomic_io (torch's own file
    writer would raise a RuntimeError that does not say why)."""
    import builtins

    import torch

    from predictor import checkpoint

    path = tmp_path / "last.pt"
    checkpoint.atomic_torch_save({"w": torch.zeros(4)}, path)
    before = path.read_bytes()

    class FullFile:
        def __init__(self, name, mode):
            self.fh = builtins.open(name, mode)

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    monkeypatch.setattr(checkpoint, "open", FullFile, raising=False)
    with pytest.raises(DiskFullError, match="last.pt"):
        checkpoint.atomic_torch_save({"w": torch.ones(1000)}, path)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["last.pt"]


def test_a_full_disk_in_a_ray_worker_stops_the_sweep_and_a_dead_worker_fails_its_episode():
    """The Ray backend's results (runner._ray_result, with stand-ins for Ray's exception types): a
    task that raised DiskFullError has it raised in the driver, unwrapped from Ray's RayTaskError;
    a task whose worker died on every try becomes a failed line."""
    from types import SimpleNamespace

    class RayError(Exception):
        pass

    class RayTaskError(RayError):
        def __init__(self, cause):
            self.cause = cause

    def get(ref):
        raise ref

    fake_ray = SimpleNamespace(exceptions=SimpleNamespace(RayError=RayError, RayTaskError=RayTaskError), get=get)
    task = runner.EpisodeTask("merge", "idm", 1)
    full = DiskFullError(errno.ENOSPC, os.strerror(errno.ENOSPC), "logs/merge__idm__seed1.npz")
    with pytest.raises(DiskFullError, match="merge__idm__seed1.npz"):
        runner._ray_result(fake_ray, RayTaskError(full), task, {})
    line = runner._ray_result(fake_ray, RayError("worker died"), task, {"backend": "ray"})
    assert line["key"] == task.key and "the Ray worker running the episode died" in line["error"]
    assert line["provenance"] == {"backend": "ray", "seed": 1}
