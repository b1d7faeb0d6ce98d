"""Another host on the bus (issue 16 §2): the pre-flight refuses a bus on which someone else
sends command frames, a foreign command to the run's ESCs in the loop is a fault, a GM6020's
controller is told apart, and this host's own frames echoed back are never taken for another
host's — with and without a bus that echoes."""

from __future__ import annotations

import dataclasses
import threading
import time

import can
import numpy as np
import pytest

from test_stream import wait_emulator_ticks

from cdmtool.drives.busmap import BusMap
from cdmtool.drives.c610 import encode_command
from cdmtool.drives.link import ArmLink
from cdmtool.errors import SafetyStop
from cdmtool.config import Config
from cdmtool.planning.convolution import convolution_profile
from cdmtool.runlog.reader import read_run_log
from cdmtool.runtime.emulated import emulated_arm
from cdmtool.runtime.stream import stream_run
from cdmtool.config.stream import StreamSettings

QUICK = StreamSettings(tare_s=0.1, settle_s=0.1, preflight_timeout_s=2.0,
                       feedback_timeout_s=0.2, watchdog_s=0.2)
CONFIG = dataclasses.replace(Config(), stream=QUICK)
BUSMAP = BusMap(CONFIG.bus)
MOVE = convolution_profile(np.array([0.4, -0.2, -0.2]), CONFIG.planner.limits, 1000.0, "phase",
                           None)


class OtherHost:
    """A second controller on bus ``bus`` of an emulated arm, sending ``frames`` (ID, 4
    currents) every millisecond in a thread while running."""

    def __init__(self, channel: str, frames):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames = frames
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.is_set():
            for ident, values in self.frames:
                self.bus.send(can.Message(arbitration_id=ident, is_extended_id=False,
                                          data=encode_command(values)))
                self.sent += 1
            time.sleep(1e-3)

    def __enter__(self):
        self.thread.start()
        # until its first frames are on the bus (an event, not a sleep's length)
        end = time.monotonic() + 30
        while not self.sent and time.monotonic() < end:
            time.sleep(1e-3)
        assert self.sent, "the other host sent nothing"
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(1.0)
        self.bus.shutdown()


def _channel(arm, bus: int) -> str:
    return arm.buses[bus].channel_id


def _run(link, tmp_path, name="run.mcap", **kwargs):
    try:
        return stream_run(MOVE, CONFIG, link, log_path=tmp_path / name, realtime=False,
                          settings=CONFIG.stream, **kwargs)
    except SafetyStop as e:
        return e


def test_the_pre_flight_refuses_a_bus_another_host_commands_and_names_id_and_bus(tmp_path):
    """Two `stream`s against one arm both ended "done": now the second's pre-flight hears the
    first's 0x200 frames, refuses (exit 8) before any current, and names the ID and the bus."""
    with emulated_arm(CONFIG, BUSMAP) as arm:
        with OtherHost(_channel(arm, 1), [(0x200, (300, -300, 0, 0))]):
            outcome = _run(ArmLink(arm.buses, BUSMAP), tmp_path)
    assert isinstance(outcome, SafetyStop) and outcome.exit_code == 8
    message = str(outcome)
    assert message.startswith("pre-flight: another host sends command frames on the bus")
    assert "0x200 on bus 1 (can1) ×" in message
    assert "a second `cdmtool stream` on the same bus?" in message
    assert not (tmp_path / "run.mcap").exists()        # refused before the log


def test_a_gm6020_controller_on_the_bus_is_told_apart(tmp_path):
    """0x1FF and 0x2FF (a GM6020's voltage commands): the message says a GM6020 is there and
    why it collides with C610 IDs 5–8 (DESIGN §2)."""
    with emulated_arm(CONFIG, BUSMAP) as arm:
        with OtherHost(_channel(arm, 2), [(0x1FF, (1000, 0, 0, 0)), (0x2FF, (0, 0, 0, 0))]):
            outcome = _run(ArmLink(arm.buses, BUSMAP), tmp_path)
    assert isinstance(outcome, SafetyStop)
    message = str(outcome)
    assert "0x1FF on bus 2 (can2)" in message and "0x2FF on bus 2 (can2)" in message
    assert "a GM6020 is on bus 2" in message and "the IDs of C610s 5–8" in message
    # 0x1FF alone cannot tell the two apart, and says so
    with emulated_arm(CONFIG, BUSMAP) as arm:
        with OtherHost(_channel(arm, 0), [(0x1FF, (0, 0, 0, 0))]):
            outcome = _run(ArmLink(arm.buses, BUSMAP), tmp_path, name="b.mcap")
    assert "0x1FF carries C610 ESC IDs 5–8 and GM6020 IDs 1–4" in str(outcome)


