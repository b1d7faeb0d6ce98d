"""cdmtool's socketcand client (python-can interface ``cdmtool_socketcand``) against the
socketcand server: the handshake, a tick's frames in one drain, sending, python-can's own API,
and the errors a user sees."""

from __future__ import annotations

import re
import socket
import time

import can
import pytest
from hypothesis import given, strategies as st

from cdmtool.drives.c610 import encode_command, encode_feedback
from cdmtool.drives.socketcand import SocketcandServer
from cdmtool.drives.socketcand_client import SocketcandClientBus


@pytest.fixture
def server():
    with SocketcandServer(port=0) as s:
        s.start()
        yield s


def _connect(server, channel="can0"):
    bus = can.Bus(interface="cdmtool_socketcand", channel=channel, host="127.0.0.1",
                  port=server.port)
    time.sleep(0.1)   # past the server's grace after rawmode
    return bus


def _drain_until(bus, n: int, timeout: float = 2.0):
    frames, end = [], time.monotonic() + timeout
    while len(frames) < n and time.monotonic() < end:
        frames += bus.drain()
        time.sleep(0.002)
    return frames


def test_it_is_a_python_can_interface():
    assert "cdmtool_socketcand" in can.interfaces.VALID_INTERFACES


def test_a_tick_of_frames_arrives_in_one_drain_with_ids_times_and_data(server):
    bus = _connect(server)
    try:
        arm_side = server.buses[0]
        stamp = 1765700000.123456
        sent = [(0x200 + e, encode_feedback(100 * e, -50 * e, 7 * e)) for e in range(1, 5)]
        for ident, data in sent:
            arm_side.send(can.Message(arbitration_id=ident, data=data, timestamp=stamp,
                                      is_extended_id=False))
        arm_side.send(can.Message(arbitration_id=0x1ABCDEF0 & 0x1FFFFFFF, data=b"\x01\x02",
                                  timestamp=stamp, is_extended_id=True))
        arm_side.flush()
        frames = _drain_until(bus, 5)
        assert [(f[1], f[2], f[3]) for f in frames] == [(i, False, d) for i, d in sent] + \
            [(0x1ABCDEF0, True, b"\x01\x02")]
        assert all(abs(f[0] - stamp) < 1e-6 for f in frames)
        assert bus.drain() == []                       # nothing waiting: empty, not blocking
    finally:
        bus.shutdown()


def test_sent_frames_reach_the_server_and_recv_works_as_python_can_expects(server):
    bus = _connect(server, "can1")
    try:
        bus.send(can.Message(arbitration_id=0x200, data=encode_command([1000, -1000, 0, 5]),
                             is_extended_id=False))
        got = server.buses[1].recv(2.0)
        assert got.arbitration_id == 0x200 and bytes(got.data) == encode_command(
            [1000, -1000, 0, 5])
        server.buses[1].send(can.Message(arbitration_id=0x203, data=bytes(8),
                                         is_extended_id=False, timestamp=time.time()))
        server.buses[1].flush()
        msg = bus.recv(2.0)
        assert msg.arbitration_id == 0x203 and msg.channel == "can1" and msg.is_rx
        assert bus.recv(0.0) is None
    finally:
        bus.shutdown()


def test_a_ticks_command_frames_go_out_in_one_write_and_reach_the_server(server):
    """``send_rows``: the frames of a bus as rows, their text made in one compiled pass and
    written in one call; the server receives each, in order; more than 8 take more writes."""
    from cdmtool.formats.frames import TX, frame_rows

    bus = _connect(server, "can2")
    rows = frame_rows(10)
    for k in range(10):
        rows[k] = (0.0, 0x200 - k % 2, 2, TX, 8, 0, tuple(encode_command([k, -k, 1000, 0])))
    writes = []
    original = bus._write
    bus._write = lambda text: writes.append(len(text)) or original(text)
    try:
        bus.send_rows(rows)
        got = [server.buses[2].recv(2.0) for _ in range(10)]
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
            [(0x200 - k % 2, encode_command([k, -k, 1000, 0])) for k in range(10)]
        assert len(writes) == 2
        with pytest.raises(can.CanOperationError, match="at most 8 data bytes"):
            bus.send(can.Message(arbitration_id=0x200, data=bytes(12), is_fd=True,
                                 is_extended_id=False))
        with pytest.raises(can.CanOperationError, match="ID 0x800 does not fit a standard"):
            bus.send(can.Message(arbitration_id=0x800, data=bytes(8), is_extended_id=False))
        assert server.buses[2].recv(0.1) is None          # nothing half sent
    finally:
        bus.shutdown()


