"""The C610 codec agrees bit for bit with cantools on the shipped DBC (DESIGN §2)."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, strategies as st

from cdmtool.drives import c610

DB = cantools.database.load_file(str(c610.C610_DBC))
currents = st.integers(-10000, 10000)


def test_the_protocol_example_encodes_as_documented():
    assert c610.encode_command([1000, -1000, 10000, -10000]).hex().upper() == "03E8FC182710D8F0"


@given(st.lists(currents, min_size=4, max_size=4), st.sampled_from([0x200, 0x1FF]))
def test_commands_agree_with_cantools_both_ways(counts, frame_id):
    message = DB.get_message_by_frame_id(frame_id)
    first = 1 if frame_id == 0x200 else 5
    ours = c610.encode_command(counts)
    theirs = message.encode({f"ESC{first + k}_Current": counts[k] / 1000 for k in range(4)})
    assert ours == theirs
    decoded = message.decode(ours)
    assert [round(decoded[f"ESC{first + k}_Current"] * 1000) for k in range(4)] == counts
    assert list(c610.decode_command(theirs)) == counts


@given(st.integers(1, 8), st.integers(0, 8191), st.integers(-32768, 32767),
       st.integers(-32768, 32767), st.binary(min_size=2, max_size=2))
def test_feedback_agrees_with_cantools_both_ways(esc, angle, rpm, current, tail):
    message = DB.get_message_by_frame_id(0x200 + esc)
    data = c610.encode_feedback(angle, rpm, current)
    assert data == message.encode({"Rotor_Angle": angle, "Rotor_Speed": rpm,
                                   "Torque_Current": current / 1000})
    # whatever bytes 6–7 hold, both read the same values
    frame = data[:6] + tail
    theirs = message.decode(frame)
    ours = c610.decode_feedback(0x200 + esc, frame)
    assert ours == (esc, theirs["Rotor_Angle"], theirs["Rotor_Speed"],
                    round(theirs["Torque_Current"] * 1000))


def test_command_ids_cover_esc_1_to_8_and_nothing_else():
    assert [c610.command_id(k) for k in range(1, 9)] == [0x200] * 4 + [0x1FF] * 4
    for bad in (0, 9):
        with pytest.raises(ValueError):
            c610.command_id(bad)
    assert [c610.is_feedback(i) for i in (0x200, 0x201, 0x208, 0x209)] == [False, True, True,
                                                                           False]


def test_commands_are_clamped_to_10_amperes():
    assert c610.decode_command(c610.encode_command([12000, -16384, 5, 0])) == (10000, -10000, 5, 0)


@given(st.lists(st.tuples(st.integers(0, 8191), st.integers(-32768, 32767),
                          st.integers(-32768, 32767)), min_size=1, max_size=50))
def test_the_batch_decoder_agrees_with_the_per_frame_one(values):
    import numpy as np

    frames = [c610.encode_feedback(*v) for v in values]
    angle, rpm, current = c610.decode_feedback_array(
        np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(-1, 8))
    assert list(zip(angle.tolist(), rpm.tolist(), current.tolist())) == \
        [c610.unpack_feedback(f) for f in frames] == values


@given(st.integers(1, 8), st.integers(0, 8191), st.integers(-32768, 32767),
       st.integers(-32768, 32767), st.binary(min_size=2, max_size=2))
def test_the_compiled_receive_decodes_feedback_as_cantools_does(esc, angle, rpm, current, tail):
    """The kernel that ArmLink's compiled pass decodes feedback with, compiled, on the bytes
    of a frame as the link holds them (uint8)."""
    import numpy as np

    from cdmtool import jit

    feedback_fields = jit.compiled_module(c610).feedback_fields
    frame = c610.encode_feedback(angle, rpm, current)[:6] + tail
    theirs = DB.get_message_by_frame_id(0x200 + esc).decode(frame)
    assert feedback_fields(np.frombuffer(frame, dtype=np.uint8)) == (
        theirs["Rotor_Angle"], theirs["Rotor_Speed"], round(theirs["Torque_Current"] * 1000))


@given(st.lists(st.integers(-32768, 32767), min_size=12, max_size=12),
       st.lists(st.lists(st.integers(-1, 11), min_size=4, max_size=4), min_size=1, max_size=6),
       st.floats(0, 4e9, allow_nan=False))
def test_the_compiled_send_encodes_commands_as_cantools_does(counts, slots, stamp):
    """The kernel ArmLink's send makes every command frame's payload with, compiled, on the
    loop's int16 currents: each slot's current (a slot of −1 carries 0) clamped to ±10 A,
    as cantools encodes it on the shipped DBC; the rows stamped."""
    import numpy as np

    from cdmtool.formats.frames import frame_rows
    from cdmtool import jit

    rows = frame_rows(len(slots))
    jit.compiled_module(c610).command_payloads(np.array(counts, dtype=np.int16),
                                                  np.array(slots, dtype=np.int64), rows, stamp)
    message = DB.get_message_by_frame_id(0x200)
    for k, frame in enumerate(slots):
        amperes = [0.0 if c < 0 else max(-10000, min(10000, counts[c])) / 1000 for c in frame]
        assert bytes(rows[k]["data"]) == message.encode(
            {f"ESC{e + 1}_Current": amperes[e] for e in range(4)})
    assert (rows["time_s"] == stamp).all()
