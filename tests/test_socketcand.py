"""The socketcand server with python-can's own socketcand client, in-process: the handshake,
feedback from the emulated arm, commands reaching the plant, a channel shared by several
clients, errors a client sees."""

from __future__ import annotations

import socket
import threading
import time

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from hypothesis import given, strategies as st

from cdmtool.config import Config
from cdmtool.drives.c610 import decode_feedback, encode_command
from cdmtool.drives.emulator import EmulatedArm
from cdmtool.drives.socketcand import (
    RAWMODE_GRACE_S,
    SocketcandServer,
    frame_text,
    parse_send,
)
from cdmtool.errors import BusError, InputError
from cdmtool.runtime.plant import SimulatedArm

FRAMES_PER_TICK = {0: 5, 1: 5, 2: 5}  # 4 feedback frames and one tension frame per bus


@pytest.fixture
def served():
    """A started server on a free port with an emulated arm on its buses (ticked by the test),
    and a function that connects python-can's socketcand client to a channel."""
    config = Config()
    server = SocketcandServer(port=0)
    server.start()
    arm = EmulatedArm(SimulatedArm(config.arm, config.sim), server.buses)
    clients = []

    def connect(channel="can0"):
        bus = can.Bus(interface="socketcand", host="127.0.0.1", port=server.port,
                      channel=channel)
        clients.append(bus)
        return bus

    yield server, arm, connect
    for bus in clients:
        bus.shutdown()
    server.close()


def settle():
    """Past the pause after `< rawmode >` during which a new client gets no frames."""
    time.sleep(RAWMODE_GRACE_S + 0.05)


def receive(bus, n, timeout=5.0):
    """``n`` frames from ``bus`` (fewer if ``timeout`` passes)."""
    out, end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None:
            out.append(msg)
    return out


def until(condition, timeout=5.0):
    end = time.monotonic() + timeout
    while not condition() and time.monotonic() < end:
        time.sleep(0.002)
    return condition()


def test_every_tick_a_client_gets_each_motors_feedback_and_the_tension_frame(served):
    _, arm, connect = served
    bus = connect("can1")
    settle()
    for _ in range(20):
        arm.tick()
    frames = receive(bus, 20 * FRAMES_PER_TICK[1])
    ids = [m.arbitration_id for m in frames]
    assert {i: ids.count(i) for i in set(ids)} == {0x201: 20, 0x202: 20, 0x203: 20, 0x204: 20,
                                                   0x302: 20}
    assert all(m.dlc == 8 and not m.is_extended_id and not m.is_error_frame for m in frames)
    last = [m for m in frames if m.arbitration_id == 0x202][-1]
    r = arm.plant.readings
    fb = decode_feedback(last.arbitration_id, last.data)
    assert (fb.angle, fb.rpm, fb.current) == (r.rotor_angle[5], r.rotor_rpm[5],
                                              r.current_counts[5])
    assert abs(last.timestamp - time.time()) < 60  # wall-clock seconds, as socketcand stamps
    assert bus.recv(0.05) is None  # nothing else: the client did not hear can0 or can2


def test_in_real_time_feedback_arrives_at_about_1_khz_per_motor(served):
    _, arm, connect = served
    bus = connect("can0")
    settle()
    stop = threading.Event()
    thread = threading.Thread(target=arm.run, args=(stop,))
    started = time.monotonic()
    thread.start()
    frames = receive(bus, 10**9, timeout=0.5)
    elapsed = time.monotonic() - started
    stop.set()
    thread.join(5)
    per_motor = sum(m.arbitration_id == 0x201 for m in frames) / elapsed
    # loose: a shared 2-core machine skips deadlines; the exact count per tick is tested above
    assert 300 < per_motor <= 1100, per_motor
    assert arm.stats.ticks + arm.stats.skipped_ticks >= 0.3 * elapsed * 1000


def test_a_command_a_client_sends_reaches_the_plant(served):
    server, arm, connect = served
    bus = connect("can2")
    settle()
    bus.send(can.Message(arbitration_id=0x200, data=encode_command([0, -2500, 0, 1200]),
                         is_extended_id=False))
    assert until(lambda: arm.tick() or arm.command[9] != 0)
    assert arm.command[8:12].tolist() == [0, -2500, 0, 1200] and not arm.command[:8].any()
    arm.tick()
    assert arm.plant.applied_current[9] == pytest.approx(-2.5)
    assert server.stats.frames_from_clients == 1 and arm.stats.commands_received == 1


def test_two_clients_on_a_channel_share_it_as_a_bus(served):
    server, arm, connect = served
    stream, logger = connect("can0"), connect("can0")
    other = connect("can1")
    settle()
    for _ in range(3):
        arm.tick()
    assert len(receive(stream, 15)) == 15 and len(receive(logger, 15)) == 15
    cmd = can.Message(arbitration_id=0x200, data=encode_command([700, 0, 0, 0]),
                      is_extended_id=False)
    stream.send(cmd)
    (seen,) = receive(logger, 1)
    assert (seen.arbitration_id, bytes(seen.data)) == (0x200, bytes(cmd.data))
    assert until(lambda: arm.tick() or arm.command[0] == 700)
    # the sender does not hear its own frame, another channel does not hear it at all
    assert all(m.arbitration_id != 0x200 for m in receive(stream, 40, timeout=0.3))
    assert all(m.arbitration_id != 0x200 for m in receive(other, 40, timeout=0.3))
    assert server.clients == 3


