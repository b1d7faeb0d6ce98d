"""The configuration: defaults, TOML overrides, unknown keys, and `config show` round trips."""

import tomllib
from pathlib import Path

import pytest

from cdmtool.config import Config, build, load_config, to_dict, to_toml
from cdmtool.errors import ConfigError
from cdmtool.planning.limits import MoveLimits

FILES = Path(__file__).parent / "files" / "config"


def test_defaults_are_the_prototype():
    c = load_config(None)
    assert c.planner.limits == MoveLimits(v_max=6.0, a_max=20.0, j_max=200.0, k_a=1.0, k_j=1.0)
    assert c.planner.rate_hz == 1000.0 and c.planner.sync == "phase"


def test_a_file_changes_only_its_keys():
    c = load_config(FILES / "lab.toml")
    assert c.planner.rate_hz == 500.0
    assert c.planner.limits.v_max == 4.0
    assert c.planner.limits.a_max == Config().planner.limits.a_max


@pytest.mark.parametrize("name,message", [
    ("unknown_key.toml", "unknown key 'planner.limits.v_maxx' (did you mean 'v_max'?)"),
    ("bad_value.toml", "planner.limits.a_max must be ≥ 1e-09 mm/s²"),
    ("not_toml.toml", "is not valid TOML"),
    ("missing.toml", "cannot read config"),
])
def test_bad_files_name_the_problem(name, message):
    with pytest.raises(ConfigError, match=None) as err:
        load_config(FILES / name)
    assert message in str(err.value)


def test_wrong_types_are_refused():
    with pytest.raises(ConfigError, match="planner.rate_hz must be a number"):
        build(Config, {"planner": {"rate_hz": "fast"}})
    with pytest.raises(ConfigError, match="planner.limits must be a table"):
        build(Config, {"planner": {"limits": 3}})
    with pytest.raises(ConfigError, match="planner.sync must be one of"):
        build(Config, {"planner": {"sync": "sometimes"}})


def test_show_round_trips_and_documents_every_key():
    text = to_toml(Config())
    assert build(Config, tomllib.loads(text)) == Config()
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if " = " in line and not line.startswith("#"):
            assert lines[i - 1].startswith("# "), f"{line!r} has no comment"
    assert "[mm/s]" in text and "[planner.limits]" in text and "[arm.motor]" in text
    # the frame conventions come with the arm's section
    assert "# Frames: the base frame's origin is the centre of universal joint 1" in text


def test_json_form_is_plain_values():
    d = to_dict(Config())
    assert d["planner"]["limits"]["v_max"] == 6.0


def test_control_and_sim_sections_are_shown_documented_and_read_back():
    text = to_toml(Config())
    assert "[control]" in text and "[sim]" in text
    assert "# standard deviation of the tension sensors' noise (Gaussian, seeded) [N]" in text
    c = build(Config, {"control": {"impedance": False, "damping": [0.3] * 12},
                       "sim": {"tension_noise": 0.0, "on_command_loss": "zero"}})
    assert c.control.impedance is False and c.control.damping == (0.3,) * 12
    assert c.sim.on_command_loss == "zero" and c.sim.delay_ticks == 1
    assert build(Config, tomllib.loads(to_toml(c))) == c


@pytest.mark.parametrize("data,message", [
    ({"control": {"stifness": [1.0] * 12}},
     "unknown key 'control.stifness' (did you mean 'stiffness'?)"),
    ({"control": {"inertia": [0.0] * 12}}, "control.inertia[0] must be > 0"),
    ({"control": {"damping": [0.2] * 11}}, "control.damping must have 12 values"),
    ({"sim": {"delay_ticks": 1.5}}, "sim.delay_ticks must be an integer"),
    ({"sim": {"tension_noise": -1.0}}, "sim.tension_noise must be ≥ 0 N"),
    ({"sim": {"on_command_loss": "hold"}}, "sim.on_command_loss must be one of keep, zero"),
    ({"sim": {"noise": 1.0}}, "unknown key 'sim.noise'"),
    # values that cannot be right: a drive's tension above the motor's 495 N radial load, a
    # slack threshold no cable could stay above
    ({"arm": {"max_tension": 1e9}}, "arm.max_tension must be ≤ 495 N (got 1e+09)"),
    ({"stream": {"slack_tension": 300.0}, "arm": {"max_tension": 200.0}},
     "stream.slack_tension 300 N must be below arm.max_tension 200 N"),
    ({"stream": {"deadline_miss_warn_rate": 2.0}}, "stream.deadline_miss_warn_rate must be ≤ 1"),
])
def test_bad_control_and_sim_keys_name_the_key(data, message):
    with pytest.raises(ConfigError) as err:
        build(Config, data)
    assert message in str(err.value)
