"""The experiment file: parsed and validated (unknown names are named with the known ones); the
shipped default judges a run as the comparison always has; compare and report read --experiment."""
import json
from pathlib import Path

import pytest

from sim import cli
from sim.evaluation.compare import comparison
from sim.evaluation.experiment_file import ExperimentFileError, load_experiment, parse_experiment_text
from sim.evaluation.report import build_report, rate_axis_top

REPO = Path(__file__).resolve().parents[3]
COMPARE_100 = REPO / "results" / "compare-100" / "experiment.toml"
MINIMAL = """
[policies]
primary = "pioformer-planner"
opponents = ["cv-planner"]
reference = "idm"
[headroom]
floor = "cv-planner"
ceiling = "oracle-planner"
"""


SEEDS = 60


def fixture_rows() -> list[dict]:
    """Two scenes (intersection: strong, merge: moderate) x 5 policies x 60 seeds, hand-built
    (over 50 pairs: scipy's Wilcoxon test takes its normal approximation, not a slow permutation test)."""
    rows = []
    for scenario, level in (("intersection", "strong"), ("merge", "moderate")):
        for s in range(SEEDS):
            base = {"scenario": scenario, "level": level, "seed": 100000 + s, "drivable_area_ok": True,
                    "driving_direction_score": 1.0, "ttc_ok": s % 3 != 0, "speed_limit_compliance": 1.0,
                    "comfortable": s % 4 != 0, "progress_m": 80.0 + s, "collision_types": [],
                    "at_fault_collision_types": []}
            hit = {"pioformer-planner": s % 12 == 0, "cv-planner": s % 12 < 6, "oracle-planner": False,
                   "pdm-closed": s % 12 < 4, "idm": s % 12 == 1}
            for policy, collided in hit.items():
                progress = {"cv-planner": 60.0, "pdm-closed": 70.0}.get(policy, 80.0) + s
                rows.append(dict(base, policy=policy, ego_collision=collided, at_fault_collision=collided,
                                 progress_m=progress, key=f"{scenario}__{policy}__seed{100000 + s}"))
    return rows


#: The fixture's target verdicts as the comparison has always judged them.
EXPECTED_TARGETS = [
    ("intersection", "at-fault collisions <= 2%", "8.3%", "[3.6%, 18.1%]", "missed", "+6.3 points"),
    ("intersection", "comfort >= 95%", "75.0%", "[62.8%, 84.2%]", "missed", "-20.0 points"),
    ("intersection", "CLS >= pdm-closed's (paired difference)", "+24.3", "[+15.0, +34.6]", "confirmed", None),
    ("merge", "0 at-fault collisions", "8.3%", "[3.6%, 18.1%]", "missed", "+8.3 points"),
    ("merge", "comfort >= 95%", "75.0%", "[62.8%, 84.2%]", "missed", "-20.0 points"),
    ("merge", "CLS >= pdm-closed's (paired difference)", "+24.3", "[+15.0, +34.6]", "confirmed", None),
    ("strong level", "headroom captured (ego_collision) >= 50%", "83.3%", "[68.8%, 96.2%]", "confirmed", None),
    ("strong level", "headroom captured (progress_m) >= 50%", "100.0%", "[100.0%, 100.0%]", "confirmed", None),
]


def test_the_shipped_default_names_the_policies_and_targets():
    e = load_experiment()
    assert (e.primary, e.opponents, e.reference) == ("pioformer-planner", ("ctn-planner", "cv-planner", "pdm-closed"),
                                                     "idm")
    assert (e.floor, e.ceiling) == ("cv-planner", "oracle-planner")
    assert e.policies == ("pioformer-planner", "ctn-planner", "cv-planner", "pdm-closed", "idm")
    assert len(e.targets) == 6 and len(e.before_after_targets) == 4
    # compare-100's own file is the same experiment.
    assert load_experiment(COMPARE_100).targets == e.targets


def test_the_default_judges_as_the_comparison_always_has():
    comp = comparison(fixture_rows(), load_experiment())
    got = [(t["scenario"], t["target"], t["value"], t["interval"], t["verdict"], t["miss"]) for t in comp["targets"]]
    assert got == EXPECTED_TARGETS
    first = comp["primary"]["by_scenario"]["intersection"][0]
    assert (first["versus"], first["metric"], first["discordant"]) == ("cv-planner", "at_fault_collision", [0, 25])
    assert first["p"] == pytest.approx(2.0 ** -24) and first["p_holm"] == pytest.approx(2.0 ** -23)
    assert comp["baseline"] == "idm" and "minus_idm" in comp["by_scenario"][0]


