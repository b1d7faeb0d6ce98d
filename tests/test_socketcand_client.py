"""cdmtool's socketcand client (python-can interface ``cdmtool_socketcand``) against the
socketcand server: the handshake, a tick's frames in one drain, sending, python-can's own API,
and the errors a user sees."""

from __future__ import annotations

import socket
import time

import can
import pytest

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