def test_an_unknown_channel_is_the_clients_error(served):
    server, _, connect = served
    with pytest.raises(can.CanError, match="could not open bus"):
        connect("can7")
    assert until(lambda: server.clients == 0)
    assert server.stats.refused_clients == 1


def raw_client(port, channel="can0"):
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert sock.recv(64) == b"< hi >"
    sock.sendall(f"< open {channel} >".encode())
    assert sock.recv(64) == b"< ok >"
    sock.sendall(b"< rawmode >")
    assert sock.recv(64) == b"< ok >"
    return sock


def test_bad_commands_are_counted_and_dropped_the_good_ones_still_pass(served):
    server, arm, _ = served
    sock = raw_client(server.port)
    sock.sendall(b"< send 20G 8 0 0 0 0 0 0 0 0 >< send 200 9 1 2 3 4 5 6 7 8 9 >"
                 b"< send 200 8 1 2 >< send 800 0 >< bogus >< rawmode >"
                 b"< send 200 8 3 E8 0 0 0 0 0 0 >")
    assert until(lambda: server.stats.frames_from_clients == 1)
    assert server.stats.bad_commands == 6
    arm.tick()
    assert arm.command[0] == 1000
    sock.sendall(b"< echo >")
    sock.settimeout(5)
    assert b"< echo >" in sock.recv(4096)
    sock.close()
    assert until(lambda: server.clients == 0)


def test_a_command_split_across_packets_is_reassembled(served):
    server, arm, _ = served
    sock = raw_client(server.port, "can1")
    sock.sendall(b"< send 200 8 0 0 0 0 ")
    time.sleep(0.05)
    sock.sendall(b"7 D0 0 0 >")
    assert until(lambda: server.stats.frames_from_clients == 1)
    arm.tick()
    assert arm.command[6] == 2000
    sock.close()


def test_a_port_in_use_is_a_bus_error_before_anything_starts():
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    port = holder.getsockname()[1]
    try:
        with pytest.raises(BusError, match=f"port {port} on 127.0.0.1 is in use"):
            SocketcandServer(port=port)
    finally:
        holder.close()


def test_channel_names_and_ports_are_checked():
    with pytest.raises(InputError, match="must differ"):
        SocketcandServer(["can0", "can0"], port=0)
    with pytest.raises(InputError, match="without spaces"):
        SocketcandServer(["can 0"], port=0)
    with pytest.raises(InputError, match="0–65535"):
        SocketcandServer(port=70000)


def test_two_servers_in_one_process_do_not_mix():
    with SocketcandServer(["a"], port=0) as one, SocketcandServer(["a"], port=0) as two:
        c1 = can.Bus(interface="socketcand", host="127.0.0.1", port=one.port, channel="a")
        try:
            c1.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            assert one.buses[0].recv(5).arbitration_id == 0x123
            assert two.buses[0].recv(0.2) is None
        finally:
            c1.shutdown()


@given(st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
       st.floats(0, 4e9, allow_nan=False))
def test_our_frames_and_python_cans_sends_agree_both_ways(extended, ident, data, stamp):
    ident = ident if extended else ident & 0x7FF
    msg = convert_ascii_message_to_can_message(frame_text(ident, extended, stamp, data))
    assert (msg.arbitration_id, msg.is_extended_id, bytes(msg.data)) == (ident, extended, data)
    assert msg.timestamp == pytest.approx(stamp, abs=2e-6)  # µs, and a double near 4e9
    sent = convert_can_message_to_ascii_message(
        can.Message(arbitration_id=ident, is_extended_id=extended, data=data))
    assert parse_send(sent[2:-2].split()) == (ident, extended, data)


def test_a_failure_of_the_server_thread_is_kept_and_its_clients_are_let_go():
    server = SocketcandServer(port=0)

    def broken():
        raise RuntimeError("a bug in the server")

    server._distribute = broken
    server.start()
    try:
        assert until(lambda: not server.running)
        assert isinstance(server.error, RuntimeError)
    finally:
        server.close()
    assert not server.running


def test_a_side_that_does_not_read_keeps_only_the_newest_frames(monkeypatch):
    from cdmtool.drives import socketcand

    monkeypatch.setattr(socketcand, "MAX_QUEUED", 3)
    server = SocketcandServer(["a"], port=0)  # not started: nothing drains its queue
    try:
        bus = server.buses[0]
        for k in range(5):
            bus.send(can.Message(arbitration_id=0x100 + k, data=b"", is_extended_id=False))
            bus._deliver(can.Message(arbitration_id=0x200 + k, data=b"", is_extended_id=False))
        assert [f[0] for f in bus._outbox] == [0x102, 0x103, 0x104]
        assert [bus.recv(0).arbitration_id for _ in range(3)] == [0x202, 0x203, 0x204]
        assert bus.recv(0) is None
    finally:
        server.close()
