"""Opening the buses with python-can: overrides, python-can's config, errors, shutdown."""

from __future__ import annotations

import socket
import threading
import uuid

import can
import pytest

from cdmtool.drives.buses import (
    bus_configs,
    bus_description,
    buses_open,
    open_buses,
    shutdown_buses,
    with_overrides,
)
from cdmtool.drives.busmap import BusSettings
from cdmtool.errors import BusError, InputError


@pytest.fixture(autouse=True)
def no_python_can_config(monkeypatch, tmp_path):
    """python-can's own config empty unless a test sets it (no CAN_* variable, no ~/.canrc)."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})


def _virtual(**kw) -> BusSettings:
    """Three channels of python-can's virtual bus, unique to the test."""
    tag = uuid.uuid4().hex[:8]
    return BusSettings(interface="virtual", channels=tuple(f"{tag}-{b}" for b in range(3)), **kw)


def _frame(arbitration_id: int = 0x200, data: bytes = bytes(range(8))) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def is_closed(bus: can.BusABC) -> bool:
    """Whether python-can has shut the bus down: it then refuses to receive (its public
    behaviour; the flag behind it is private)."""
    try:
        bus.recv(timeout=0)
    except can.CanOperationError:
        return True
    return False


def test_virtual_buses_carry_frames_between_two_openers_of_the_same_channels():
    s = _virtual()
    with buses_open(s) as host, buses_open(s) as arm:
        assert len(host) == 3 and all(isinstance(b, can.BusABC) for b in host)
        host[1].send(_frame())
        got = arm[1].recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x200 and bytes(got.data) == bytes(
            range(8))
        assert arm[0].recv(timeout=0) is None and arm[2].recv(timeout=0) is None
        arm[2].send(_frame(0x203))
        assert host[2].recv(timeout=1.0).arbitration_id == 0x203
    assert all(is_closed(b) for b in host + arm)


def test_the_command_line_overrides_the_config():
    s = _virtual()
    tag = uuid.uuid4().hex[:8]
    configs = bus_configs(s, channels=[f"{tag}a", f"{tag}b", f"{tag}c"], bitrate=500_000)
    assert [c["channel"] for c in configs] == [f"{tag}a", f"{tag}b", f"{tag}c"]
    assert {c["interface"] for c in configs} == {"virtual"}
    assert {c["bitrate"] for c in configs} == {500_000}
    assert with_overrides(s) is s
    with pytest.raises(InputError, match=r"--channel: 'x' is listed twice"):
        with_overrides(s, channels=["x", "y", "x"])
    with pytest.raises(InputError, match=r"cables 9–12 are on bus 2, which has no channel "
                                         r"\(--channel has 2"):
        with_overrides(s, channels=["x", "y"])
    with pytest.raises(InputError, match=r"--bitrate must be ≤ 1e\+06 bit/s"):
        with_overrides(s, bitrate=2_000_000)
    with pytest.raises(TypeError, match="one per bus"):
        with_overrides(s, channels="can0")