@pytest.mark.parametrize("echo", [False, True], ids=["no-echo", "echo"])
def test_a_foreign_command_in_the_loop_is_a_fault_with_zero_current(tmp_path, echo):
    """Another host's one 0x200 frame to the run's ESCs mid-move stops the run: zero current
    on every motor, the stop reason names it, the log reads back — on buses that echo this
    host's frames too (where the run's own frames come back and are not taken for it)."""
    with emulated_arm(CONFIG, BUSMAP) as arm:
        buses = [can.Bus(interface="virtual", channel=_channel(arm, b),
                         receive_own_messages=echo) for b in range(BUSMAP.n_buses)]
        other = can.Bus(interface="virtual", channel=_channel(arm, 2))
        link = ArmLink(buses, BUSMAP)

        sent = []

        def hook(k: int) -> None:
            # k is the sample a tick plays: on the clock, a sample whose tick was skipped is
            # not seen, so the frame goes at the first tick at or after sample 150
            if k >= 150 and not sent:
                sent.append(k)
                other.send(can.Message(arbitration_id=0x200, is_extended_id=False,
                                       data=encode_command((0, 500, 0, 0))))
        try:
            outcome = _run(link, tmp_path, tick_hook=hook)
            wait_emulator_ticks(arm, 2)   # its next ticks take in the last frames
            assert not arm.emulator.command.any() and not arm.plant.applied_current.any()
        finally:
            other.shutdown()
            for bus in buses:
                bus.shutdown()
    assert isinstance(outcome, SafetyStop)
    assert ("another host commands this run's ESCs: 0x200 on bus 2 (can2), to cable 09, cable "
            "10, cable 11, cable 12, a frame this run did not send") in str(outcome)
    result = outcome.result
    # stopped within 3 ticks of the frame (the tick it arrived in or the next ones; ticks
    # run, not samples: on the clock a skipped deadline skips its sample too, and beside the
    # emulated arm's thread the loop skips some on an idle machine)
    played = result.sample.tolist()
    assert 0 <= len(played) - 1 - played.index(sent[0]) <= 3 and result.foreign_frames == 1
    if echo:
        assert result.echoed_frames >= 3 * (result.ticks - 3)
    else:
        assert result.echoed_frames == 0
    run = read_run_log(tmp_path / "run.mcap")
    assert run.complete and "another host commands" in run.events.iloc[-1]["reason"]


def test_own_frames_echoed_back_are_not_another_hosts_and_a_run_ends_done(tmp_path):
    """python-can's receive_own_messages: every command frame of the run comes back; the run
    ends "done" with no foreign frame."""
    with emulated_arm(CONFIG, BUSMAP) as arm:
        buses = [can.Bus(interface="virtual", channel=_channel(arm, b),
                         receive_own_messages=True) for b in range(BUSMAP.n_buses)]
        try:
            result = _run(ArmLink(buses, BUSMAP), tmp_path)
        finally:
            for bus in buses:
                bus.shutdown()
    assert result.stop_reason == "done", result
    assert result.foreign_frames == 0 and result.echoed_frames >= 3 * result.ticks


def test_each_frame_sent_accounts_for_one_echo_only():
    """A foreign host sending the very payload this host sent (both zero, in a tare) is found
    by count: two zero frames sent and three received is one foreign frame. An echo of a
    frame never sent, or of one long gone from the ring, is foreign."""
    from cdmtool.drives.link import ECHO_RING

    buses = [can.Bus(interface="virtual", channel=f"echo-count-{b}") for b in range(3)]
    try:
        link = ArmLink(buses, BUSMAP)
        zero = bytes(8)
        link.send_zero()
        link.send_zero()
        for _ in range(2):
            link._receive(0, 0.0, 0x200, False, False, zero)
        assert link.echoed_frames == 2 and not link.foreign_seen and not link.foreign_command
        link._receive(0, 0.0, 0x200, False, False, zero)
        assert link.foreign_seen == {(0, 0x200): 1}
        assert link.foreign_command.startswith("another host commands this run's ESCs: 0x200 "
                                               "on bus 0 (can0), to cable 01, cable 02")
        other = ArmLink(buses, BUSMAP)
        other.send_currents(np.full(12, 100, dtype=np.int16))
        for _ in range(ECHO_RING):          # the ring forgets the oldest sends
            other.send_zero()
        other._receive(1, 0.0, 0x200, False, False, encode_command((100,) * 4))
        assert other.foreign_seen == {(1, 0x200): 1} and other.echoed_frames == 0
    finally:
        for bus in buses:
            bus.shutdown()
