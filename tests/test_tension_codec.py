"""The tension sensors' codec agrees with cantools on the shipped tension DBC, both ways."""

from __future__ import annotations

import cantools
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


def test_the_default_layout_puts_each_frame_on_its_first_cables_bus():
    cable_bus = [(c - 1) // 4 for c in range(1, 13)]
    assert [tension.tension_frame_bus(k, cable_bus) for k in range(3)] == [0, 1, 2]
    assert tension.n_tension_frames(12) == 3 and tension.n_tension_frames(5) == 2
    assert tension.is_tension(0x303) and not tension.is_tension(0x304)


def test_out_of_range_tensions_are_clamped_not_wrapped():
    assert tension.decode_tensions(tension.encode_tensions([-3.0, 700.0])) == pytest.approx(
        (0.0, 655.35, 0.0, 0.0))