@given(st.lists(st.tuples(st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8)),
                min_size=1, max_size=8))
def test_the_compiled_send_writes_what_socketcand_reads(frames):
    """The text the compiled pass makes for any frames is each frame's ``< send ID DLC B0 …
    >`` (ID 3 upper-case hex digits, 8 when extended; data bytes 2 each), which the server's
    parser reads back to the same frame."""
    import numpy as np

    from cdmtool.drives import socketcand_client
    from cdmtool.formats.frames import EXTENDED, TX, frame_rows
    from cdmtool.drives.socketcand import parse_send

    rows = frame_rows(len(frames))
    for k, (extended, ident, data) in enumerate(frames):
        ident = ident if extended else ident & 0x7FF
        rows[k] = (0.0, ident, 0, TX, len(data), EXTENDED if extended else 0,
                   tuple(data) + (0,) * (8 - len(data)))
    out = np.zeros(socketcand_client._MAX_SEND * len(frames), dtype=np.uint8)
    n = socketcand_client._kernels().send_text(rows, len(frames), out)
    expected = b"".join(
        (b"< send %08X %d %s >" if extended else b"< send %03X %d %s >") % (
            ident if extended else ident & 0x7FF, len(data), data.hex(" ").upper().encode())
        for extended, ident, data in frames)
    assert out[:n].tobytes() == expected
    for element, (extended, ident, data) in zip(re.findall(rb"<([^>]*)>", expected), frames):
        assert parse_send(element.decode().split()) == (
            ident if extended else ident & 0x7FF, extended, data)


def test_no_server_and_an_unknown_channel_are_errors_at_once(server):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(can.CanInitializationError, match="cannot connect to socketcand"):
        SocketcandClientBus("can0", "127.0.0.1", free)
    assert time.monotonic() - start < 2.0
    with pytest.raises(can.CanError):
        SocketcandClientBus("can7", "127.0.0.1", server.port)


def test_a_server_that_goes_away_is_a_can_error_not_a_hang(server):
    bus = _connect(server)
    try:
        server.close()
        time.sleep(0.1)
        with pytest.raises(can.CanOperationError, match="closed"):
            for _ in range(50):
                bus.drain()
                time.sleep(0.01)
    finally:
        bus.shutdown()


# -- the parser: what the regular expression it replaced found, in any cut of the text --------

_OLD_FRAME = re.compile(
    rb"< frame ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}) (\d+)\.(\d{6}) ([0-9A-Fa-f]*) >")

_frames = st.tuples(
    st.booleans(), st.integers(0, 0x1FFFFFFF), st.integers(0, 2**31), st.integers(0, 999_999),
    st.binary(max_size=8), st.booleans()).map(
    lambda f: ("frame", (f"< frame {f[1]:08X}" if f[0] else f"< frame {f[1] & 0x7FF:03X}")
               + f" {f[2]}.{f[3]:06d} {f[4].hex().upper() if f[5] else f[4].hex()} >"))
_others = st.sampled_from(["< ok >", "< hi >", "< error 17 >", "< echo >"]).map(
    lambda t: ("other", t))
_malformed = st.sampled_from([
    "< frame 12 1.000000 00 >", "< frame 1234 1.000000 00 >", "< frame 201 1.00000 00 >",
    "< frame 201 1.000000 0 >", "< frame 201 1.000000 001122334455667788 >",
    "< frame 201 .000000 00 >", "< frame 201 1.000000 00>", "< frame 201 1.000000 zz >",
    "< frame 3FFFFFFF 1.000000 00 >"]).map(lambda t: ("malformed", t))


@given(st.lists(st.one_of(_frames, _others, _malformed), max_size=40),
       st.lists(st.sampled_from(["", " ", "\n", "xx "]), min_size=41, max_size=41),
       st.lists(st.integers(1, 2000), max_size=12), st.integers(1, 8))
