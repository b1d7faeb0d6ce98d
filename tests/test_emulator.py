"""The emulated arm in lock-step on python-can virtual buses: commands in, feedback and tensions
out, what a C610 does when commands stop, frames it does not know."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import uuid

import can
import cantools
import numpy as np
import pytest

from cdmtool.config import Config
from cdmtool.drives.c610 import dbc_path, decode_feedback, encode_command, is_feedback
from cdmtool.drives.emulator import EmulatedArm, default_cable_map
from cdmtool.drives.tension import decode_tensions, is_tension
from cdmtool.errors import InputError
from cdmtool.runtime.plant import SimulatedArm

TENSION_DB = cantools.database.load_file(str(dbc_path("tension.dbc")))


@pytest.fixture
def rig():
    """An emulated arm on three fresh virtual buses and the host's end of each."""
    made = []

    def make(**kwargs):
        config = Config()
        sim = kwargs.pop("sim", config.sim)
        plant = SimulatedArm(config.arm, sim, seed=1)
        names = [f"emu-test-{uuid.uuid4().hex}" for _ in range(3)]
        buses = [can.Bus(interface="virtual", channel=n, preserve_timestamps=True)
                 for n in names]   # as emulated_arm makes them: the frames' stamps kept
        hosts = [can.Bus(interface="virtual", channel=n) for n in names]
        made.extend(buses + hosts)
        return EmulatedArm(plant, buses, **kwargs), hosts

    yield make
    for bus in made:
        bus.shutdown()


def drain(hosts):
    """Every frame waiting on the host's buses: (bus index, message)."""
    out = []
    for b, bus in enumerate(hosts):
        while (msg := bus.recv(0)) is not None:
            out.append((b, msg))
    return out


def command(bus, frame_id, counts):
    bus.send(can.Message(arbitration_id=frame_id, data=encode_command(counts),
                         is_extended_id=False))


def rpm_of(frames, bus, esc_id):
    return [decode_feedback(m.arbitration_id, m.data).rpm for b, m in frames
            if b == bus and m.arbitration_id == 0x200 + esc_id][-1]


def test_a_command_of_2_a_to_esc_1_on_bus_0_spins_cable_1(rig):
    arm, hosts = rig()
    speeds = []
    for _ in range(20):
        command(hosts[0], 0x200, [2000, 0, 0, 0])
        arm.tick()
        speeds.append(rpm_of(drain(hosts), 0, 1))
    assert speeds[-1] > speeds[0] and speeds[-1] > 100
    assert arm.command[0] == 2000 and not arm.command[1:].any()
    assert arm.plant.applied_current[0] == pytest.approx(2.0)


def test_each_tick_sends_every_feedback_frame_and_the_three_tension_frames(rig):
    arm, hosts = rig()
    arm.tick()
    frames = drain(hosts)
    bus_of, esc_of = default_cable_map()
    expected = {(b, 0x200 + e) for b, e in zip(bus_of, esc_of)} | {(0, 0x301), (1, 0x302),
                                                                  (2, 0x303)}
    assert sorted((b, m.arbitration_id) for b, m in frames) == sorted(expected)
    assert all(m.dlc == 8 and not m.is_extended_id for _, m in frames)
    assert arm.stats.frames_sent == 15 and arm.stats.ticks == 1


def test_the_tension_frames_go_at_bus_tension_rate_hz(rig):
    from cdmtool.drives.emulator import tension_every_ticks

    assert [tension_every_ticks(r) for r in (1000.0, 500.0, 250.0, 0.0)] == [1, 2, 4, 0]
    arm, hosts = rig(tension_every_ticks=tension_every_ticks(500.0))
    counts = []
    for _ in range(4):
        arm.tick()
        counts.append(sum(m.arbitration_id >= 0x301 for _, m in drain(hosts)))
    assert counts == [3, 0, 3, 0]



