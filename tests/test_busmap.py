"""The bus map ([bus] of the config): its checks, the default map of DESIGN §2, the bus load."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import pytest
from hypothesis import given, settings as hsettings, strategies as st

from cdmtool.config import Config, build, to_toml
from cdmtool.drives.busmap import (
    BusLoad,
    BusMap,
    BusSettings,
    bus_loads,
    check_bus_loads,
    frame_bits,
)
from cdmtool.drives.c610 import COMMAND_ID_HIGH, COMMAND_ID_LOW
from cdmtool.errors import ConfigError


def _map(buses: list[list[int]], **kw) -> BusSettings:
    """Settings putting the cables of ``buses[b]`` (in order) on bus b with ESC IDs 1, 2, …"""
    cable_bus, cable_esc = [0] * 12, [0] * 12
    for b, cables in enumerate(buses):
        for k, c in enumerate(cables, 1):
            cable_bus[c - 1], cable_esc[c - 1] = b, k
    kw.setdefault("channels", tuple(f"can{b}" for b in range(len(buses))))
    return BusSettings(cable_bus=tuple(cable_bus), cable_esc_id=tuple(cable_esc), **kw)


def test_the_default_map_is_designs():
    m = BusMap(BusSettings())
    for c in range(1, 13):
        assert (m.bus_of(c), m.esc_of(c)) == ((c - 1) // 4, (c - 1) % 4 + 1)
    assert m.channels == ("can0", "can1", "can2")
    assert m.motors_on(1) == [(5, 1), (6, 2), (7, 3), (8, 4)]
    assert m.feedback_ids(2) == [0x201, 0x202, 0x203, 0x204]
    assert [f.arbitration_id for b in range(3) for f in m.command_frames(b)] == [0x200] * 3
    assert m.command_frames(2)[0].cables == (9, 10, 11, 12)
    assert [[(f.arbitration_id, f.cables) for f in m.tension_frames(b)] for b in range(3)] == [
        [(0x301, (1, 2, 3, 4))], [(0x302, (5, 6, 7, 8))], [(0x303, (9, 10, 11, 12))]]
    assert m.cable_at(0, 5) is None and m.cable_at(3, 1) is None and m.cable_at(0, 0) is None
    assert m.table.shape == (3, 9) and m.table[1, 0x203 - 0x200] == 7
    with pytest.raises(ValueError):
        m.table[0, 0] = 1
    with pytest.raises(ValueError, match="cables are 1–12"):
        m.bus_of(13)


def test_command_frames_carry_esc_ids_1_to_4_and_5_to_8():
    s = BusSettings(channels=("a", "b"), cable_bus=(0,) * 6 + (1,) * 6,
                    cable_esc_id=(1, 2, 3, 4, 5, 6, 8, 7, 3, 2, 1, 5))
    m = BusMap(s)
    assert m.command_frames(0) == ((COMMAND_ID_LOW, (1, 2, 3, 4)),
                                   (COMMAND_ID_HIGH, (5, 6, 0, 0)))
    assert m.command_frames(1) == ((COMMAND_ID_LOW, (11, 10, 9, 0)),
                                   (COMMAND_ID_HIGH, (12, 0, 8, 7)))
    # the tension frames go with their first cable: 1 (bus 0), 5 (bus 0), 9 (bus 1)
    assert [f.index for f in m.tension_frames(0)] == [0, 1]
    assert [f.index for f in m.tension_frames(1)] == [2]


@pytest.mark.parametrize("changes,message", [
    ({"cable_esc_id": (1, 2, 3, 4, 1, 2, 3, 4, 1, 2, 3, 1)},
     "bus.cable_esc_id: cables 9, 12 both have ESC ID 1 on bus 2 (can2); each ESC ID once per"),
    ({"cable_esc_id": (1, 2, 3, 4, 1, 2, 3, 9, 1, 2, 3, 0)},
     "bus.cable_esc_id: cables 8, 12 have ESC IDs 9, 0; C610 ESC IDs are 1–8"),
    ({"cable_esc_id": (1, 2, 3, 4, 1, 2, 3, 9, 1, 2, 3, 4)},
     "bus.cable_esc_id: cable 8 has ESC ID 9; C610 ESC IDs are 1–8"),
    ({"channels": ("can0", "can1")},
     ("bus.cable_bus: cables 9–12 are on bus 2, which has no channel (bus.channels has 2: "
      "buses 0–1)")),
    ({"cable_bus": (0,) * 9 + (1,) * 3, "cable_esc_id": (1, 2, 3, 4, 5, 6, 7, 8, 1, 1, 2, 3),
      "channels": ("can0", "can1")},
     "bus.cable_bus: bus 0 (can0) has 9 ESCs (cables 1–9); a C610 bus holds at most 8"),
    ({"channels": ()}, "bus.channels must not be empty"),
    ({"channels": ("can0", "can1", "can0")},
     "bus.channels: 'can0' is listed twice (buses 0 and 2)"),
    ({"channels": ("can0", " ", "can2")}, "bus.channels[1] must be a non-empty string"),
    ({"channels": ("can0", "can1", "can2", "can3")},
     "bus.channels: bus 3 (can3) has no motor in bus.cable_bus"),
])
def test_a_bad_map_is_refused_naming_cables_and_bus(changes, message):
    with pytest.raises(ConfigError) as err:
        BusSettings(**changes)
    assert message in str(err.value)


@pytest.mark.parametrize("data,message", [
    ({"bus": {"bitrate": 0}}, "bus.bitrate must be ≥ 1 bit/s"),
    ({"bus": {"bitrate": 2_000_000}}, "bus.bitrate must be ≤ 1e+06 bit/s"),
    ({"bus": {"bitrate": 1e6}}, "bus.bitrate must be an integer"),
    ({"bus": {"cable_bus": [0] * 11}}, "bus.cable_bus must have 12 values (got 11)"),
    ({"bus": {"cable_bus": [-1] + [0] * 11}}, "bus.cable_bus: cable 1 is on bus -1"),
    ({"bus": {"feedback_rate_hz": 0}}, "bus.feedback_rate_hz must be > 0 Hz"),
    ({"bus": {"tension_rate_hz": -1}}, "bus.tension_rate_hz must be ≥ 0 Hz"),
    ({"bus": {"channels": "can0"}}, "bus.channels must be a list"),
    ({"bus": {"interface": 3}}, "bus.interface must be a string"),
    ({"bus": {"chanels": []}}, "unknown key 'bus.chanels' (did you mean 'channels'?)"),
])
def test_bad_config_values_are_config_errors(data, message):
    with pytest.raises(ConfigError) as err:
        build(Config, data)
    assert message in str(err.value)


def test_the_bus_section_is_shown_and_read_back():
    text = to_toml(Config())
    assert "[bus]" in text and 'channels = ["can0", "can1", "can2"]' in text
    c = build(Config, {"bus": {"interface": "virtual", "channels": ["v0", "v1"],
                               "cable_bus": [0] * 6 + [1] * 6,
                               "cable_esc_id": [1, 2, 3, 4, 5, 6] * 2}})
    assert c.bus.channels == ("v0", "v1") and c.bus.cable_esc_id[5] == 6
    assert build(Config, tomllib.loads(to_toml(c))) == c


def test_frame_bits_are_111_to_135_for_8_bytes():
    assert frame_bits(8) == (111, 135)
    assert frame_bits(0) == (47, 55)     # 34 stuffed bits: 8 stuff bits at most
    with pytest.raises(ValueError):
        frame_bits(9)


def _load(n_motors: int, **kw) -> BusLoad:
    cables = list(range(1, n_motors + 1))
    rest = [c for c in range(1, 13) if c not in cables]
    buses = [cables] + [rest[i:i + 4] for i in range(0, len(rest), 4)]
    s = _map(buses, **kw)
    return bus_loads(BusMap(s), s)[0]


@pytest.mark.parametrize("n_motors,frames,low,high", [
    (4, 5000, 0.555, 0.675), (6, 8000, 0.888, 1.080), (8, 10000, 1.110, 1.350)])
def test_loads_are_designs_table(n_motors, frames, low, high):
    """DESIGN §2: 1 kHz feedback, 1–2 command frames, no tension frame on the bus."""
    load = _load(n_motors, tension_rate_hz=0.0)
    assert load.motors == n_motors and load.frames_per_s == frames
    assert load.load_min == pytest.approx(low) and load.load_max == pytest.approx(high)


def test_the_default_map_with_tension_frames_at_500_hz_is_61_to_74_percent_unwarned():
    s = BusSettings()
    loads = bus_loads(BusMap(s), s)
    assert [(x.feedback_per_s, x.command_per_s, x.tension_per_s) for x in loads] == [
        (4000, 1000, 500)] * 3
    assert loads[0].describe() == "bus 0 (can0): 4 motors, 5500 frames/s, 61–74 % of 1 Mbit/s"
    assert check_bus_loads(loads) == []


def test_check_warns_above_80_and_refuses_above_100_percent():
    assert check_bus_loads([_load(4, tension_rate_hz=0.0)]) == []
    warnings = check_bus_loads([_load(4, tension_rate_hz=1000.0)])
    assert warnings == [("bus 0 (can0): 4 motors, 6000 frames/s, 67–81 % of 1 Mbit/s: above "
                         "80 % in the worst case")]
    with pytest.raises(ConfigError) as err:
        check_bus_loads([_load(4, tension_rate_hz=1000.0), _load(6, tension_rate_hz=0.0)])
    assert str(err.value) == ("bus 0 (can0): 6 motors, 8000 frames/s, 89–108 % of 1 Mbit/s: "
                              "over 100 %: use three buses of four motors, or lower "
                              "bus.feedback_rate_hz")
    # the fix it names works: six motors at 500 Hz feedback
    assert check_bus_loads([_load(6, tension_rate_hz=0.0, feedback_rate_hz=500.0)]) == []


@st.composite
def bus_maps(draw) -> BusSettings:
    """Any valid map: 1–12 buses, at most 8 motors on each, distinct ESC IDs per bus."""
    n_buses = draw(st.integers(1, 12))
    cable_bus = draw(st.lists(st.integers(0, n_buses - 1), min_size=12, max_size=12)
                     .filter(lambda bs: all(bs.count(b) <= 8 for b in range(n_buses))))
    used = sorted(set(cable_bus))
    renumber = {b: i for i, b in enumerate(used)}
    cable_bus = [renumber[b] for b in cable_bus]
    esc = [0] * 12
    for b in range(len(used)):
        cables = [c for c in range(12) if cable_bus[c] == b]
        ids = draw(st.permutations(range(1, 9)))
        for c, e in zip(cables, ids):
            esc[c] = e
    return BusSettings(channels=tuple(f"can{b}" for b in range(len(used))),
                       cable_bus=tuple(cable_bus), cable_esc_id=tuple(esc),
                       feedback_rate_hz=draw(st.sampled_from([250.0, 500.0, 1000.0])))


@hsettings(max_examples=200, deadline=None)
@given(bus_maps())
def test_every_cable_is_found_back_and_frames_cover_every_motor(s):
    m = BusMap(s)
    for c in range(1, 13):
        assert m.cable_at(m.bus_of(c), m.esc_of(c)) == c
        assert m.table[m.bus_of(c), m.esc_of(c)] == c
    assert sum(len(m.motors_on(b)) for b in range(m.n_buses)) == 12
    assert int((m.table > 0).sum()) == 12
    for b in range(m.n_buses):
        in_frames = sorted(c for f in m.command_frames(b) for c in f.cables if c)
        assert in_frames == sorted(c for c, _ in m.motors_on(b))
    assert sorted(f.index for b in range(m.n_buses) for f in m.tension_frames(b)) == [0, 1, 2]


@hsettings(max_examples=200, deadline=None)
@given(bus_maps(), st.data())
def test_load_grows_with_the_motors_on_a_bus(s, data):
    """Moving a motor onto a bus (with a free ESC ID) never lowers that bus's load."""
    m = BusMap(s)
    before = bus_loads(m, s)
    target = data.draw(st.integers(0, m.n_buses - 1))
    movable = [c for c in range(1, 13) if m.bus_of(c) != target
               and len(m.motors_on(m.bus_of(c))) > 1]
    free = [e for e in range(1, 9) if m.cable_at(target, e) is None]
    if not movable or not free:
        return
    c = data.draw(st.sampled_from(movable))
    cable_bus, esc = list(s.cable_bus), list(s.cable_esc_id)
    cable_bus[c - 1], esc[c - 1] = target, data.draw(st.sampled_from(free))
    moved = dataclasses.replace(s, cable_bus=tuple(cable_bus), cable_esc_id=tuple(esc))
    after = bus_loads(BusMap(moved), moved)
    assert after[target].motors == before[target].motors + 1
    assert after[target].load_min > before[target].load_min
    assert after[target].load_max > before[target].load_max


def test_a_config_file_with_a_bad_map_is_one_line_exit_4(tmp_path):
    from click.testing import CliRunner

    from cdmtool.cli.main import cli

    path = tmp_path / "lab.toml"
    path.write_text("[bus]\ncable_esc_id = [1, 2, 3, 4, 1, 2, 3, 4, 1, 2, 2, 4]\n")
    result = CliRunner().invoke(cli, ["--config", str(path), "config", "show"])
    assert result.exit_code == 4
    assert result.output.strip().splitlines() == [
        (f"error: config {path}: bus.cable_esc_id: cables 10, 11 both have ESC ID 2 on bus 2 "
         "(can2); each ESC ID once per bus")]
    path.write_text('[bus]\ninterface = "virtual"\nchannels = ["v0", "v1"]\n'
                    "cable_bus = [0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1]\n"
                    "cable_esc_id = [1, 2, 3, 4, 5, 6, 1, 2, 3, 4, 5, 6]\n")
    result = CliRunner().invoke(cli, ["--config", str(path), "config", "show", "--json"])
    assert result.exit_code == 0, result.output
    bus = json.loads(result.stdout)["bus"]
    assert bus["channels"] == ["v0", "v1"] and bus["cable_esc_id"][6] == 1
