"""Settings loading: source order, value parsing, one-line errors, schema units and ranges."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from settings import (
    Settings,
    SettingsError,
    json_schema,
    load_settings,
    parse_value,
    to_json,
    to_toml,
)

NO_ENV: dict[str, str] = {}


def _error(**kwargs) -> str:
    with pytest.raises(SettingsError) as caught:
        load_settings(**{"env": NO_ENV, **kwargs})
    message = str(caught.value)
    assert "\n" not in message, message
    return message


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "match.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_defaults_are_valid_and_match_the_design():
    """With no sources the embedded defaults validate and give DESIGN's match length and team."""
    s = load_settings(env=NO_ENV)
    assert s == Settings()
    assert s.match.duration_s == 240.0
    assert s.team == "blue" and s.backend == "pybullet" and s.sim.gui is False


def test_each_source_overrides_the_previous(tmp_path):
    """Config < env < --set < CLI options: each later source wins over the one before."""
    cfg = _config(tmp_path, "seed = 1\nteam = 'red'\n[match]\nduration_s = 100\n"
                            "[sim]\nsolver_iterations = 200\n[strategy]\nstatic_only = true\n")
    assert load_settings(cfg, env=NO_ENV).match.duration_s == 100
    env = {"APP_MATCH__DURATION_S": "110", "APP_SEED": "2"}
    s = load_settings(cfg, env=env)
    assert (s.match.duration_s, s.seed, s.team) == (110, 2, "red")
    s = load_settings(cfg, ["match.duration_s=120", "team=blue"], env=env)
    assert (s.match.duration_s, s.seed, s.team) == (120, 2, "blue")
    s = load_settings(cfg, ["match.duration_s=120"], env=env,
                      cli={"duration": 130, "seed": 3, "strategy": "seed", "team": None})
    assert (s.match.duration_s, s.seed, s.strategy.name, s.team) == (130, 3, "seed", "red")
    assert s.sim.solver_iterations == 200, "an untouched config value survives the later sources"
    assert s.strategy.static_only is True


def test_later_set_wins_over_earlier_set():
    """Two --set of the same key: the last one counts."""
    s = load_settings(overrides=["seed=4", "seed=5"], env=NO_ENV)
    assert s.seed == 5


def test_env_nests_with_double_underscore():
    """APP_GROUP__FIELD sets group.field, APP_FIELD a top-level field; other vars are ignored."""
    env = {"APP_MATCH__DURATION_S": "120", "APP_TEAM": "red", "APP_SIM__GUI": "true",
           "APP_STRATEGY__PARAMS__LOOKAHEAD": "3", "HOME": "/root", "PATH": "/bin"}
    s = load_settings(env=env)
    assert (s.match.duration_s, s.team, s.sim.gui) == (120, "red", True)
    assert s.strategy.params == {"lookahead": 3}


def test_set_parses_numbers_bools_lists_and_strings():
    """--set values parse as TOML values when they can, else as plain strings."""
    s = load_settings(overrides=["strategy.name=seed", "sim.gui=true", "seed=7",
                                 "arena.goal_platform_xy=[0.5,-0.2]", "match.duration_s=1.5e2",
                                 "strategy.params={a = 1, b = 'x'}", "strategy.params.c=hi there"],
                      env=NO_ENV)
    assert s.strategy.name == "seed" and s.sim.gui is True and s.seed == 7
    assert s.arena.goal_platform_xy == (0.5, -0.2)
    assert s.match.duration_s == 150.0
    assert s.strategy.params == {"a": 1, "b": "x", "c": "hi there"}
    assert parse_value("1\nw = 2") == "1\nw = 2", "a value cannot smuggle in another key"
    assert parse_value("'quoted'") == "quoted" and parse_value("x=1") == "x=1"


def test_unknown_key_names_it_and_lists_the_allowed_keys():
    """A misspelt key is reported dotted, with the allowed keys of its group."""
    msg = _error(overrides=["match.durration_s=120"])
    assert msg.startswith("settings: unknown key 'match.durration_s'"), msg
    assert "allowed: duration_s" in msg and "--set" in msg
    assert "unknown key 'teams'" in _error(env={"APP_TEAMS": "red"})


def test_out_of_range_names_field_value_bounds_and_unit():
    """A value out of range gives the field, the value, both bounds and the unit."""
    msg = _error(cli={"duration": -5})
    assert msg.startswith("settings: match.duration_s = -5: must be > 0 and <= 3600 [s]"), msg
    assert "(from --duration)" in msg


def test_a_fields_own_check_says_what_it_allows():
    """A value inside the field's range that its own check refuses (a far calibration view
    closer than any view may be) gets that check's words, not the range it is inside."""
    msg = _error(overrides=["calibration.far_view_distance=0.1"])
    assert msg.startswith("settings: calibration.far_view_distance = 0.1: must be 0 (every view "
                          "at view_distance) or in [0.15, 0.6] m"), msg
    assert "(from --set calibration.far_view_distance=0.1)" in msg
    assert load_settings(overrides=["calibration.far_view_distance=0"], env={}).calibration \
        .far_view_distance == 0.0