def first_period_with_current(currents):
    return next(k for k, i in enumerate(currents) if i != 0)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_a_command_acts_after_sim_delay_ticks_as_in_sim_run(rig, delay):
    """The buses add no period: a command received before a period acts ``delay_ticks``
    periods later, the period in which `sim run`'s plant, stepped with it, applies it (over
    socketcand, `sim serve` once took a tick off the config's delay: the served arm was
    faster than the one it said it was)."""
    sim = dataclasses.replace(Config().sim, delay_ticks=delay)
    arm, hosts = rig(sim=sim)
    reference = SimulatedArm(Config().arm, sim, seed=1)
    served, stepped = [], []
    for k in range(6):
        counts = [2000, 0, 0, 0] if k >= 1 else [0, 0, 0, 0]
        command(hosts[0], 0x200, counts)
        arm.tick()
        frames = drain(hosts)
        served.append([decode_feedback(m.arbitration_id, m.data).current for b, m in frames
                       if b == 0 and m.arbitration_id == 0x201][-1])
        reference.step(np.array(counts + [0] * 8, dtype=float))
        stepped.append(reference.applied_current[0])
    assert first_period_with_current(served) == first_period_with_current(stepped) == 1 + delay


def test_feedback_decodes_to_the_plants_readings_after_the_step(rig):
    arm, hosts = rig()
    for k in range(30):
        command(hosts[0], 0x200, [3000, -2000, 1000, 0])
        command(hosts[1], 0x200, [-1500, 500, 0, 2500])
        arm.tick()
        frames = drain(hosts)
    r = arm.plant.readings  # the measurement the last tick sent
    bus_of, esc_of = default_cable_map()
    for c in range(12):
        (msg,) = [m for b, m in frames if b == bus_of[c] and m.arbitration_id == 0x200 + esc_of[c]]
        fb = decode_feedback(msg.arbitration_id, msg.data)
        assert (fb.esc_id, fb.angle, fb.rpm, fb.current) == (
            esc_of[c], r.rotor_angle[c], r.rotor_rpm[c], r.current_counts[c])
    assert r.current_counts[:8].tolist() == [3000, -2000, 1000, 0, -1500, 500, 0, 2500]
    assert arm.state.time == pytest.approx(30e-3)


def test_tension_frames_decode_with_cantools_to_the_plants_tensions(rig):
    sim = dataclasses.replace(Config().sim, tension_noise=0.0, tension_resolution=0.0)
    arm, hosts = rig(sim=sim)
    for _ in range(5):
        command(hosts[2], 0x200, [1000, 1000, -1000, 0])
        arm.tick()
        frames = drain(hosts)
    truth = arm.state.tensions
    for b, msg in frames:
        if not is_tension(msg.arbitration_id):
            continue
        k = msg.arbitration_id - 0x301
        assert b == k  # on the bus of its first cable (default map)
        decoded = TENSION_DB.decode_message(msg.arbitration_id, msg.data)
        ours = decode_tensions(msg.data)
        for i in range(4):
            assert decoded[f"Cable{4 * k + i + 1:02d}_Tension"] == pytest.approx(ours[i])
            assert ours[i] == pytest.approx(truth[4 * k + i], abs=0.005 + 1e-9)


@pytest.mark.parametrize("mode", ["keep", "zero"])
def test_when_commands_stop_a_motor_keeps_or_zeroes_its_current(rig, mode):
    arm, hosts = rig(on_command_loss=mode, command_timeout_ticks=2)
    for _ in range(3):
        command(hosts[1], 0x1FF, [0, 0, 0, 0])  # no cable there: known, ignored
        command(hosts[1], 0x200, [0, 4000, 0, 0])
        arm.tick()
    assert arm.plant.applied_current[5] == pytest.approx(4.0)
    arm.tick()  # one silent tick: within the timeout, the command holds either way
    assert arm.command[5] == 4000 and arm.stats.command_losses == (12 - 4) * 4  # bus 1 heard
    for _ in range(5):
        arm.tick()
    held = 4000 if mode == "keep" else 0
    assert arm.command[5] == held
    assert arm.plant.applied_current[5] == pytest.approx(held / 1000)
    assert arm.stats.frames_unknown == 0 and arm.stats.commands_received == 6