@pytest.mark.parametrize("entry, text, named", [
    ("policies.primary", MINIMAL.replace('primary = "pioformer-planner"', 'primary = "pioformer"'), "pioformer"),
    ("policies.opponents", MINIMAL.replace('["cv-planner"]', '["cv-planer"]'), "cv-planer"),
    ("headroom.ceiling", MINIMAL.replace('"oracle-planner"', '"oracle"'), "oracle"),
])
def test_an_unknown_policy_is_named_with_the_known_ones(entry, text, named):
    with pytest.raises(ExperimentFileError) as err:
        parse_experiment_text(text, "x.toml")
    message = str(err.value)
    assert message.startswith(f"x.toml: {entry}: unknown policy {named!r}; known: ")
    assert "pioformer-planner" in message and "idm" in message and "pdm-closed" in message


def test_an_unknown_metric_scene_or_missing_versus_is_named():
    def fails(target: str) -> str:
        with pytest.raises(ExperimentFileError) as err:
            parse_experiment_text(MINIMAL + "[[targets]]\n" + target, "x.toml")
        return str(err.value)

    message = fails('metric = "collision_rate"\ncomparison = "<="\nthreshold = 0.1\n')
    assert message.startswith("x.toml: targets[0].metric: unknown metric 'collision_rate'; known: ")
    assert "at_fault_collision" in message and "headroom.ego_collision" in message
    message = fails('metric = "comfortable"\ncomparison = ">="\nthreshold = 0.9\nwhere = ["motorway"]\n')
    assert "targets[0].where: unknown scene 'motorway'" in message and "roundabout" in message
    assert "targets[0].versus: missing or not a string" in fails('metric = "cls"\ncomparison = ">="\nthreshold = 0\n')
    assert "unknown comparison '<'" in fails('metric = "comfortable"\ncomparison = "<"\nthreshold = 0.9\n')
    assert "unknown scope 'episode'" in fails('metric = "comfortable"\nscope = "episode"\ncomparison = ">="\n'
                                              'threshold = 0.9\n')
    with pytest.raises(ExperimentFileError, match="not valid TOML"):
        parse_experiment_text("[policies\n", "x.toml")
    with pytest.raises(ExperimentFileError, match="no such experiment file"):
        load_experiment("/nonexistent/experiment.toml")


def test_a_target_from_the_file_is_judged_with_its_label(tmp_path):
    text = MINIMAL + ('[[targets]]\nmetric = "ego_collision"\nscope = "level"\ncomparison = "<="\nthreshold = 0.1\n'
                      '[[targets]]\nmetric = "cls"\nversus = "idm"\ncomparison = ">="\nthreshold = -0.5\n'
                      'label = "CLS within 50 points of {versus}\'s"\nwhere = ["merge"]\n')
    comp = comparison(fixture_rows(), parse_experiment_text(text))
    got = {(t["scenario"], t["target"]): t["verdict"] for t in comp["targets"]}
    assert got == {("merge", "CLS within 50 points of idm's"): "confirmed",
                   ("moderate level", "ego collisions <= 10%"): "met", ("strong level", "ego collisions <= 10%"): "met"}


def _jsonl_run(tmp_path: Path) -> Path:
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in fixture_rows()))
    return tmp_path


def test_compare_without_an_experiment_writes_what_the_default_judges(tmp_path, monkeypatch):
    from sim.evaluation import experiment

    tasks = []
    monkeypatch.setattr(experiment, "run_grid", lambda t, out_dir, **kw: (tasks.append(t), (0, 0))[1])
    monkeypatch.setattr(experiment, "finish_run", lambda *a, **kw: None)
    outputs = []
    for extra in ([], ["--experiment", str(COMPARE_100)]):
        (tmp_path / str(len(outputs))).mkdir()
        run = _jsonl_run(tmp_path / str(len(outputs)))
        assert cli.main(["compare", "--scenarios", "intersection,merge", "--episodes", "1", "--out", str(run)]
                        + extra) == 0
        outputs.append(json.loads((run / "comparison.json").read_text()))
    assert outputs[0] == outputs[1]
    assert [(t["scenario"], t["target"], t["verdict"]) for t in outputs[0]["targets"]] == [
        t[:2] + (t[4],) for t in EXPECTED_TARGETS]
    # With no --policies, compare runs the experiment's primary policy, its opponents and its reference.
    assert sorted({t.policy for t in tasks[0]}) == sorted(load_experiment().policies)