def test_the_compiled_parser_finds_every_frame_in_any_cut_of_the_text(elements, gaps, cuts,
                                                                      capacity):
    import numpy as np

    from cdmtool.drives import socketcand_client
    from cdmtool.formats.frames import EXTENDED, RX, frame_rows

    text = "".join(g + t for g, (_, t) in zip(gaps, elements)).encode()
    expected = [(int(s) + int(u) * 1e-6, int(i, 16), len(i) == 8, bytes.fromhex(d.decode()))
                for i, s, u, d in _OLD_FRAME.findall(text)
                # what CAN carries only (the old parser took 9 bytes, and raised on odd hex)
                if int(i, 16) <= (0x1FFFFFFF if len(i) == 8 else 0x7FF)
                and len(d) % 2 == 0 and len(d) <= 16]
    parse = socketcand_client._kernels().parse_frames
    buffer = np.zeros(len(text) + 1, dtype=np.uint8)
    rows = frame_rows(capacity)
    filled = malformed = 0
    got = []
    edges = sorted({min(c, len(text)) for c in cuts} | {0, len(text)})
    for a, b in zip(edges, edges[1:]):     # the text as it arrives, read by read
        buffer[filled:filled + b - a] = np.frombuffer(text[a:b], dtype=np.uint8)
        filled += b - a
        while True:
            end, filled, bad = parse(buffer, filled, rows, 0, 2, RX)
            malformed += bad
            got += [(float(r["time_s"]), int(r["id"]), bool(r["flags"] & EXTENDED),
                     bytes(r["data"][:r["dlc"]])) for r in rows[:end]]
            assert (rows[:end]["bus"] == 2).all() and (rows[:end]["direction"] == RX).all()
            if end < capacity:
                break
    assert got == expected
    assert malformed == sum(kind == "malformed" for kind, _ in elements)
    assert filled == 0          # every element complete: nothing left over


def test_frames_cut_anywhere_by_the_network_arrive_whole_and_malformed_ones_are_counted():
    """A raw socketcand peer that sends the frames' text one byte at a time, with an element
    that is no frame and one that is malformed: drain_rows gives each frame once, whole."""
    import threading

    from cdmtool.formats.frames import frame_rows

    listener = socket.create_server(("127.0.0.1", 0))
    text = (b"< frame 201 1765700000.000001 0102030405060708 >< ok >"
            b"< frame 201 x >< frame 1ABCDEF0 1765700000.500000 FF >")

    def peer():
        conn, _ = listener.accept()
        with conn:
            conn.sendall(b"< hi >")
            conn.recv(100)
            conn.sendall(b"< ok >")
            conn.recv(100)
            conn.sendall(b"< ok >")
            for b in text:
                conn.sendall(bytes([b]))
                time.sleep(0.0005)
            time.sleep(0.5)

    thread = threading.Thread(target=peer, daemon=True)
    thread.start()
    bus = SocketcandClientBus("can0", "127.0.0.1", listener.getsockname()[1])
    try:
        rows, got, malformed = frame_rows(4), [], 0
        end_time = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < end_time:
            end, bad = bus.drain_rows(rows, 0, 1)
            malformed += bad
            got += [(int(r["id"]), int(r["dlc"]), bytes(r["data"]), int(r["bus"]),
                     float(r["time_s"])) for r in rows[:end]]
            time.sleep(0.001)
        # each frame with its own stamp (a busy machine may give both in one drain)
        assert got == [(0x201, 8, bytes(range(1, 9)), 1, 1765700000 + 1 * 1e-6),
                       (0x1ABCDEF0, 1, b"\xff" + bytes(7), 1, 1765700000 + 500000 * 1e-6)]
        assert malformed == 1 and bus.malformed_frames == 1
    finally:
        bus.shutdown()
        listener.close()
        thread.join(2)


def test_a_full_buffer_of_frames_waiting_is_read_on_not_taken_for_a_closed_connection(server):
    """More text waiting than the client's buffer holds, drained into rows that fill first:
    every frame arrives, call after call, and a full buffer is not read as end of stream."""
    from cdmtool.formats.frames import frame_rows

    bus = _connect(server)
    try:
        arm_side = server.buses[0]
        n = 3000                         # ~150 KB of text: more than the 64 KiB buffer
        for k in range(n):
            arm_side.send(can.Message(arbitration_id=0x201, is_extended_id=False,
                                      data=encode_feedback(k % 8192, 0, 0),
                                      timestamp=1765700000.0 + k * 1e-3))
        arm_side.flush()
        time.sleep(0.5)
        rows, angles = frame_rows(1), []   # one row a call: the buffer stays full of text
        end, _ = bus.drain_rows(rows)
        angles += [int(r["data"][0]) << 8 | int(r["data"][1]) for r in rows[:end]]
        for _ in range(2):   # rows already full: the buffer fills up to its last byte, and
            assert bus.drain_rows(rows, 1) == (1, 0)   # then has no room to read into
        end_time = time.monotonic() + 10
        while len(angles) < n and time.monotonic() < end_time:
            end, bad = bus.drain_rows(rows)
            assert bad == 0
            angles += [int(r["data"][0]) << 8 | int(r["data"][1]) for r in rows[:end]]
        assert angles == [k % 8192 for k in range(n)]
    finally:
        bus.shutdown()