@pytest.mark.parametrize("mode", ["keep", "zero"])
def test_a_late_tick_times_commands_out_in_the_period_they_time_out(rig, mode):
    """A C610's timer does not wait for the emulator's thread: after a host that fell silent,
    a tick that catches up 6 periods zeroes the current in the period of the timeout, not in
    the one the thread woke in."""
    arm, hosts = rig(on_command_loss=mode, command_timeout_ticks=2)
    command(hosts[1], 0x200, [0, 4000, 0, 0])
    arm.tick()                       # period 0: heard
    steps = []
    step = arm.plant.step
    arm.plant.step = lambda current: (steps.append(current[5]), step(current))
    arm.tick(catch_up=5)             # periods 1…5 missed, 6 now: nothing heard
    assert arm.stats.ticks == 7
    if mode == "zero":
        assert steps == [4000, 0, 0, 0, 0, 0] and arm.lost_at[5] == 2
        assert arm.zero_since == 2   # every motor at zero since
        assert arm.lost_at[[0, 1, 2, 3]].tolist() == [-1] * 4   # they carried no current
    else:
        assert steps == [4000] * 6 and arm.lost_at[5] == -1 and arm.keeping_lost_current
        assert arm.zero_since == -1


def test_a_motor_that_loses_its_frame_stops_alone(rig):
    arm, hosts = rig(on_command_loss="zero", command_timeout_ticks=1)
    for _ in range(2):
        command(hosts[0], 0x200, [1000] * 4)
        command(hosts[1], 0x200, [1000] * 4)
        arm.tick()
    command(hosts[0], 0x200, [1000] * 4)  # bus 1 falls silent
    arm.tick()
    assert arm.command[:4].tolist() == [1000] * 4 and not arm.command[4:].any()


def test_the_latest_command_in_a_tick_wins(rig):
    arm, hosts = rig()
    command(hosts[0], 0x200, [1000, 0, 0, 0])
    command(hosts[0], 0x200, [-700, 0, 0, 0])
    arm.tick()
    assert arm.command[0] == -700


def test_unknown_frames_are_counted_not_fatal(rig):
    arm, hosts = rig()
    hosts[0].send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
    hosts[1].send(can.Message(arbitration_id=0x200, data=b"\x01\x02", is_extended_id=False))
    hosts[2].send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=True))
    hosts[0].send(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False))
    command(hosts[2], 0x200, [0, 0, 1500, 0])
    arm.tick()
    s = arm.stats
    assert (s.frames_received, s.frames_unknown, s.commands_received) == (5, 4, 1)
    assert arm.command[10] == 1500 and arm.stats.ticks == 1


def test_a_custom_map_puts_each_cable_on_its_bus_and_esc(rig):
    cable_bus = [0] * 6 + [1] * 6
    cable_esc = [1, 2, 3, 4, 5, 8, 1, 2, 3, 4, 5, 6]
    arm, hosts = rig(cable_bus=cable_bus, cable_esc_id=cable_esc)
    command(hosts[0], 0x1FF, [0, 0, 0, 2500])  # ESC 8 on bus 0 = cable 6
    arm.tick()
    frames = drain(hosts)
    assert arm.command.tolist() == [0] * 5 + [2500] + [0] * 6
    assert sorted(m.arbitration_id for b, m in frames if b == 0 and is_feedback(m.arbitration_id)) \
        == [0x201, 0x202, 0x203, 0x204, 0x205, 0x208]
    # tension frames on the bus of their first cable: cables 1, 5 → bus 0; cable 9 → bus 1
    assert sorted((b, m.arbitration_id) for b, m in frames if is_tension(m.arbitration_id)) \
        == [(0, 0x301), (0, 0x302), (1, 0x303)]
    assert not [m for b, m in frames if b == 2]


@pytest.mark.parametrize("cable_bus, cable_esc, match", [
    ([0] * 12, list(range(1, 13)), "ESC ID must be 1–8"),
    ([0] * 12, [1] * 12, "cables 01 and 02 both have ESC ID 1 on bus 0"),
    ([3] + [0] * 11, list(range(1, 13)), "cable 01 is on bus 3"),
    ([0] * 11, [1] * 11, "each of the 12 cables"),
])
def test_a_bad_bus_map_is_refused(rig, cable_bus, cable_esc, match):
    with pytest.raises(InputError, match=match):
        rig(cable_bus=cable_bus, cable_esc_id=cable_esc)