def test_can_interface_is_honoured_when_the_config_names_none(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    s = BusSettings(channels=tuple(f"{uuid.uuid4().hex[:8]}-{b}" for b in range(3)))
    assert s.interface == ""
    with buses_open(s) as buses:
        assert all(type(b).__name__ == "VirtualBus" for b in buses)
    assert bus_description(s).startswith("virtual ")
    # ... and the config's interface overrides it
    monkeypatch.setenv("CAN_INTERFACE", "no-such-thing")
    assert bus_configs(_virtual())[0]["interface"] == "virtual"
    with pytest.raises(BusError, match=r"unknown CAN interface 'no-such-thing' \(from "
                                       r"CAN_INTERFACE"):
        open_buses(s)


def test_python_cans_config_file_gives_interface_specific_keys(tmp_path):
    (tmp_path / ".canrc").write_text("[default]\ninterface = socketcand\nhost = 10.0.0.7\n"
                                     "port = 29536\n")
    configs = bus_configs(BusSettings())
    assert [(c["interface"], c["host"], c["port"]) for c in configs] == [
        ("socketcand", "10.0.0.7", 29536)] * 3
    assert bus_description(BusSettings()) == ("socketcand can0, can1, can2 on 10.0.0.7:29536 at "
                                              "1 Mbit/s")


def test_no_interface_anywhere_is_a_bus_error():
    with pytest.raises(BusError, match="no CAN interface: set bus.interface in the config, pass "
                                       "--interface, or set CAN_INTERFACE"):
        open_buses(BusSettings())


def test_an_unknown_interface_lists_python_cans():
    with pytest.raises(BusError) as err:
        open_buses(BusSettings(), interface="socketcann")
    message = str(err.value)
    assert err.value.exit_code == 7 and "\n" not in message
    assert message.startswith("unknown CAN interface 'socketcann' (from --interface); "
                              "python-can knows: ")
    assert all(name in message for name in can.interfaces.VALID_INTERFACES)
    assert "(from bus.interface)" in bus_description(BusSettings(interface="socketcann"))


def test_a_socketcan_channel_that_does_not_exist_is_named():
    pytest.importorskip("can.interfaces.socketcan")
    try:
        can.Bus(interface="socketcan", channel="can9").shutdown()
        pytest.skip("this machine has a can9")
    except OSError as e:
        reason = e.strerror          # "No such device", or no AF_CAN in this kernel
    with pytest.raises(BusError) as err:
        open_buses(BusSettings(), interface="socketcan", channels=["can9", "can1", "can2"])
    assert str(err.value) == f"cannot open CAN bus 0 (socketcan channel 'can9'): {reason}"


def test_a_missing_driver_is_one_line(monkeypatch):
    def no_driver(*args, **kwargs):
        raise can.CanInterfaceNotImplementedError("Cannot import module can.interfaces.gs_usb "
                                                  "for CAN interface 'gs_usb': No module named "
                                                  "'usb'")

    monkeypatch.setattr(can, "Bus", no_driver)
    with pytest.raises(BusError, match=r"^cannot open CAN bus 0 \(gs_usb channel 'can0'\): "
                                       r"Cannot import module .* No module named 'usb'$"):
        open_buses(BusSettings(interface="gs_usb"))


def test_socketcand_needs_host_and_port():
    with pytest.raises(BusError, match="socketcand interface needs the server's host and port"):
        open_buses(BusSettings(interface="socketcand"))


def test_every_open_bus_is_shut_down_when_the_second_fails(monkeypatch):
    real, made = can.Bus, []

    def flaky(channel, interface, **kwargs):
        if channel.endswith("-1"):
            raise can.CanInitializationError("device busy")
        made.append(real(channel, interface, **kwargs))
        return made[-1]

    monkeypatch.setattr(can, "Bus", flaky)
    s = _virtual()
    with pytest.raises(BusError, match=r"cannot open CAN bus 1 \(virtual channel '.*-1'\): "
                                       r"device busy"):
        open_buses(s)
    assert len(made) == 1 and is_closed(made[0])


class _FailingShutdown:
    channel_info = "stuck"

    def shutdown(self):
        raise can.CanOperationError("adapter\nunplugged")


def test_every_bus_is_shut_down_even_if_one_shutdown_fails(monkeypatch):
    s = _virtual()
    buses = open_buses(s)
    failures = shutdown_buses([buses[0], _FailingShutdown(), buses[2]])
    assert failures == ["cannot shut down CAN bus 1 (stuck): adapter unplugged"]
    assert is_closed(buses[0]) and is_closed(buses[2])
    buses[1].shutdown()

    opened = []
    monkeypatch.setattr("cdmtool.drives.buses.open_buses",
                        lambda *a, **k: opened.extend([open_buses(_virtual())[0],
                                                       _FailingShutdown()]) or opened)
    with pytest.raises(BusError, match=r"cannot shut down CAN bus 1 \(stuck\)"), buses_open(s):
        pass
    assert is_closed(opened[0])
    # an exception in the body is what propagates, the buses shut down all the same
    opened.clear()
    with pytest.raises(KeyError), buses_open(s):
        raise KeyError("body")
    assert is_closed(opened[0])


def _fake_socketcand(server: socket.socket, channels: list[str]) -> None:
    """Enough of socketcand's rawmode for python-can's client: handshake, then each frame sent
    comes back as a received frame."""
    def serve(conn: socket.socket) -> None:
        with conn:
            try:
                conn.sendall(b"< hi >")
                opening = conn.recv(256)
            except OSError:             # open_buses' probe closed the connection at once
                return
            if not opening:
                return                  # open_buses' probe: is anyone listening?
            channels.append(opening.decode()[len("< open "):-2])
            conn.sendall(b"< ok >")
            assert conn.recv(256) == b"< rawmode >"
            conn.sendall(b"< ok >")
            while data := conn.recv(256):
                _, _send, can_id, _dlc, *data_bytes, _ = data.decode().split(" ")
                payload = "".join(f"{int(x, 16):02x}" for x in data_bytes)
                conn.sendall(f"< frame {can_id} 0.000000 {payload} >".encode())

    while True:
        try:
            conn, _ = server.accept()
        except OSError:
            return
        threading.Thread(target=serve, args=(conn,), daemon=True).start()


def test_socketcand_buses_open_without_hardware():
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    channels: list[str] = []
    threading.Thread(target=_fake_socketcand, args=(server, channels), daemon=True).start()
    try:
        s = BusSettings(interface="socketcand")
        assert bus_description(s, host="127.0.0.1", port=port) == (
            f"socketcand can0, can1, can2 on 127.0.0.1:{port} at 1 Mbit/s")
        with buses_open(s, host="127.0.0.1", port=port) as buses:
            assert channels == ["can0", "can1", "can2"]
            buses[2].send(_frame(0x1FF, bytes([1, 2, 3, 4, 0xFC, 0x18, 0, 0x10])))
            echo = buses[2].recv(timeout=2.0)
            assert echo.arbitration_id == 0x1FF
            assert bytes(echo.data) == bytes([1, 2, 3, 4, 0xFC, 0x18, 0, 0x10])
    finally:
        server.close()


def test_no_socketcand_server_is_said_at_once():
    """python-can's client would retry for 10 s, logging a warning each time."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(BusError, match=rf"^no socketcand server at 127.0.0.1:{port}: "
                                       r"Connection refused$"):
        open_buses(BusSettings(interface="socketcand"), host="127.0.0.1", port=port)


def test_socketcand_turns_nagle_off_unless_told_otherwise():
    s = BusSettings(interface="socketcand")
    assert bus_configs(s, host="h", port=1)[0]["tcp_tune"] is True
    assert bus_configs(s, host="h", port=1, tcp_tune=False)[0]["tcp_tune"] is False
    assert "tcp_tune" not in bus_configs(_virtual())[0]
