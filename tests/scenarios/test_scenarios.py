import pytest

from scenarios import DEFAULT_RUN_SCENARIOS, SCENARIOS, InteractionLevel, Route, Scenario, TrafficSettings, get_scenario, parse_scenarios
from sim.cli import main as cli_main


def test_catalogue_has_the_required_scenes_and_levels():
    for name in ("highway", "highway-dense", "merge", "roundabout", "intersection"):
        assert name in SCENARIOS
    assert SCENARIOS["highway"].level is InteractionLevel.SLIGHT
    assert SCENARIOS["intersection"].level is InteractionLevel.STRONG
    assert SCENARIOS["intersection"].env_id == "intersection-v2"
    assert SCENARIOS["merge"].env_id == "merge-generic-v1"
    assert SCENARIOS["roundabout"].env_id == "roundabout-generic-v1"


def test_env_config_runs_at_10_hz_with_continuous_ego():
    for s in SCENARIOS.values():
        cfg = s.env_config()
        assert cfg["simulation_frequency"] == cfg["policy_frequency"] == 10
        assert cfg["action"]["type"] == "ContinuousAction"
        assert cfg["duration"] == s.duration_s
    assert SCENARIOS["intersection"].env_config()["initial_vehicle_count"] == 10
    assert SCENARIOS["intersection"].env_config()["destination"] == "o1"


def test_unknown_scenario_lists_known_names():
    with pytest.raises(ValueError, match="known scenarios: highway"):
        get_scenario("motorway")
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        parse_scenarios("highway,nope")
    assert [s.name for s in parse_scenarios("merge, highway")] == ["merge", "highway"]
    assert len(parse_scenarios(None)) == len(SCENARIOS)


def test_closed_loop_default_is_the_five_original_scenes():
    """`pioformer run` / `compare` default: the original five; `all` is every scene, dense ones included."""
    assert DEFAULT_RUN_SCENARIOS == ("highway", "highway-dense", "merge", "roundabout", "intersection")
    assert [s.name for s in parse_scenarios(None, default=DEFAULT_RUN_SCENARIOS)] == list(DEFAULT_RUN_SCENARIOS)
    assert [s.name for s in parse_scenarios("all", default=DEFAULT_RUN_SCENARIOS)] == list(SCENARIOS)
    assert len(SCENARIOS) > len(DEFAULT_RUN_SCENARIOS)


def test_bad_definitions_are_rejected_with_the_field_named():
    with pytest.raises(ValueError, match="duration_s"):
        Scenario("x", "highway-v0", "d", InteractionLevel.SLIGHT, duration_s=0)
    with pytest.raises(ValueError, match="spawn_probability"):
        Scenario("x", "highway-v0", "d", InteractionLevel.SLIGHT, traffic=TrafficSettings(spawn_probability=2))
    with pytest.raises(ValueError, match="level"):
        InteractionLevel.parse("extreme")


def test_adding_a_scenario_is_one_definition():
    s = Scenario("exit", "exit-v1", "motorway exit", InteractionLevel.MODERATE,
                 traffic=TrafficSettings(vehicles_count=20), route=Route(destination="2"))
    assert s.env_config()["vehicles_count"] == 20 and s.steps == 200


def test_cli_lists_scenarios_and_every_command(capsys):
    assert cli_main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in SCENARIOS)
    assert cli_main(["--help"]) == 0
    out = capsys.readouterr().out
    for command in ("generate", "train", "evaluate", "run", "compare", "report", "bench"):
        assert command in out
    assert cli_main(["no-such-command"]) == 2


def test_behaviour_mix_is_validated_and_listed():
    from scenarios.types import AGGRESSIVE_VEHICLE, DEFENSIVE_VEHICLE

    with pytest.raises(ValueError, match="behaviour_mix"):
        TrafficSettings(behaviour_mix=((AGGRESSIVE_VEHICLE, 0.7), (DEFENSIVE_VEHICLE, 0.5))).validate("x")
    with pytest.raises(ValueError, match="dotted class paths"):
        TrafficSettings(behaviour_mix=(("Aggressive", 0.5),)).validate("x")
    s = get_scenario("highway-cutin")
    assert s.summary()["traffic"]["behaviour_mix"] == [[p, share] for p, share in s.traffic.behaviour_mix]