def test_compare_and_report_refuse_an_unknown_policy_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(MINIMAL.replace('reference = "idm"', 'reference = "IDM"'))
    (tmp_path / "run").mkdir()
    run = _jsonl_run(tmp_path / "run")
    assert cli.main(["report", str(run), "--no-gif", "--experiment", str(bad)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "policies.reference: unknown policy 'IDM'; known: " in err and "Traceback" not in err


def test_the_report_opens_with_its_findings_in_plain_sentences(tmp_path):
    md = build_report(_jsonl_run(tmp_path), gifs=False).with_suffix(".md").read_text()
    sections = [line[3:] for line in md.splitlines() if line.startswith("## ")]
    assert sections[:3] == ["Findings", "Run", "Targets"]
    findings = md.split("## Findings", 1)[1].split("## Run", 1)[0]
    assert "Strong interaction (intersection, 300 episodes)." in findings
    assert "pioformer-planner collides less than cv-planner: 8.3% against 50.0% of 60 paired episodes" in findings
    assert ("Of the headroom between cv-planner (floor) and oracle-planner (ceiling), pioformer-planner captures "
            "83.3% [68.8%, 96.2%] in collisions") in findings
    assert "headroom captured (ego_collision) >= 50%: confirmed" in findings
    assert "Of 8 targets of pioformer-planner" in findings and "| intersection |" not in findings


def test_rate_charts_are_scaled_to_the_data_and_wide(tmp_path):
    from PIL import Image

    assert rate_axis_top(0.24) == pytest.approx(0.3) and rate_axis_top(0.2) == pytest.approx(0.25)
    assert rate_axis_top(0.0) == pytest.approx(0.05) and rate_axis_top(0.97) == 1.0
    run = _jsonl_run(tmp_path)
    build_report(run, gifs=False)
    for name in ("bar_ego_collision_by_level.png", "bar_comfortable.png", "dist_progress_m.png"):
        with Image.open(run / "report_files" / name) as im:
            assert im.size[0] >= 800, name


def test_report_keeps_a_gif_whose_log_is_missing(tmp_path):
    """--keep-gifs: a chosen episode without its log keeps the GIF already in report_files/."""
    from PIL import Image

    from sim.evaluation.report import gif_candidates

    run = _jsonl_run(tmp_path)
    rows = [dict(r, log=f"logs/{r['key']}.npz") for r in fixture_rows()]
    (run / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    chosen = [candidates[0] for _, candidates in gif_candidates(rows)]
    (run / "report_files").mkdir()
    for r in chosen:
        Image.new("RGB", (4, 4)).save(run / "report_files" / f"{r['key']}.gif", format="GIF")
    md = build_report(run, gifs=True, keep_gifs=True).with_suffix(".md").read_text()
    images = [line for line in md.splitlines() if line.startswith("![") and ".gif)" in line]
    assert len(images) == len(chosen) > 0
    assert all("(its log is not kept; the GIF already in report_files/)" in line for line in images)
    assert not (run / "logs").exists()  # nothing was re-simulated


def test_the_progress_reference_is_named_and_checked():
    assert load_experiment().progress_reference == "free-flow"
    assert parse_experiment_text(MINIMAL, "x.toml").progress_reference == "free-flow"  # the default
    named = parse_experiment_text(MINIMAL + '[progress]\nreference = "free-flow"\n', "x.toml")
    assert named.progress_reference == "free-flow"
    for text, message in (('[progress]\nreference = "idm"\n', "x.toml: progress.reference: unknown progress "
                                                              "reference 'idm'; known: free-flow"),
                          ('[progress]\nminimum = 2\n', "x.toml: progress.minimum: unknown key; known: reference")):
        with pytest.raises(ExperimentFileError) as err:
            parse_experiment_text(MINIMAL + text, "x.toml")
        assert str(err.value) == message