def test_a_bad_loss_mode_or_timeout_is_refused(rig):
    with pytest.raises(InputError, match="on_command_loss"):
        rig(on_command_loss="hold")
    with pytest.raises(InputError, match="timeout"):
        rig(command_timeout_ticks=0)


def test_run_ticks_until_stopped_and_counts_overruns_without_bursts(rig):
    arm, _ = rig()
    stop = threading.Event()
    thread = threading.Thread(target=arm.run, args=(stop,))
    thread.start()
    while arm.stats.ticks < 20:
        time.sleep(0.005)
    stop.set()
    thread.join(5)
    assert not thread.is_alive()

    # a hiccup: the first ticks take 20 ms each. The plant still runs every period (the arm's
    # physics keeps to the wall clock), and every period's frames are sent, late: the host
    # loses none (their stamps: the lock-step test below)
    slow, hosts = rig()
    step = slow.plant.step
    steps = {"n": 0}

    def hiccup_step(counts):
        steps["n"] += 1
        steps["last"] = time.monotonic()
        steps.setdefault("first", steps["last"])
        if steps["n"] <= 3:
            time.sleep(20e-3)
        return step(counts)

    slow.plant.step = hiccup_step
    stop = threading.Event()
    thread = threading.Thread(target=slow.run, args=(stop,))
    thread.start()
    time.sleep(0.2)
    stop.set()
    thread.join(5)
    # from its first plant step to its last: a thread held from its last sleep until the stop,
    # or the join, runs no tick, and no lateness says so (a CI run with two busy loops: 105
    # periods behind at the join, its worst lateness 44 ms)
    elapsed_ticks = (steps["last"] - steps["first"]) / 1e-3
    s = slow.stats
    assert s.overruns >= 1 and s.skipped_ticks >= 40
    assert 18 <= s.worst_late_ms < 200                  # the 20 ms hiccup, as late as it was
    assert steps["n"] == s.ticks                        # one plant step per period…
    # …keeping to the wall clock, but for its last tick's lateness (the catch-up still due):
    # at most the worst lateness (a loaded machine held the thread 63 ms just before one
    # stop); with no catch-up at all the plant would be behind by every skipped deadline (60)
    assert s.ticks >= elapsed_ticks - s.worst_late_ms / 1.0 - 2
    frames = drain(hosts)
    stamps = np.array([m.timestamp for b, m in frames if b == 0 and m.arbitration_id == 0x201])
    assert len(stamps) == s.ticks                       # every period's frame of the motor
    tension_frames = sum(m.arbitration_id == 0x301 for _, m in frames)
    assert tension_frames == pytest.approx(s.ticks, abs=2)   # tension_every_ticks = 1
    assert np.isfinite(slow.state.end_point).all()


def test_a_hold_beyond_the_catch_up_leaves_no_gap_the_plant_did_not_live(rig):
    """The thread held 150 ms (more than MAX_CATCH_UP periods) while cable 1 spins: the
    plant makes up 100 periods, not the rest, and its frames' clock falls behind by the rest,
    so the host's frames stay a period apart and unwrap to the plant's own rotor count (a
    gap would be unwrapped as 50 ms more at the reported speed: about 4 turns at 5000 rpm)."""
    from cdmtool.drives.emulator import MAX_CATCH_UP
    from cdmtool.drives.unwrap import COUNTS_PER_TURN, RotorUnwrapper

    arm, hosts = rig()
    command(hosts[0], 0x200, [3000, 0, 0, 0])   # kept: on command loss, keep
    step = arm.plant.step
    steps = {"n": 0}
    gear, counts_per_turn = arm.plant.hardware[3], arm.plant.hardware[4]
    rotor_counts = []                 # the plant's own, after each step (its frame's)

    def held_step(counts):
        steps["n"] += 1
        if steps["n"] == 60:          # once spinning
            time.sleep(0.15)
        state = step(counts)
        theta = arm.plant.dynamics.drive_state[0][0]
        rotor_counts.append(math.floor(gear * theta / (2 * math.pi) * counts_per_turn))
        return state

    arm.plant.step = held_step
    stop = threading.Event()
    thread = threading.Thread(target=arm.run, args=(stop,))
    thread.start()
    try:
        end = time.monotonic() + 30
        while steps["n"] < 300 and time.monotonic() < end:
            time.sleep(0.005)
    finally:
        stop.set()
        thread.join(5)
    s = arm.stats
    assert s.unlived_periods >= 150 - 1 - MAX_CATCH_UP   # the sleep lasted at least 150 ms
    frames = [m for b, m in drain(hosts) if b == 0 and m.arbitration_id == 0x201]
    assert len(frames) == s.ticks == steps["n"]
    stamps = np.array([m.timestamp for m in frames])
    np.testing.assert_allclose(np.diff(stamps), 1e-3, atol=1e-6)
    feedback = [decode_feedback(m.arbitration_id, m.data) for m in frames]
    assert max(abs(f.rpm) for f in feedback) > 3000
    u = RotorUnwrapper(1)
    u.reset(np.array([feedback[0].angle]), stamps[0], np.array([feedback[0].rpm]))
    for f, t in zip(feedback[1:], stamps[1:]):
        u.update(0, f.angle, f.rpm, float(t))
    assert u.lost_frames[0] == 0 and u.crowded_frames[0] == 0
    # the unwrapped count moved as the plant's rotor did, to the count
    assert abs((u.counts[0] - feedback[0].angle) - (rotor_counts[-1] - rotor_counts[0])) <= 1
    assert abs(rotor_counts[-1] - rotor_counts[0]) > 20 * COUNTS_PER_TURN


