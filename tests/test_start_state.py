"""The arm where the profile starts (issue 16 §3): the pre-flight refuses an arm left at another
pose, printing each cable's offset; `sim serve` says its state when a client connects, can
reset the arm for a new client, and says when its motors keep a current no one commands."""

from __future__ import annotations

import dataclasses
import time

import can
import numpy as np
from test_stream import wait_emulator_ticks

from cdmtool.config import Config
from cdmtool.config.stream import StreamSettings
from cdmtool.drives.busmap import BusMap
from cdmtool.drives.c610 import encode_command
from cdmtool.drives.link import ArmLink
from cdmtool.errors import SafetyStop
from cdmtool.planning.convolution import convolution_profile
from cdmtool.runtime.emulated import emulated_arm, served_arm
from cdmtool.runtime.stream import stream_run

QUICK = StreamSettings(tare_s=0.1, settle_s=0.1, preflight_timeout_s=2.0,
                       feedback_timeout_s=0.2, watchdog_s=0.2)
CONFIG = dataclasses.replace(Config(), stream=QUICK)
BUSMAP = BusMap(CONFIG.bus)
MOVE = convolution_profile(np.array([0.3, -0.15, -0.15]), CONFIG.planner.limits, 1000.0,
                           "phase", None)
POSE = np.radians([0.0, 12.0, 0.0, 0.0, 0.0, 10.0, 8.0, 0.0])


def _stream(arm, **kwargs):
    try:
        return stream_run(MOVE, CONFIG, ArmLink(arm.buses, BUSMAP), realtime=False,
                          settings=CONFIG.stream, **kwargs)
    except SafetyStop as e:
        return e


def test_an_arm_left_at_a_pose_is_refused_by_the_pre_flight_with_each_cables_offset():
    """A second run after one that ended at a pose used to stop mid-move on a slack cable:
    the pre-flight now sees the tensions of the wrong pose and refuses before any current,
    printing every cable's offset from the model's tensions at the profile's start."""
    with emulated_arm(CONFIG, BUSMAP, from_joints=POSE) as arm:
        outcome = _stream(arm)            # a profile from the straight arm
        wait_emulator_ticks(arm, 2)       # it has read whatever was sent
        assert not arm.emulator.command.any()
    assert isinstance(outcome, SafetyStop) and outcome.exit_code == 8
    message = str(outcome)
    assert message.startswith("pre-flight: the arm is not where the profile starts (straight, "
                              "sliders at 0): the tensions at rest differ from the model's "
                              "there by more than stream.start_tolerance 10 N")
    offsets = [float(part.split()[1]) for part in
               message.split("measured − expected per cable: ")[1].split(" (")[0].split(", ")]
    assert len(offsets) == 12 and max(abs(d) for d in offsets) > 10.0
    # from where the arm is, the same profile runs; so does the straight arm with a 100 g load
    # the host was not told of (within the tolerance)
    with emulated_arm(CONFIG, BUSMAP, from_joints=POSE) as arm:
        assert _stream(arm, from_joints=POSE).stop_reason == "done"
    with emulated_arm(CONFIG, BUSMAP, load_g=100.0) as arm:
        result = _stream(arm, desired_tension="model")
        assert not isinstance(result, SafetyStop) or "not where the profile starts" not in \
            str(result)


def test_sim_serve_says_its_state_keeps_no_current_silently_and_resets_for_a_new_client():
    """A client that dies with its currents on: `sim serve` (on command loss keep) says the
    motors keep them; a new client connecting finds the arm reset with --reset-on-connect,
    and `sim serve` says the state it finds."""
    with served_arm(reset_on_connect=True) as served:
        def connect():
            return can.Bus(interface="socketcand", host=served.host, port=served.port,
                           channel="can0")
        bus = connect()
        time.sleep(0.3)
        for _ in range(20):          # 1 A on cable 01, then the client dies
            bus.send(can.Message(arbitration_id=0x200, is_extended_id=False,
                                 data=encode_command((1000, 0, 0, 0))))
            time.sleep(1e-3)
        bus.shutdown()
        deadline = time.monotonic() + 10.0
        while not any("KEEP their last currents" in line for line in served.lines) and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        again = connect()
        deadline = time.monotonic() + 10.0
        while sum("a client connected" in line for line in served.lines) < 2 and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        again.shutdown()
    lines = served.lines
    kept = [line for line in lines if "KEEP their last currents" in line]
    assert kept and kept[0].startswith("note: commands lost") and "up to 1.00 A" in kept[0]
    connected = [line for line in lines if "a client connected" in line]
    assert len(connected) >= 2
    assert all("(the arm reset to its start)" in line for line in connected)
    assert "motors up to 0 rpm" in connected[-1] and "currents up to 0.00 A" in connected[-1]
