"""Raw CAN frames as ROS 2 can_msgs/msg/Frame (CDR): ours against ourselves and mcap_ros2."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from cdmtool.formats.can_msgs import (
    MAX_BUS,
    MESSAGE_ENCODING,
    MESSAGE_SIZE,
    RX_TOPIC,
    SCHEMA,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    TX_TOPIC,
    bus_of,
    decode_frame,
    decode_frame_rows,
    decode_frames,
    encode_frame,
    encode_frames,
)

#: times within builtin_interfaces/Time (int32 seconds), negative ones included
stamps = st.integers(-2**31 * 10**9, (2**31 - 1) * 10**9 + 999_999_999)


@st.composite
def frames(draw):
    extended = draw(st.booleans())
    return {
        "stamp_ns": draw(stamps),
        "bus": draw(st.integers(0, MAX_BUS)),
        "arbitration_id": draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF)),
        "data": draw(st.binary(max_size=8)),
        "is_extended": extended,
        "is_rtr": draw(st.booleans()),
        "is_error": draw(st.booleans()),
    }


@given(frames())
def test_one_frame_round_trips(f):
    message = encode_frame(**f)
    assert len(message) == MESSAGE_SIZE and message[:4] == b"\x00\x01\x00\x00"
    back = decode_frame(message)
    assert (back.stamp_ns, back.frame_id, back.id) == (f["stamp_ns"], str(f["bus"]),
                                                       f["arbitration_id"])
    assert (back.is_extended, back.is_rtr, back.is_error) == (f["is_extended"], f["is_rtr"],
                                                              f["is_error"])
    assert back.dlc == len(f["data"]) and back.payload == f["data"]
    assert back.data == f["data"].ljust(8, b"\x00")


@given(st.lists(frames(), max_size=40))
def test_many_frames_agree_with_one_at_a_time(fs):
    n = len(fs)
    data = np.zeros((n, 8), dtype=np.uint8)
    for i, f in enumerate(fs):
        data[i, :len(f["data"])] = np.frombuffer(f["data"], dtype=np.uint8)
    column = {k: np.array([f[k] for f in fs], dtype=np.int64 if k not in (
        "is_extended", "is_rtr", "is_error") else bool) for k in (
        "stamp_ns", "bus", "arbitration_id", "is_extended", "is_rtr", "is_error")}
    dlc = np.array([len(f["data"]) for f in fs], dtype=np.int64)
    rows = encode_frames(column["stamp_ns"], column["bus"], column["arbitration_id"], dlc, data,
                         is_extended=column["is_extended"], is_rtr=column["is_rtr"],
                         is_error=column["is_error"])
    assert rows.shape == (n, MESSAGE_SIZE)
    messages = [bytes(r) for r in rows]
    assert messages == [encode_frame(**f) for f in fs]
    back = decode_frames(messages)
    assert len(back) == n
    rows_back = decode_frame_rows(rows)
    for name in ("stamp_ns", "frame_id", "id", "is_extended", "is_rtr", "is_error", "dlc",
                 "data"):
        np.testing.assert_array_equal(getattr(rows_back, name), getattr(back, name))
    np.testing.assert_array_equal(back.stamp_ns, column["stamp_ns"])
    np.testing.assert_array_equal(bus_of(back.frame_id), column["bus"])
    np.testing.assert_array_equal(back.bus, column["bus"])
    counted = decode_frame_rows(rows, frame_ids=False)   # frames counted, not kept
    assert counted.frame_id is None
    np.testing.assert_array_equal(counted.bus, column["bus"])
    np.testing.assert_array_equal(counted.stamp_ns, column["stamp_ns"])
    np.testing.assert_array_equal(back.id, column["arbitration_id"])
    np.testing.assert_array_equal(back.is_extended, column["is_extended"])
    np.testing.assert_array_equal(back.is_rtr, column["is_rtr"])
    np.testing.assert_array_equal(back.dlc, dlc)
    np.testing.assert_array_equal(back.data, data)


def test_bytes_beyond_the_dlc_are_written_as_zero():
    rows = encode_frames([0], [0], [0x200], [2], np.full((1, 8), 0xAB, dtype=np.uint8))
    assert decode_frame(bytes(rows[0])).data == b"\xab\xab" + bytes(6)


def ros2_encoded(message: dict) -> bytes:
    """``message`` as mcap_ros2's own writer encodes it from our schema text (its public
    Writer, the message record's bytes read back with mcap's reader)."""
    import io

    buffer = io.BytesIO()
    writer = Ros2Writer(buffer)
    schema = writer.register_msgdef(SCHEMA_NAME, SCHEMA.decode())
    writer.write_message(TX_TOPIC, schema, message, log_time=0)
    writer.finish()
    buffer.seek(0)
    (_, _, record), = make_reader(buffer).iter_messages()
    return bytes(record.data)


@given(frames())
def test_mcap_ros2_encodes_the_same_bytes_and_decodes_ours(f):
    """An independent CDR implementation, from our schema text: same bytes both ways."""
    sec, nanosec = divmod(f["stamp_ns"], 10**9)
    theirs = ros2_encoded({"header": {"stamp": {"sec": sec, "nanosec": nanosec},
                                "frame_id": str(f["bus"])},
                     "id": f["arbitration_id"], "is_rtr": f["is_rtr"],
                     "is_extended": f["is_extended"], "is_error": f["is_error"],
                     "dlc": len(f["data"]), "data": list(f["data"].ljust(8, b"\x00"))})
    assert bytes(theirs) == encode_frame(**f)


def test_other_tools_frames_decode_whatever_their_frame_id_and_byte_order():
    message = {"header": {"stamp": {"sec": 5, "nanosec": 7}, "frame_id": "can0"},
               "id": 0x18FF50E5, "is_rtr": False, "is_extended": True, "is_error": False,
               "dlc": 3, "data": [1, 2, 3, 0, 0, 0, 0, 0]}
    theirs = ros2_encoded(message)
    # the same message big-endian, built by hand: XCDR1 BE header, fields in network order
    big = (b"\x00\x00\x00\x00" + (5).to_bytes(4, "big") + (7).to_bytes(4, "big")
           + (5).to_bytes(4, "big") + b"can0\x00" + bytes(3)
           + (0x18FF50E5).to_bytes(4, "big") + bytes([0, 1, 0, 3, 1, 2, 3, 0, 0, 0, 0, 0]))
    ours = encode_frame(6 * 10**9, 1, 0x201, b"\x09")
    for one in (theirs, big):
        frame = decode_frame(one)
        assert (frame.stamp_ns, frame.frame_id, frame.id, frame.dlc, frame.payload) == (
            5 * 10**9 + 7, "can0", 0x18FF50E5, 3, b"\x01\x02\x03")
    many = decode_frames([theirs, ours, big])
    assert many.frame_id.tolist() == ["can0", "1", "can0"]
    assert many.id.tolist() == [0x18FF50E5, 0x201, 0x18FF50E5]
    assert bus_of(many.frame_id).tolist() == [-1, 1, -1]
    assert many.is_extended.tolist() == [True, False, True]


@given(st.lists(st.sampled_from(["0", "1", "12", "can0", "can1", "vcan0", "left_arm_bus",
                                  "left_arm_bas", "right_arm_bus", "é", *"2345678"]),
                min_size=1, max_size=60))
def test_frame_ids_of_any_length_and_number_decode_as_one_at_a_time(names):
    """Many distinct frame_ids in one block (more than a compare each is worth: the sort),
    and ids longer than 8 bytes."""
    messages = [ros2_encoded({"header": {"stamp": {"sec": i, "nanosec": 0}, "frame_id": name},
                              "id": 0x201, "is_rtr": False, "is_extended": False,
                              "is_error": False, "dlc": 8, "data": [i % 256] * 8})
                for i, name in enumerate(names)]
    many = decode_frames(messages)
    one = [decode_frame(m).frame_id for m in messages]
    assert many.frame_id.tolist() == one
    np.testing.assert_array_equal(many.bus, bus_of(np.array(one, dtype=object)))


@pytest.mark.parametrize("kwargs, message", [
    ({"arbitration_id": 0x800, "is_extended": False}, "does not fit a standard frame"),
    ({"arbitration_id": 0x20000000, "is_extended": True}, "does not fit an extended"),
    ({"data": bytes(9)}, "at most 8 data bytes"),
    ({"bus": 1000}, "bus index 1000"),
    ({"stamp_ns": 2**31 * 10**9}, "outside builtin_interfaces/Time"),
])
def test_frames_that_do_not_fit_are_refused(kwargs, message):
    args = {"stamp_ns": 0, "bus": 0, "arbitration_id": 0x200, "data": b""} | kwargs
    with pytest.raises(ValueError, match=message):
        encode_frame(**args)


def test_many_frames_that_do_not_fit_are_refused():
    data = np.zeros((1, 8), dtype=np.uint8)
    with pytest.raises(ValueError, match="does not fit"):
        encode_frames([0], [0], [0x800], [8], data)
    with pytest.raises(ValueError, match="bus index"):
        encode_frames([0], [MAX_BUS + 1], [0x200], [8], data)


@pytest.mark.parametrize("message, reason", [
    (b"\x00\x01\x00", "at least 20 bytes"),
    (b"\x00\x07\x00\x00" + bytes(32), "not plain CDR"),
    (encode_frame(0, 0, 0x200)[:30], "cut"),
])
def test_what_is_not_a_frame_is_refused(message, reason):
    with pytest.raises(ValueError, match=reason):
        decode_frame(message)
    with pytest.raises(ValueError, match=reason):
        decode_frames([message])


def test_mcap_readers_list_the_schema_and_decode_a_file_of_frames(tmp_path: Path):
    path = tmp_path / "frames.mcap"
    n = 50
    rng = np.random.default_rng(3)
    stamp = 1_700_000_000 * 10**9 + np.arange(n) * 250_000
    bus, ids = rng.integers(0, 3, n), 0x201 + rng.integers(0, 4, n)
    data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
    rows = encode_frames(stamp, bus, ids, 8, data)
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        sid = writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA)
        channels = {topic: writer.register_channel(topic, MESSAGE_ENCODING, sid)
                    for topic in (TX_TOPIC, RX_TOPIC)}
        for i in range(n):
            writer.add_message(channels[RX_TOPIC if i % 2 else TX_TOPIC], int(stamp[i]),
                               bytes(rows[i]), int(stamp[i]))
        writer.finish()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert [(s.name, s.encoding) for s in summary.schemas.values()] == [
            (SCHEMA_NAME, SCHEMA_ENCODING)]
        assert sorted(c.topic for c in summary.channels.values()) == [RX_TOPIC, TX_TOPIC]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            decoded = [(c.topic, m.log_time, msg) for _, c, m, msg in
                       reader.iter_decoded_messages()]
    assert len(decoded) == n
    for i, (topic, log_time, msg) in enumerate(decoded):
        assert topic == (RX_TOPIC if i % 2 else TX_TOPIC) and log_time == stamp[i]
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp[i]
        assert msg.header.frame_id == str(bus[i]) and msg.id == ids[i] and msg.dlc == 8
        assert bytes(msg.data) == bytes(data[i]) and not msg.is_extended


def test_an_id_beyond_11_bits_is_extended_unless_said():
    assert decode_frame(encode_frame(0, 0, 0x800)).is_extended
    assert not decode_frame(encode_frame(0, 0, 0x7FF)).is_extended
