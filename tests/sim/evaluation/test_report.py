"""The report builds from saved logs alone; n/a instead of NaN; targets; a real browser loads it."""
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sim.evaluation.aggregate import mean, paired_differences, rate
from sim.evaluation.report import build_report, gif_candidates
from sim.evaluation.experiment_file import load_experiment
from sim.evaluation.verdicts import target_verdicts
from sim.loop.run_dir import episode_key
from tests.sim.episode_fixtures import build_log, constant_speed_track

CHROMIUM = Path("/usr/bin/chromium")


def _saved_run(tmp_path, with_collision=True):
    steps = 40
    ego = constant_speed_track(0.0, 0.0, 20.0, steps)
    lead = constant_speed_track(30.0, 0.0, 10.0 if with_collision else 20.0, steps)
    crashed = {0: 25, 1: 25} if with_collision else {}
    preds = {s: np.repeat(np.stack([ego[s + 1:s + 31, :2], lead[s + 1:s + 31, :2]])[:, None], 6, axis=1)
             for s in range(5)}
    logs = tmp_path / "logs"
    build_log({0: ego, 1: lead}, crashed=crashed, predictions=preds, policy="cv-planner").save(logs / "a.npz")
    build_log({0: ego}, policy="idm").save(logs / "b.npz")
    return tmp_path


def test_report_builds_from_saved_logs_alone(tmp_path):
    run = _saved_run(tmp_path)
    html_path = build_report(run, gifs=True)
    html = html_path.read_text()
    md = (run / "report.md").read_text()
    assert "<table>" in html and "Per scenario" in html and "Per interaction level" in html
    assert html.count("data:image/png;base64,") >= 6 and "data:image/gif;base64," in html
    assert "first at-fault collision" in html and "first at-fault collision" in md
    assert "issue #" not in md and "Collisions by type" in md and "ACTIVE_FRONT (at fault)" in md
    assert "stopped in a junction (at fault)" in md  # a STOPPED_EGO line of its own
    assert "| test | cv-planner | 1 | 100 %" in md  # the one cv-planner episode collided
    assert "n/a (1 missing)" in md  # idm made no predictions: shown, not averaged as NaN
    assert "nan" not in md.lower().replace("nan ", "")
    assert list((run / "report_files").glob("*.gif"))