def test_a_late_tick_sends_the_frames_of_the_periods_it_missed_stamped_when_due(rig):
    arm, hosts = rig()
    sent = []
    send = arm._send

    def record(bus, msg):
        sent.append((arm.buses.index(bus), msg.arbitration_id, msg.timestamp))
        send(bus, msg)

    arm._send = record
    arm.tick(catch_up=3, period=1e-3, due=100.0)
    assert arm.stats.ticks == 4
    for bus, frame_id in ((0, 0x201), (2, 0x204), (0, 0x301), (2, 0x303)):
        assert [t for b, i, t in sent if (b, i) == (bus, frame_id)] == \
            pytest.approx([99.997, 99.998, 99.999, 100.0], abs=1e-9)
    frames = drain(hosts)
    assert sum(is_feedback(m.arbitration_id) for _, m in frames) == 4 * 12
    assert [m.timestamp for b, m in frames if (b, m.arbitration_id) == (0, 0x201)] == \
        pytest.approx([99.997, 99.998, 99.999, 100.0], abs=1e-9)   # as the host sees them
    rpm = [decode_feedback(m.arbitration_id, m.data).rpm for b, m in frames
           if b == 0 and m.arbitration_id == 0x201]
    assert len(rpm) == 4   # each period's own measurement


def test_the_in_process_arm_reaches_the_host_with_its_frames_stamped_when_due():
    """`emulated_arm`'s host end receives every feedback frame with the stamp it was sent
    with, on its thread's period grid (a whole number of periods apart, however late the
    thread ran and its catch-up frames went): a virtual bus restamping on send would give
    the unwrapper a gap and then frames no time apart (test_unwrap's burst)."""
    from cdmtool.drives.busmap import BusMap
    from cdmtool.runtime.emulated import emulated_arm

    config = Config()
    stamps = []
    with emulated_arm(config, BusMap(config.bus)) as arm:
        host = arm.buses[0]
        while len(stamps) < 300 and arm.thread.is_alive():
            msg = host.recv(5.0)
            assert msg is not None, "the emulated arm sent nothing for 5 s"
            if msg.arbitration_id == 0x201:
                stamps.append(msg.timestamp)
    assert len(stamps) == 300
    periods = np.diff(stamps) / 1e-3
    assert (np.abs(periods - np.rint(periods)) < 1e-3).all(), periods
    assert (np.rint(periods) >= 1).all()


def test_the_emulator_draws_no_sensor_noise_of_its_own(rig):
    """Made on a plant, it leaves the noise sequence alone: the same seed gives the same
    tensions as the plant alone."""
    arm, _ = rig()
    config = Config()
    alone = SimulatedArm(config.arm, config.sim, seed=1)
    arm.tick()
    alone.step(np.zeros(12))
    assert arm.plant.readings.tension.tolist() == alone.measure().tension.tolist()