def test_wrong_type_says_what_type_is_allowed():
    """A string where a number belongs says it must be a number and gives the range."""
    msg = _error(env={"APP_MATCH__DURATION_S": "soon"})
    assert msg.startswith("settings: match.duration_s = 'soon': must be a number > 0"), msg
    assert "APP_MATCH__DURATION_S" in msg
    assert "must be true or false" in _error(overrides=["sim.gui=maybe"])
    assert "seed = 1.5: must be an integer >= 0" in _error(overrides=["seed=1.5"])
    msg = _error(overrides=["arena.goal_platform_xy=[0.5, 9]"])
    assert "arena.goal_platform_xy = [0.5, 9]: must be a list of 2 numbers, each >= -1.5" in msg


def test_bad_enum_lists_the_allowed_values():
    """An unknown team or strategy lists the allowed names."""
    msg = _error(cli={"team": "green"})
    assert msg.startswith("settings: team = 'green': allowed 'red', 'blue'"), msg
    assert "strategy.name = 'best': allowed 'seed'" in _error(cli={"strategy": "best"})


def test_cross_field_check_names_the_group():
    """The grasp-width thresholds must be ordered; the message names the group and both fields."""
    msg = _error(overrides=["tolerances.grasp_width_min=0.07"])
    assert msg.startswith("settings: tolerances: grasp_width_min (0.07) must be below"), msg


def test_several_errors_report_the_first_and_count_the_rest():
    """Three bad values: one line with the first and '(and 2 more errors)'."""
    msg = _error(overrides=["team=green", "seed=-1", "match.duration_s=0"])
    assert msg.startswith("settings: team = 'green'") and msg.endswith("(and 2 more errors)"), msg


def test_malformed_set_is_an_error():
    """--set without '=' or with an empty key part is rejected with the offending text."""
    assert "expected dotted.key=value" in _error(overrides=["seed"])
    assert "bad key 'match..duration_s'" in _error(overrides=["match..duration_s=1"])


def test_missing_config_file_names_the_file(tmp_path):
    """A config path that does not exist is reported as not found, by name."""
    missing = tmp_path / "nope.toml"
    assert _error(config=missing) == f"config file '{missing}': not found"


def test_bad_toml_names_the_file_and_line(tmp_path):
    """Unparsable TOML gives the file and the line of the problem."""
    cfg = _config(tmp_path, "seed = 1\n[match]\nduration_s 240\n")
    msg = _error(config=cfg)
    assert msg.startswith(f"config file '{cfg}': invalid TOML at line 3"), msg


def test_bad_value_in_config_file_names_the_file(tmp_path):
    """A valid TOML file with an out-of-range value names the field and the file it came from."""
    cfg = _config(tmp_path, "[robot]\nvelocity_scale = 1.5\n")
    msg = _error(config=cfg)
    assert msg == (f"settings: robot.velocity_scale = 1.5: must be > 0 and <= 1 [1] "
                   f"(from config file '{cfg}')")


def test_toml_and_json_dumps_round_trip():
    """to_toml and to_json parse back to the same settings."""
    params = "strategy.params={k = 2.5, name = 'a\"b'}"
    s = load_settings(overrides=["team=red", params], env=NO_ENV)
    assert Settings.model_validate(tomllib.loads(to_toml(s))) == s
    assert Settings.model_validate(json.loads(to_json(s))) == s


def _numeric_properties(schema: dict):
    """(group, field, property schema) for every number, integer or list-of-number field."""
    groups = {"Settings": schema, **schema["$defs"]}
    for group, node in groups.items():
        for name, prop in node.get("properties", {}).items():
            items = prop.get("prefixItems", [prop])
            if all(i.get("type") in ("number", "integer") for i in items):
                yield group, name, prop, items


def test_schema_has_unit_and_range_for_every_numeric_field():
    """Every numeric field's description starts with its [unit] and every number has both bounds."""
    fields = list(_numeric_properties(json_schema()))
    assert len(fields) > 40, "the walk found the numeric fields"
    for group, name, prop, items in fields:
        assert prop.get("description", "").startswith("["), f"{group}.{name} has no unit"
        for item in items:
            assert {"minimum", "exclusiveMinimum"} & item.keys(), f"{group}.{name}: no lower bound"
            assert {"maximum", "exclusiveMaximum"} & item.keys(), f"{group}.{name}: no upper bound"


def test_every_field_has_a_description():
    """Every field of every group, numeric or not, carries a description."""
    schema = json_schema()
    for group, node in {"Settings": schema, **schema["$defs"]}.items():
        for name, prop in node.get("properties", {}).items():
            assert prop.get("description"), f"{group}.{name} has no description"


def test_every_allowed_strategy_name_is_registered():
    """Each strategy name the settings accept builds a registered strategy (no dangling name)."""
    from typing import get_args

    from settings.model import StrategySettings
    from states.strategies import get_strategy

    for name in get_args(StrategySettings.model_fields["name"].annotation):
        strategy = get_strategy(name)(Settings())
        assert strategy.name == name