def test_missing_run_directory_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="pioformer run"):
        build_report(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no episodes.jsonl"):
        build_report(tmp_path / "empty")


def test_intervals_and_paired_differences():
    r = rate([True, False, None, False])
    assert r.value == pytest.approx(1 / 3) and r.n == 3 and r.missing == 1 and 0 < r.low < r.value < r.high < 1
    m = mean([1.0, 2.0, 3.0, None])
    assert m.value == 2.0 and m.missing == 1 and m.low < 2.0 < m.high
    assert mean([None]).format() == "n/a (1 missing)"
    rows = [{"policy": "idm", "seed": s, "progress_m": 100.0, "ego_collision": False} for s in range(3)]
    rows += [{"policy": "cv-planner", "seed": s, "progress_m": 90.0 + s, "ego_collision": s == 0} for s in range(3)]
    diffs = {d.metric: d.estimate for d in paired_differences(rows, "cv-planner", "idm")}
    assert diffs["progress_m"].value == pytest.approx(-9.0) and diffs["progress_m"].n == 3
    assert diffs["ego_collision"].value == pytest.approx(1 / 3) and diffs["ego_collision"].high <= 1.0


def test_targets_get_confirmed_met_or_missed():
    rows = []
    for s in range(100):
        rows.append({"scenario": "highway", "policy": "pioformer-planner", "seed": s, "level": "slight",
                     "at_fault_collision": False, "comfortable": s != 0})
        rows.append({"scenario": "intersection", "policy": "pioformer-planner", "seed": s, "level": "strong",
                     "at_fault_collision": s < 3, "comfortable": s >= 10})
    checks = {(c["scenario"], c["target"]): c for c in target_verdicts(rows, ["highway", "intersection"], load_experiment())}
    # 0 of 100: the point meets a zero target, the interval [0, 3.7 %] cannot confirm it.
    assert checks[("highway", "0 at-fault collisions")]["verdict"] == "met"
    # 99 of 100 comfortable: Wilson [94.6 %, 99.8 %]: met, not confirmed.
    assert checks[("highway", "comfort >= 95%")]["verdict"] == "met"
    assert checks[("intersection", "at-fault collisions <= 2%")]["verdict"] == "missed"
    assert checks[("intersection", "at-fault collisions <= 2%")]["miss"] == "+1.0 points"
    assert checks[("intersection", "comfort >= 95%")]["verdict"] == "missed"
    rows = [{"scenario": "merge", "policy": "pioformer-planner", "seed": s, "comfortable": True} for s in range(100)]
    assert target_verdicts(rows, ["merge"], load_experiment())[0]["verdict"] == "confirmed"  # Wilson low 96.3 % >= 95 %


def test_gif_choice():
    rows = [{"log": "a", "policy": "pioformer-planner", "ego_collision": True, "at_fault_collision": True,
             "progress_m": 5.0},
            {"log": "b", "policy": "pioformer-planner", "ego_collision": False, "progress_m": 50.0,
             "comfortable": False, "comfort_worst_excess": 0.5},
            {"log": "c", "policy": "pioformer-planner", "ego_collision": False, "progress_m": 60.0,
             "comfortable": True, "comfort_worst_excess": 0.0}]
    chosen = [(why.split()[0], [r["log"] for r in candidates]) for why, candidates in gif_candidates(rows)]
    # The typical episode is neither the first at-fault nor the worst-comfort one.
    assert chosen == [("first", ["a"]), ("worst", ["b"]), ("typical", ["c"])]


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium (Debian's chromium package)")
def test_report_opens_in_headless_chromium(tmp_path):
    run = _saved_run(tmp_path)
    html = build_report(run, gifs=True).read_text()
    probe = ("<script>window.addEventListener('load',function(){var im=document.images,ok=0;"
             "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)ok++;}"
             "document.body.setAttribute('data-images',ok+'/'+im.length);"
             "document.body.setAttribute('data-tables',document.getElementsByTagName('table').length);"
             "document.body.setAttribute('data-rows',document.getElementsByTagName('tr').length);});</script>")
    page = tmp_path / "probe.html"
    page.write_text(html.replace("</body>", probe + "</body>"))
    result = subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
         "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    dom = result.stdout
    import re

    images = re.search(r'data-images="(\d+)/(\d+)"', dom)
    assert images, f"chromium did not run the probe: {result.stderr[-500:]}"
    loaded, total = map(int, images.groups())
    assert total >= 7 and loaded == total
    assert int(re.search(r'data-tables="(\d+)"', dom).group(1)) >= 2
    assert int(re.search(r'data-rows="(\d+)"', dom).group(1)) >= 4


def test_solver_failures_are_counted_in_the_report(tmp_path):
    log = build_log({0: constant_speed_track(0.0, 0.0, 10.0, 30)}, policy="cv-planner")
    log.meta["fallback_names"].append("exception_previous_shifted")
    log.arrays["plan_fallback"][[5, 6]] = len(log.meta["fallback_names"]) - 1
    log.meta["events"] += [{"step": 5, "kind": "solver_error", "error": "RuntimeError: x"},
                           {"step": 6, "kind": "solver_error", "error": "RuntimeError: x"}]
    log.save(tmp_path / "logs" / "fb.npz")
    md = (build_report(tmp_path, gifs=False).with_suffix(".md")).read_text()
    assert "Planner fallbacks" in md
    assert '| test | cv-planner | 0 | 2 | 2 | {"exception_previous_shifted": 2} |' in md


def test_wilson_interval_brackets_every_rate_and_charts_accept_it(tmp_path):
    for n in range(1, 31):
        for k in range(n + 1):
            e = rate([True] * k + [False] * (n - k))
            assert e.low <= e.value <= e.high and 0.0 <= e.low and e.high <= 1.0
    # Three collision-free episodes per group (the main job's shape) chart without error.
    for seed in range(3):
        build_log({0: constant_speed_track(0.0, 0.0, 10.0, 25)}, policy="idm").save(tmp_path / "logs" / f"{seed}.npz")
    assert build_report(tmp_path, gifs=False).is_file()


def test_report_declares_primary_comparisons_and_shows_headroom_and_cls(tmp_path):
    rows = []
    for s in range(12):
        base = {"scenario": "intersection", "level": "strong", "seed": 100000 + s, "drivable_area_ok": True,
                "driving_direction_score": 1.0, "ttc_ok": True, "speed_limit_compliance": 1.0,
                "comfortable": True, "progress_m": 80.0}
        rows.append(dict(base, policy="pioformer-planner", ego_collision=s == 0, at_fault_collision=s == 0,
                         collision_types=["ACTIVE_FRONT"] if s == 0 else [],
                         at_fault_collision_types=["ACTIVE_FRONT"] if s == 0 else []))
        rows.append(dict(base, policy="cv-planner", ego_collision=s < 8, at_fault_collision=s < 8, progress_m=60.0))
        rows.append(dict(base, policy="oracle-planner", ego_collision=False, at_fault_collision=False))
        rows.append(dict(base, policy="idm", ego_collision=False, at_fault_collision=False))
    for r in rows:  # a well-formed line names its episode
        r["key"] = episode_key(r["scenario"], r["policy"], r["seed"])
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    md = build_report(tmp_path, gifs=False).with_suffix(".md").read_text()
    assert "## Primary comparisons" in md and "Declared before the run (the experiment file)" in md and "p (Holm)" in md
    assert "| intersection | pioformer-planner - cv-planner | at_fault_collision | 12 |" in md
    assert "headroom captured: ego_collision" in md
    # (cv 67 % - pioformer 8 %) / (cv 67 % - oracle 0 %) = 7 / 8.
    assert "| intersection | pioformer-planner | 12 |" in md and "88% [" in md
    assert "progress is measured against idm" in md
    # Lines: STOPPED_EGO, stopped in a junction, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL.
    assert "| intersection | pioformer-planner | 12 | 0 (0) | 0 (0) | 0 (0) | 0 (0) | 1 (1) | 0 (0) |" in md
    assert "ego collision rate per interaction level" in md


@pytest.mark.parametrize("policy", ["idm", pytest.param("cv-planner", marks=pytest.mark.slow)])
def test_gif_episodes_without_logs_are_re_simulated_from_their_seeds(policy, tmp_path, capsys):
    """A run kept as episodes.jsonl alone (the committed grid): the report re-runs the chosen episodes
    from their seeds; the re-simulated log equals the lost one; a line it cannot reproduce (a run from
    another machine) is named, and the figure's next candidate is drawn instead, the caption saying so."""
    from sim.loop.episode_log import load_episode_log
    from sim.loop.run_dir import EPISODES_FILE
    from sim.evaluation.experiment import run_grid
    from sim.loop.runner import EpisodeTask

    run_grid([EpisodeTask("merge", policy, seed, 24) for seed in (100003, 100004)], tmp_path,
             progress=False)  # 5 policy steps each
    originals = {p: load_episode_log(p)["state"] for p in (tmp_path / "logs").glob("*.npz")}
    lines = [json.loads(x) for x in (tmp_path / EPISODES_FILE).read_text().splitlines()]

    def write_lines() -> None:
        (tmp_path / EPISODES_FILE).write_text("".join(json.dumps(x) + "\n" for x in lines))

    for line in lines:  # so the scene has one figure, the typical episode (re-simulation checks no comfort)
        line["comfortable"] = True
    write_lines()

    def lost_logs_report() -> str:
        for p in originals:
            p.unlink(missing_ok=True)
        return build_report(tmp_path, gifs=True).read_text()

    html = lost_logs_report()
    assert "re-simulated from its seed" in html and "data:image/gif;base64," in html
    (drawn,) = [p for p in originals if p.is_file()]  # the typical episode
    np.testing.assert_array_equal(load_episode_log(drawn)["state"], originals[drawn])

    for line in lines:
        line["progress_m"] += 1.0 if (tmp_path / line["log"]) == drawn else 0.0
    write_lines()
    html = lost_logs_report()
    tampered = next(x for x in lines if (tmp_path / x["log"]) == drawn)
    assert "differs from its line: progress_m" in capsys.readouterr().err
    assert f"{policy} / seed {tampered['seed']} did not reproduce on this machine" in html
    assert "data:image/gif;base64," in html and not drawn.is_file()

    for line in lines:
        line["progress_m"] += 1.0
    write_lines()
    assert "data:image/gif;base64," not in lost_logs_report()  # no candidate reproduces: no GIF


def test_run_paragraph_gives_each_policys_seeds_when_a_pass_is_unfinished():
    """A grid resumed in passes: the Run paragraph says which seeds and how many episodes a
    scenario each policy has, in one sentence when they all agree."""
    from sim.evaluation.report import _seed_note

    def rows(policy, seeds, scenarios=("highway", "merge")):
        return [{"policy": policy, "scenario": s, "seed": seed} for s in scenarios for seed in seeds]

    even = rows("cv-planner", range(100000, 100020)) + rows("idm", range(100000, 100020))
    assert _seed_note(even, ["cv-planner", "idm"]) == " Seeds 100000-100019, 20 episodes a scenario."
    uneven = even + [{"policy": "cv-planner", "scenario": "highway", "seed": 100020}]
    assert _seed_note(uneven, ["cv-planner", "idm", "oracle-planner"]) == (
        " cv-planner: seeds 100000-100020, 20-21 episodes a scenario;"
        " idm: seeds 100000-100019, 20 episodes a scenario.")
