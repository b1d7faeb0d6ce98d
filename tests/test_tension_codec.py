"""The tension sensors' codec agrees with cantools on the shipped tension DBC, both ways."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from hypothesis import given, strategies as st

from cdmtool.drives import tension
from cdmtool.drives.c610 import dbc_path

DB = cantools.database.load_file(str(dbc_path("tension.dbc")))


@given(st.integers(0, 2), st.lists(st.integers(0, 0xFFFF), min_size=4, max_size=4))
def test_tension_frames_agree_with_cantools_both_ways(k, counts):
    message = DB.get_message_by_frame_id(tension.tension_frame_id(k))
    values = [c * tension.N_PER_COUNT for c in counts]
    ours = tension.encode_tensions(values)
    names = [f"Cable{4 * k + i + 1:02d}_Tension" for i in range(4)]
    assert ours == message.encode(dict(zip(names, values)))
    decoded = message.decode(ours)
    assert [round(decoded[n] / tension.N_PER_COUNT) for n in names] == counts
    assert [round(f / tension.N_PER_COUNT) for f in tension.decode_tensions(ours)] == counts



@given(st.integers(0, 2), st.lists(st.integers(0, 0xFFFF), min_size=4, max_size=4))
def test_the_compiled_receive_decodes_tensions_as_the_codec_and_cantools_do(k, counts):
    """The kernel ArmLink's compiled pass decodes tensions with, compiled, on uint8 bytes:
    the per-frame codec's values to the bit, cantools' to the count."""
    import numpy as np

    from cdmtool import jit

    tension_field = jit.compiled_module(tension).tension_field
    data = tension.encode_tensions([c * tension.N_PER_COUNT for c in counts])
    ours = [tension_field(np.frombuffer(data, dtype=np.uint8), slot) for slot in range(4)]
    assert ours == list(tension.decode_tensions(data))
    decoded = DB.get_message_by_frame_id(tension.tension_frame_id(k)).decode(data)
    assert [round(decoded[f"Cable{4 * k + i + 1:02d}_Tension"] / tension.N_PER_COUNT)
            for i in range(4)] == counts

def test_the_default_layout_puts_each_frame_on_its_first_cables_bus():
    cable_bus = [(c - 1) // 4 for c in range(1, 13)]
    assert [tension.tension_frame_bus(k, cable_bus) for k in range(3)] == [0, 1, 2]
    assert tension.n_tension_frames(12) == 3 and tension.n_tension_frames(5) == 2
    assert tension.is_tension(0x303) and not tension.is_tension(0x304)


def test_out_of_range_tensions_are_clamped_not_wrapped():
    assert tension.decode_tensions(tension.encode_tensions([-3.0, 700.0])) == pytest.approx(
        (0.0, 655.35, 0.0, 0.0))


# -- a lab's own tension DBC (bus.tension_dbc) -------------------------------------------------

LAB = Path(__file__).parent / "files" / "dbc"


def test_a_labs_own_dbc_decodes_its_frames_into_the_links_tensions():
    import can

    from cdmtool.drives.busmap import BusMap, BusSettings
    from cdmtool.drives.link import ArmLink

    lab = tension.TensionDbc(LAB / "tension_lab.dbc")
    db = cantools.database.load_file(str(LAB / "tension_lab.dbc"))
    values = {f"Cable{c:02d}_Tension": 10.0 + c / 10 for c in range(5, 9)}
    data = db.get_message_by_frame_id(0x311).encode(values)
    decoded = lab.decode(0x311, data)
    assert [c for c, _ in decoded] == [4, 5, 6, 7]
    assert [f for _, f in decoded] == pytest.approx([10.5, 10.6, 10.7, 10.8])
    assert lab.decode(0x302, data) is None          # the shipped layout's frame: not this one
    link = ArmLink([can.Bus(interface="virtual", channel=f"t{i}") for i in range(3)],
                   BusMap(BusSettings()), tension_dbc=lab)
    try:
        link._receive(1, 1.0, 0x311, False, False, data)
        assert link.tension[4:8] == pytest.approx([10.5, 10.6, 10.7, 10.8])
        link._receive(0, 1.0, 0x301, False, False, bytes(8))   # not in the lab's DBC
        assert link.unknown_frames == 1
    finally:
        for bus in link.buses:
            bus.shutdown()


def test_a_dbc_that_does_not_parse_or_misses_a_cable_is_a_config_error():
    from cdmtool.errors import ConfigError

    with pytest.raises(ConfigError, match=r"broken\.dbc does not parse as a DBC file"):
        tension.TensionDbc(LAB / "broken.dbc")
    with pytest.raises(ConfigError, match=r"no tension signal \(CableNN_Tension\) for "
                                          r"cable\(s\) 07"):
        tension.TensionDbc(LAB / "missing_cable.dbc")
    with pytest.raises(ConfigError, match="cannot read"):
        tension.TensionDbc(LAB / "nope.dbc")
    assert tension.tension_dbc("") is None


def test_stream_refuses_a_bad_tension_dbc_before_any_bus_is_opened(tmp_path):
    from click.testing import CliRunner

    from cdmtool.cli.main import cli

    profile = tmp_path / "m.csv"
    assert CliRunner().invoke(cli, ["plan", "move", "-d", "0.2", "-o", str(profile)]
                              ).exit_code == 0
    config = tmp_path / "lab.toml"
    config.write_text(f'[bus]\ntension_dbc = "{LAB / "broken.dbc"}"\n')
    result = CliRunner().invoke(cli, ["--config", str(config), "stream", str(profile),
                                      "--interface", "nope"])
    assert result.exit_code == 4, result.output
    assert "does not parse as a DBC file" in result.output


def test_a_labs_tension_frame_of_any_length_or_an_extended_id_reaches_its_dbc(tmp_path):
    """A lab's layout need not be 8 bytes on a standard ID: a 4-byte frame on an extended ID
    decodes through its DBC; one too short for its signals is counted unknown, not raised."""
    import can

    from cdmtool.drives.busmap import BusMap, BusSettings
    from cdmtool.drives.link import ArmLink

    dbc = tmp_path / "short.dbc"
    dbc.write_text('VERSION ""\n\nBU_: AMP\n\n'
                   'BO_ 2147484433 Amp_0: 4 AMP\n'
                   ' SG_ Cable01_Tension : 7|16@0+ (0.01,0) [0|655.35] "N" Vector__XXX\n'
                   ' SG_ Cable02_Tension : 23|16@0+ (0.01,0) [0|655.35] "N" Vector__XXX\n')
    lab = tension.TensionDbc(dbc, n_cables=2)
    link = ArmLink([can.Bus(interface="virtual", channel=f"short{i}") for i in range(3)],
                   BusMap(BusSettings()), tension_dbc=lab)
    try:
        link._receive(0, 1.0, 0x311, True, False, bytes([0x03, 0xE8, 0x07, 0xD0]))
        assert link.tension[:2] == pytest.approx([10.0, 20.0])
        link._receive(0, 1.0, 0x311, True, False, bytes([0x03]))       # too short
        assert link.unknown_frames == 1 and link.tension[:2] == pytest.approx([10.0, 20.0])
    finally:
        for bus in link.buses:
            bus.shutdown()


def test_a_labs_own_dbc_is_honoured_offline_as_live(tmp_path):
    """decode_can_log of a raw log with bus.tension_dbc decodes the lab's tension frames as
    ArmLink does; without it, the shipped 0x301 layout finds none of them (issue 15 §5)."""
    from cdmtool.formats.frames import empty_frames
    from cdmtool.io.can_decode import decode_can_log, tensions
    from cdmtool.io.can_writers import write_candump

    lab = tension.TensionDbc(LAB / "tension_lab.dbc")
    db = cantools.database.load_file(str(LAB / "tension_lab.dbc"))
    frames = empty_frames(6)
    for i, (t, ident) in enumerate([(0.001, 0x310), (0.001, 0x311), (0.001, 0x312),
                                    (0.002, 0x310), (0.002, 0x311), (0.002, 0x312)]):
        message = db.get_message_by_frame_id(ident)
        values = {s.name: 1.0 + int(s.name[5:7]) + 10 * t for s in message.signals}
        frames.time_s[i], frames.arbitration_id[i], frames.dlc[i] = 100 + t, ident, 8
        frames.bus[i] = ident - 0x310
        frames.data[i] = np.frombuffer(message.encode(values), np.uint8)
    bus = [(c - 1) // 4 for c in range(1, 13)]
    got = tensions(frames, bus, lab)
    for series in got:
        assert series.time_s.tolist() == pytest.approx([100.001, 100.002])
        assert series.tension_n.tolist() == pytest.approx(
            [1.0 + series.cable + 0.01, 1.0 + series.cable + 0.02], abs=0.06)
    assert not any(len(s) for s in tensions(frames, bus))
    path = write_candump(tmp_path / "lab.log", frames)
    decoded = decode_can_log(path, bus, [(c - 1) % 4 + 1 for c in range(1, 13)],
                             kinds=("tensions",), tension_dbc=lab)
    assert [s.tension_n.tolist() for s in decoded.tensions] == [s.tension_n.tolist()
                                                                 for s in got]
