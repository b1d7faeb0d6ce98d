"""`cdmtool stream` against the emulated arm (in-process, python-can virtual buses): a run, the
pre-flight, and every safety stop ending with zero current to every motor, a stop event with
the reason, and a log that reads back."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import sys
import time
import warnings

import can
import numpy as np
import pytest

from served import EMULATOR_HELD_MS

from cdmtool import interrupts
from cdmtool.drives.busmap import BusMap
from cdmtool.drives.link import ArmLink
from cdmtool.errors import BusError, SafetyStop
from cdmtool.config import Config
from cdmtool.planning.convolution import convolution_profile
from cdmtool.runlog.reader import read_run_log
from cdmtool.runtime.emulated import emulated_arm
from cdmtool.runtime.stream import ZERO_REPEATS, stream_run
from cdmtool.config.stream import StreamSettings

#: short runs; on a shared 2-core machine the emulator's thread (and now and then the whole
#: process: 120 ms seen) can starve, so the tests that are not about lost feedback allow 0.2 s
QUICK = StreamSettings(tare_s=0.1, settle_s=0.1, preflight_timeout_s=2.0,
                       feedback_timeout_s=0.2, watchdog_s=0.2)
CONFIG = dataclasses.replace(Config(), stream=QUICK)
BUSMAP = BusMap(CONFIG.bus)


def _move(*d: float):
    return convolution_profile(np.array(d), CONFIG.planner.limits, 1000.0, "phase", None)


MOVE = _move(0.6, -0.3, -0.3, 0.6, -0.3, -0.3)


def _stream(tmp_path, profile=MOVE, config=CONFIG, arm_kwargs=None, setup=None,
            name="run.mcap", **kwargs):
    """Stream ``profile`` on a fresh emulated arm; returns (result or the exception, the arm,
    the log's path)."""
    log = tmp_path / name
    with emulated_arm(config, BUSMAP, **(arm_kwargs or {})) as arm:
        link = ArmLink(arm.buses, BUSMAP)
        if setup is not None:
            setup(arm, link)
        try:
            outcome = stream_run(profile, config, link, log_path=log, realtime=False,
                                 settings=config.stream, **kwargs)
        except (SafetyStop, BusError, KeyboardInterrupt, RuntimeError) as e:
            outcome = e
        wait_emulator_ticks(arm, 2)   # its next ticks take in the last frames
        return outcome, arm, log


def wait_emulator_ticks(arm, n: int, timeout: float = 30.0) -> None:
    """Wait until the emulated arm has ended ``n`` more ticks, one after another (an event,
    not a sleep's length: a busy machine can hold its thread for tens of ms): with n ≥ 2 at
    least one of them began after the call, and read what was sent before it. (Its tick
    count is not enough: a late tick catching up adds its skipped periods to it at once, and
    may have begun before the call.)"""
    stats = arm.emulator.stats
    end = time.monotonic() + timeout
    for _ in range(n):
        until = stats.ticks + 1
        while stats.ticks < until and time.monotonic() < end:
            time.sleep(1e-4)
        assert stats.ticks >= until, "the emulated arm stopped ticking"


def _assert_stopped_safely(arm, log, reason: str):
    """Zero current reached every motor, the stop event says why, the log reads back."""
    assert not arm.emulator.command.any(), arm.emulator.command
    assert not arm.plant.applied_current.any()
    run = read_run_log(log)
    assert run.complete
    stop = run.events.iloc[-1]
    assert stop["kind"] == "stop"
    assert reason in stop["reason"], stop["reason"]
    return run


#: a run the machine held up so that the emulated arm's frames came late enough to stop it
#: (feedback lost, the watchdog, or a cable gone slack while the loop could not act: seen at
#: 1.96 N under make test on two busy cores) is run again, at most ATTEMPTS runs, on measured
#: evidence: its emulated arm's worst tick ended more than served.EMULATOR_HELD_MS late
ATTEMPTS = 3
HELD_STOPS = ("fault: feedback lost", "watchdog:", "slack: tension")


def _run_not_held(tmp_path, held_move=None, **kwargs):
    """:func:`_stream`, again (logged) while a stop of HELD_STOPS came with the evidence (its
    emulated arm's worst tick late, or ``held_move`` of the run until it stopped: a slack
    cable after half the move's ticks skipped, seen under make test on two busy cores), or
    ``held_move(result)`` of a finished run says (a str) how the machine held its move; the
    last attempt's outcome and evidence ("" if none)."""
    for attempt in range(1, ATTEMPTS + 1):
        outcome, arm, log = _stream(tmp_path, name=f"run-{attempt}.mcap", **kwargs)
        late_ms = arm.emulator.stats.worst_late_ms
        evidence = ""
        if isinstance(outcome, SafetyStop) and any(stop in str(outcome) for stop in HELD_STOPS):
            if late_ms > EMULATOR_HELD_MS:
                evidence = f"{outcome} (the emulated arm's worst tick {late_ms:.1f} ms late)"
            elif held_move is not None and getattr(outcome, "result", None) is not None \
                    and (moved := held_move(outcome.result)):
                evidence = f"{outcome} ({moved} until then)"
        elif held_move is not None and not isinstance(outcome, Exception):
            evidence = held_move(outcome)
        if not evidence or attempt == ATTEMPTS:
            return outcome, arm, log, evidence
        warnings.warn(f"stream run {attempt} of at most {ATTEMPTS} run again: {evidence}",
                      stacklevel=2)
    raise AssertionError("unreachable")


def _move_skipped(result) -> set[int]:
    """The move's samples the run never played (their ticks were skipped), up to the last it
    played (a run stopped mid-move did not skip the rest)."""
    end = min(100 + MOVE.n_samples, int(result.sample[-1]) + 1) if result.ticks else 100
    return set(range(100, end)) - set(result.sample.tolist())


#: the share of the move's ticks skipped beyond which the machine held the move: in-process
#: beside the emulated arm's thread the loop skipped 13-26 % of the move's 464 deadlines on an
#: idle machine, 46-59 % with two busy loops beside it (measured)
HELD_MOVE_SHARE = 0.35


def _held_share(what: str, skipped: int, ticks: int) -> str:
    """The machine's hold of ``what`` ("" if none): over HELD_MOVE_SHARE of its ticks
    skipped."""
    return (f"{skipped} of the {what}'s {ticks} ticks skipped"
            if ticks and skipped > HELD_MOVE_SHARE * ticks else "")


def _stale_move_ticks(result) -> int:
    """The most ticks in a row of the move whose loop read no new feedback: every cable's x
    as the tick before while one moves at 0.1 mm/s or more (29 encoder counts a period, so
    that any fresh frame changes its x)."""
    moving = (result.sample >= result.move_start) & (result.sample <= result.move_end) & \
        (np.abs(result.v_desired).max(axis=1) >= 0.1)
    same = moving[1:] & moving[:-1] & (result.x[1:] == result.x[:-1]).all(axis=1)
    longest = run = 0
    for s in same:
        run = run + 1 if s else 0
        longest = max(longest, run)
    return longest


def _held_move(result) -> str:
    """The machine's hold of the move ("" if none): too many of its ticks skipped, or the
    emulated arm's thread held more than EMULATOR_HELD_MS while the loop ticked on (seen
    under make test on two busy cores: 52 ticks on stale feedback, the cables 0.36 mm short
    at the end, when the velocity loop still wound up on stale readings: −10 A)."""
    played = min(MOVE.n_samples, max(int(result.sample[-1]) + 1 - 100, 0)) \
        if result.ticks else 0
    stale = _stale_move_ticks(result) if result.ticks else 0
    return _held_share("move", len(_move_skipped(result)), played) or (
        f"no new feedback for {stale} ticks in a row of the move (the emulated arm's thread "
        f"held more than {EMULATOR_HELD_MS:g} ms)" if stale > EMULATOR_HELD_MS else "")


def test_a_run_tracks_the_profile_logs_every_tick_and_ends_with_zero_current(tmp_path):
    result, arm, log, held = _run_not_held(tmp_path, held_move=_held_move,
                                           arm_kwargs={"load_g": 100.0})
    if isinstance(result, SafetyStop) and held:   # measured: every attempt held, the last
        _assert_stopped_safely(arm, log, "fault:")  # stopped on it; still a safe stop
        pytest.skip(f"every attempt was held up by the machine; the last stopped: {held}")
    assert not isinstance(result, Exception), result
    assert result.stop_reason == "done"
    # hold, move, hold, on the clock: a tick the loaded machine skipped skips its sample
    total = 100 + MOVE.n_samples + 100
    assert result.ticks == total - len(set(range(total)) - set(result.sample.tolist()))
    # where it went, within 0.05 mm and, for each tick skipped in the move (the drives kept
    # the current before it a period longer; the velocity loop does not close on position
    # with impedance off), up to the fastest cable's travel in a period, |v|max·T: measured
    # 0.03-0.08 mm off with 59-119 skipped (bound 0.20-0.36). A move the machine held (over
    # HELD_MOVE_SHARE skipped) is another run: a held current accelerates the rotor past
    # |v|max (0.67 mm off with 215 skipped, on a loaded CI run), so its end is not judged
    skipped = _move_skipped(result)
    bound = 0.05 + len(skipped) * float(np.abs(MOVE.velocity).max()) * 1e-3
    if held:
        warnings.warn(f"the end point is not judged: every attempt was held ({held})",
                      stacklevel=1)
    else:
        np.testing.assert_allclose(result.x[-1, :6], MOVE.position[-1], atol=bound)   # mm
    run = _assert_stopped_safely(arm, log, "done")
    assert len(run.ticks) == result.ticks
    assert run.metadata["simulated"] == "false" and run.metadata["desired_tension"] == "tare"
    kinds = list(run.events["kind"])
    assert kinds[0] in ("start", "warning") and "tare" in kinds
    summary = result.summary()
    assert summary["ticks"] == result.ticks and summary["max_tension_n"] > 10
    # the emulated arm's frames keep the stamps they were sent with, however late its
    # thread ran: none crowded, and no note of it
    assert summary["crowded_frames"] == 0
    assert not any("quarter period" in n for n in result.notes)
    # deadline misses: a wake-up over 0.5 ms late, and of them those after a wait begun on
    # time (the OS held the loop), apart from the skipped ticks
    late_us = np.zeros(result.ticks)
    late_us[[3, 5, 8]] = [600.0, 2000.0, 700.0]
    on_time = np.ones(result.ticks, dtype=bool)
    on_time[5] = False
    summary = dataclasses.replace(result, late_us=late_us, waited_on_time=on_time,
                                  skipped_ticks=1).summary()
    assert (summary["deadline_misses"], summary["held_misses"]) == (4, 2)
    # the share is of the deadlines: the ticks that ran and the one skipped
    assert summary["deadlines"] == result.ticks + 1
    assert summary["deadline_miss_rate"] == pytest.approx(4 / (result.ticks + 1))
    # never above 100 %: a loop that skipped most of its deadlines
    summary = dataclasses.replace(result, skipped_ticks=4 * result.ticks).summary()
    assert 0.79 < summary["deadline_miss_rate"] <= 1.0


def test_feedback_held_up_within_the_timeout_does_not_wind_the_current_up(tmp_path):
    """40 ticks of the move whose poll reads nothing (the frames held up, within the 0.2 s
    feedback timeout here; 10 ms on the motors): the stream tells every velocity loop that
    its motor was not measured (the link's ``fresh``), so each holds its feedback part and
    the current moves only with the feed-forward of the command (under 1.5 A in 40 ms);
    acting on the same stale X and v tick after tick ramped every moving cable to the 10 A
    limit. (What the held loop then does to the positions is judged on the plant stepped
    tick by tick in test_closed_loop, whatever the machine's load.)"""
    hold_next = {"poll": False}
    held_up = range(250, 290)

    def setup(arm, link):
        read = link.poll

        def poll():
            if hold_next["poll"]:   # the frames wait on the bus, stamped when sent
                link.fresh[:] = 0
                return 0
            return read()
        link.poll = poll

    def hook(k):   # called after the tick's poll: it holds up the next tick's
        hold_next["poll"] = k + 1 in held_up

    def held_ticks(result) -> np.ndarray:
        """The ticks whose poll was held up: of a sample in ``held_up`` after its previous one
        (a tick after a skipped one is not known to be)."""
        return np.flatnonzero(np.isin(result.sample, held_up)
                              & np.isin(result.sample - 1, result.sample))

    def few_held(result) -> str:   # measured on two busy cores: 17 of the 40 ran so
        n = len(held_ticks(result))
        return (f"only {n} of the {len(held_up)} held-up ticks ran after their previous one "
                "(the machine held the loop)" if n < 10 else "")

    result, arm, log, held_by_machine = _run_not_held(tmp_path, setup=setup, tick_hook=hook,
                                                      held_move=few_held)
    assert not isinstance(result, Exception), result
    assert result.stop_reason == "done"
    if held_by_machine:
        pytest.skip(f"every attempt was held up by the machine: {held_by_machine}")
    # every motor of the held-up ticks was not measured, and the result says so
    held = held_ticks(result)
    assert result.summary()["stale_feedback"] >= len(held) * 12
    current = read_run_log(log).ticks.filter(like="_current_a").to_numpy()
    last_measured = current[held[0] - 1]
    assert np.abs(current[held] - last_measured).max() < 1.5


def test_a_run_the_os_denies_real_time_scheduling_goes_on_with_a_warning(tmp_path, monkeypatch):
    """No SCHED_FIFO, nice or core of its own (a user without the rights, a container): the
    run is the same, with the reason in its log as a warning (the notes' loop once shadowed
    the stop signal's note, and the first tare tick raised AttributeError)."""
    import contextlib

    import cdmtool.runtime.stream as stream_module

    @contextlib.contextmanager
    def denied(realtime, pacing="auto"):
        yield ["SCHED_FIFO not permitted (test)"]

    monkeypatch.setattr(stream_module, "realtime_scheduling", denied)
    result, arm, log, held = _run_not_held(tmp_path)   # a held loop's watchdog: run again
    if isinstance(result, SafetyStop) and held:
        pytest.skip(f"every attempt was held up by the machine; the last stopped: {held}")
    assert not isinstance(result, BaseException), result
    assert result.stop_reason == "done"
    run = _assert_stopped_safely(arm, log, "done")
    assert "SCHED_FIFO not permitted (test)" in set(run.events["reason"])

def test_the_ticks_go_just_after_the_feedback_arrives(tmp_path, monkeypatch):
    """Feedback that arrives 0.30–0.50 ms into each period: the first deadline (and so every
    one) is put 0.55 ms into it, after the window, and the start event says so; with
    ``stream.phase_probe_s = 0`` nothing is watched and nothing moved."""
    from cdmtool.runtime.realtime import Pacer

    arrivals = [k * 1e-3 + 0.3e-3 + 0.2e-3 * (k % 7) / 7 for k in range(200)]
    watched, starts = [], []
    monkeypatch.setattr(ArmLink, "feedback_arrivals",
                        lambda self, seconds: watched.append(seconds) or
                        (arrivals if seconds else []))
    original = Pacer.start
    monkeypatch.setattr(Pacer, "start", lambda self, at=None: starts.append(at) or
                        original(self, at))
    result, _, log = _stream(tmp_path)
    assert result.stop_reason == "done" and watched == [QUICK.phase_probe_s]
    assert (starts[-1] % 1e-3) == pytest.approx(0.55e-3, abs=1e-9)
    assert any("ticks 0.55 ms into the period, just after the feedback arrives" in r
               for r in read_run_log(log).events["reason"])
    unwatched = dataclasses.replace(CONFIG, stream=dataclasses.replace(QUICK, phase_probe_s=0))
    result, _, log = _stream(tmp_path, config=unwatched, name="unwatched.mcap")
    assert result.stop_reason == "done" and watched[-1] == 0
    assert any("phase_probe_s = 0" in r for r in read_run_log(log).events["reason"])


def test_the_link_watches_the_feedback_arrive_on_its_own_clock():
    with emulated_arm(CONFIG, BUSMAP) as arm:
        link = ArmLink(arm.buses, BUSMAP)
        start = link.clock()
        found = link.feedback_arrivals(0.05)
        end = link.clock()
    assert found and found == sorted(found) and start <= found[0] <= found[-1] <= end
    # it polls again and again: at least 10 polls found frames in the 50 ms, unless the
    # machine held this process more than 20 ms of them (seen under make test on two busy
    # cores: 8 found), measured as the longest gap without a find
    held = float(np.diff([start, *found, end]).max()) > 0.020
    assert len(found) >= (1 if held else 10), (len(found), held)


def test_ctrl_c_during_the_pre_flight_sends_zero_current_to_every_bus(tmp_path):
    """Ctrl-C while the pre-flight watches the feedback arrive: nothing but zero current was
    ever sent, and a zero command reaches every motor before the interrupt goes on."""
    def setup(arm, link):
        def interrupted(seconds):
            raise KeyboardInterrupt
        link.feedback_arrivals = interrupted

    outcome, arm, log = _stream(tmp_path, setup=setup)
    assert isinstance(outcome, KeyboardInterrupt) and not log.exists()
    # the safe stop's zero frames to each bus, and nothing else
    assert arm.emulator.stats.commands_received == 3 * ZERO_REPEATS
    assert not arm.emulator.command.any()


@pytest.mark.parametrize("exception", [KeyboardInterrupt, RuntimeError])
def test_a_stop_before_the_pre_flight_sends_zero_current_to_every_bus(tmp_path, monkeypatch,
                                                                      exception):
    """Ctrl-C or an error while F_d is found (an unloaded run's log read, the static map
    solved), before the pre-flight: zero current goes to every bus all the same (the CLI
    says it was sent)."""
    import cdmtool.runtime.stream as streaming

    def stopped(*args, **kwargs):
        raise exception("while F_d's log was read")
    monkeypatch.setattr(streaming, "resolve_desired_tension", stopped)
    outcome, arm, log = _stream(tmp_path)
    assert isinstance(outcome, exception) and not log.exists()
    assert arm.emulator.stats.commands_received == 3 * ZERO_REPEATS   # the zero frames
    assert not arm.emulator.command.any()


def test_a_dry_run_sends_only_zero_current(tmp_path):
    sent = []

    def spy(arm, link):
        original = arm.emulator.tick

        def tick(*args, **kwargs):
            original(*args, **kwargs)
            sent.append(arm.emulator.command.copy())
        arm.emulator.tick = tick

    result, _, log = _stream(tmp_path, setup=spy, dry_run=True)
    assert result.stop_reason == "done"
    assert not np.any(sent)                                      # nothing but zero went out
    assert np.abs(result.current).max() > 0.05                  # the controller still computed
    assert read_run_log(log).metadata["dry_run"] == "true"


def _drop_feedback(esc_id: int, bus: int, after_s: float):
    """The emulator stops sending one motor's feedback ``after_s`` into the run."""
    def setup(arm, link):
        target = arm.emulator.buses[bus]
        original = target.send
        start = time.monotonic()

        def send(msg, timeout=None):
            if msg.arbitration_id == 0x200 + esc_id and time.monotonic() - start > after_s:
                return None
            return original(msg, timeout)
        target.send = send
        wait_emulator_ticks(arm, 2)        # frames the emulator sent before: not the test's
        for host_bus in link.buses:
            while host_bus.recv(0) is not None:
                pass
    return setup


def test_feedback_lost_for_more_than_10_ms_is_a_fault_by_default():
    """The rule itself, on a link whose cable 06 last reported 9 ms and then 11 ms ago."""
    from cdmtool.control.controller import ImpedanceController
    from cdmtool.runtime.faults import RunLimits
    from cdmtool.runtime.loop import ClosedLoop
    from cdmtool.runtime.stream import _limit_fault

    config = Config()
    assert config.stream.feedback_timeout_s == 0.010
    link = ArmLink([can.Bus(interface="virtual", channel=f"rule-{i}") for i in range(3)],
                   BUSMAP)
    try:
        loop = ClosedLoop(ImpedanceController(config.control, config.arm), config.arm, 1)
        link.tension[:] = 20.0
        link.received_at[:] = link.tension_received_at[:] = 100.0
        assert _limit_fault(link, loop, RunLimits.of(config), 100.001) == ""
        link.received_at[5] = 100.0 - 0.009
        assert _limit_fault(link, loop, RunLimits.of(config), 100.0) == ""
        link.received_at[5] = 100.0 - 0.011
        fault = _limit_fault(link, loop, RunLimits.of(config), 100.0)
        assert fault.startswith("feedback lost from cable 06 (bus 1 can1, ESC 2, feedback "
                                "0x202) for 11.0 ms")
    finally:
        for bus in link.buses:
            bus.shutdown()


def test_feedback_lost_from_one_motor_stops_the_run(tmp_path):
    """Against the emulated arm (a 0.1 s limit here: in one process with the emulator's
    thread, a 10 ms gap of some frame also happens by chance on a shared machine)."""
    strict = dataclasses.replace(CONFIG, stream=dataclasses.replace(QUICK,
                                                                    feedback_timeout_s=0.1))
    for attempt in range(1, ATTEMPTS + 1):
        stop, arm, log = _stream(tmp_path, config=strict, name=f"run-{attempt}.mcap",
                                 setup=_drop_feedback(2, 1, after_s=0.6))
        # the machine held the emulated arm's thread past the limit (seen under make test on
        # two busy cores: every motor's feedback lost 100.5 ms, cable 01 named first): its
        # worst tick ended within two periods of the limit or later, measured
        late_ms = arm.emulator.stats.worst_late_ms
        held = isinstance(stop, SafetyStop) and "feedback lost from cable 06" not in str(stop) \
            and "feedback lost from" in str(stop) and late_ms >= 100.0 - 2.0
        if not held:
            break
        if attempt == ATTEMPTS:
            _assert_stopped_safely(arm, log, "feedback lost")   # still a safe stop
            pytest.skip(f"every attempt was held: the emulated arm's worst tick {late_ms:.1f} "
                        f"ms late ({stop})")
        warnings.warn(f"feedback-lost run {attempt} of at most {ATTEMPTS} run again: the "
                      f"emulated arm's worst tick {late_ms:.1f} ms late ({stop})", stacklevel=1)
    assert isinstance(stop, SafetyStop)
    assert "feedback lost from cable 06 (bus 1 can1, ESC 2" in str(stop)
    # the cause and the setting to change
    assert "the ESC stopped answering or its frames were lost on the bus" in str(stop)
    assert "raise stream.feedback_timeout_s: 0.2 s with --sim" in str(stop)
    run = _assert_stopped_safely(arm, log, "feedback lost")
    assert (run.events["kind"] == "fault").any()


def test_a_motor_that_never_answers_is_refused_by_the_pre_flight(tmp_path):
    stop, arm, log = _stream(tmp_path, setup=_drop_feedback(3, 2, after_s=-1.0))
    assert isinstance(stop, BusError)
    assert "pre-flight: no answer from cable 11 (bus 2 can2, ESC 3, feedback 0x203)" in str(stop)
    assert not log.exists()            # nothing started: no log, no current
    assert not arm.emulator.command.any()


@pytest.mark.parametrize("what,inject,reason", [
    ("tension above the maximum", lambda link: link.tension.__setitem__(4, 600.0),
     "cable 05 tension 600.0 N above arm.max_tension"),
    ("a slack cable", lambda link: link.tension.__setitem__(7, 0.5),
     "cable 08 slack: tension 0.50 N below stream.slack_tension"),
    ("a reported current beyond the C610's", lambda link: link.current.__setitem__(2, 12000),
     "reports +12.00 A, beyond stream.max_reported_current"),
])
def test_a_reading_out_of_its_limits_stops_the_run(tmp_path, what, inject, reason):
    log = tmp_path / "run.mcap"
    with emulated_arm(CONFIG, BUSMAP) as arm:
        link = ArmLink(arm.buses, BUSMAP)

        fired = []

        def hook(k):   # k: the sample the tick plays (on the clock, a skipped one is not seen)
            if k >= 300 and not fired:
                fired.append(k)
                inject(link)

        with pytest.raises(SafetyStop, match="the run stopped: fault") as caught:
            stream_run(MOVE, CONFIG, link, log_path=log, realtime=False, settings=QUICK,
                       tick_hook=hook)
        wait_emulator_ticks(arm, 2)
    stop = caught.value
    assert reason in str(stop), what
    _assert_stopped_safely(arm, log, reason)
    assert stop.result.sample[-1] == fired[0]    # stopped at the tick that saw it


def test_a_slider_beyond_its_travel_and_a_slider_too_fast_stop_the_run(tmp_path):
    small = dataclasses.replace(CONFIG, arm=dataclasses.replace(CONFIG.arm, slider_travel=0.3))
    stop, arm, log = _stream(tmp_path, config=small)
    assert isinstance(stop, SafetyStop) and "beyond arm.slider_travel ±0.3 mm" in str(stop)
    _assert_stopped_safely(arm, log, "slider")
    slow = dataclasses.replace(CONFIG, stream=dataclasses.replace(QUICK, max_speed_factor=0.1))
    stop, arm, log = _stream(tmp_path, config=slow, name="fast.mcap")
    assert isinstance(stop, SafetyStop) and "mm/s, beyond 0.83 mm/s" in str(stop)
    _assert_stopped_safely(arm, log, "mm/s")


def test_a_send_error_stops_the_run_and_zero_still_reaches_every_bus(tmp_path):
    def setup(arm, link):
        bus = link.buses[1]
        original = bus.send
        count = {"n": 0}

        def send(msg, timeout=None):
            count["n"] += 1
            if count["n"] == 300:               # one frame refused mid-run (bus error)
                raise can.CanOperationError("Transmit buffer full")
            return original(msg, timeout)
        bus.send = send

    stop, arm, log = _stream(tmp_path, setup=setup)
    assert isinstance(stop, SafetyStop) and "bus error" in str(stop)
    assert "Transmit buffer full" in str(stop)
    _assert_stopped_safely(arm, log, "bus error")


def _refusing(bus_index: int, first: int, refusals: float):
    """A setup: bus ``bus_index`` refuses its sends from the ``first``-th on, ``refusals`` of
    them (counted, not timed: the safe stop's tries are a tick apart)."""
    def setup(arm, link):
        bus = link.buses[bus_index]
        original = bus.send
        count = {"n": 0}

        def send(msg, timeout=None):
            count["n"] += 1
            if first <= count["n"] < first + refusals:
                raise can.CanOperationError("bench: bus error")
            return original(msg, timeout)
        bus.send = send
    return setup


def test_a_bus_that_refuses_the_zero_for_a_while_gets_it_when_it_recovers(tmp_path):
    """The arm's default: a motor keeps its current when commands stop. Bus 1 refuses 40
    sends from mid-run, the run's stop included: the safe stop goes on sending the zero a
    tick apart until that bus takes it, and says so."""
    stop, arm, log = _stream(tmp_path, setup=_refusing(1, 300, 40))
    assert arm.emulator.on_command_loss == "keep"
    assert isinstance(stop, SafetyStop) and "bus error" in str(stop)
    run = _assert_stopped_safely(arm, log, "bus error")   # the kept currents: zeroed
    assert "then went out on every bus" in stop.result.notes[-1]
    warnings = run.events[run.events["kind"] == "warning"]["reason"].tolist()
    assert any("the safe stop's zero was refused" in w for w in warnings)


def test_a_bus_that_never_takes_the_zero_is_reported_as_such(tmp_path):
    stop, arm, log = _stream(tmp_path, setup=_refusing(2, 300, math.inf))
    assert isinstance(stop, BusError)
    assert "the zero was refused for 0.5 s" in str(stop)
    assert "C610s' own command timeout" in str(stop)
    assert not arm.emulator.command[:8].any()   # the other buses took it
    run = read_run_log(log)
    assert run.complete and run.events.iloc[-1]["kind"] == "stop"


@pytest.mark.parametrize("exception", [KeyboardInterrupt, RuntimeError])
def test_ctrl_c_and_an_exception_in_the_loop_end_with_zero_current(tmp_path, exception):
    def hook(k):
        if k >= 250:             # (on the clock, a sample whose tick was skipped is not seen)
            raise exception("boom")

    # a stop on the watchdog first, with the emulated arm held too, is the machine's (seen
    # under make test on two busy cores: the loop held 211.6 ms): run again, on that evidence
    outcome, arm, log, evidence = _run_not_held(tmp_path, tick_hook=hook)
    if evidence:
        _assert_stopped_safely(arm, log, "")   # still a safe stop
        pytest.skip(f"every attempt was held up by the machine ({evidence})")
    assert isinstance(outcome, exception)
    _assert_stopped_safely(arm, log, f"error: {exception.__name__}: boom")


def _signal_at(*ticks: int, signum: int = signal.SIGINT):
    """A tick hook that sends ``signum`` to this process at the first tick at or after each of
    ``ticks`` (on the clock, a sample whose tick was skipped is not seen); the ticks it
    fired at."""
    fired: list[int] = []

    def hook(k):
        if len(fired) < len(ticks) and k >= ticks[len(fired)]:
            fired.append(k)
            os.kill(os.getpid(), signum)
    return hook, fired


def _signalled_run(tmp_path, what: str, ticks: tuple[int, ...], signum, held_by):
    """A run signalled at ``ticks`` (:func:`_signal_at`), again (logged) while
    ``held_by(fired)`` says (a str) how the machine held it, skipped with that evidence after
    ATTEMPTS; (outcome, arm, log, fired)."""
    for attempt in range(1, ATTEMPTS + 1):
        hook, fired = _signal_at(*ticks, signum=signum)
        with interrupts.noting():
            outcome, arm, log = _stream(tmp_path, tick_hook=hook, name=f"run-{attempt}.mcap")
        held = held_by(fired)
        if not held:
            return outcome, arm, log, fired
        warnings.warn(f"{what} run {attempt} of at most {ATTEMPTS} run again: {held}",
                      stacklevel=2)
    pytest.skip(f"every attempt was held up by the machine ({held})")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_at_rest_is_acted_on_at_the_next_tick(tmp_path, signum):
    """The handler only notes the signal (it lands wherever the main thread is: in compiled
    code too); the next tick acts on it. In the hold before the move (the cables at rest,
    nothing to decelerate): zero current at once, the stop event names the signal, and the
    run so far comes with the exception (the CLI prints its summary)."""
    # a machine that held the loop past the hold's ticks puts the signal in the move (a soft
    # stop, seen under make test on two busy cores: the first tick after 50 was 134)
    outcome, arm, log, fired = _signalled_run(
        tmp_path, "stop-at-rest", (50,), signum,
        lambda fired: f"the first tick from sample 50 on was {fired[0]}, in the move"
        if fired and fired[0] >= 100 else "")
    name = signal.Signals(signum).name
    assert isinstance(outcome, interrupts.Interrupted) and outcome.signal_name == name
    run = _assert_stopped_safely(arm, log, f"interrupted by {name}")
    assert outcome.result.stop_reason == f"interrupted by {name}"
    # the tick it came in finished, and was the last
    assert outcome.result.ticks == len(run.ticks) and outcome.result.sample[-1] == fired[0]
    assert "stopping" not in set(run.events["kind"])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_during_the_move_decelerates_every_cable_then_zero_current(tmp_path,
                                                                                 signum):
    """The soft stop: from the next tick, every cable's desired velocity comes to rest within
    the planner's deceleration and jerk (the planner's online stop, Eq. 10), the loop and
    all its checks running; the motors follow it down, then zero current."""
    name = signal.Signals(signum).name
    for attempt in range(1, ATTEMPTS + 1):
        hook, fired = _signal_at(250, signum=signum)   # the move: ticks 100–563
        with interrupts.noting():
            outcome, arm, log = _stream(tmp_path, tick_hook=hook, name=f"run-{attempt}.mcap")
        assert isinstance(outcome, interrupts.Interrupted) and outcome.signal_name == name
        run = _assert_stopped_safely(arm, log, f"interrupted by {name}")
        # the run says how many of the stop's last ticks it did not play (held past them)
        assert outcome.result.unplayed_end_ticks == max(_stop_end_skipped(outcome.result,
                                                                          fired[0]), 0)
        # from sample 325 on, the stop takes no cable 0.3 mm (0.49 mm from 250: computed)
        late = f"the first tick from sample 250 on was {fired[0]}: the stop began late" \
            if fired[0] > 310 else ""
        held = _held_stop(outcome.result, fired[0]) or late
        if not held or attempt == ATTEMPTS:
            break
        warnings.warn(f"soft stop run {attempt} of at most {ATTEMPTS} run again: {held}",
                      stacklevel=1)
    r = outcome.result
    assert r.stop_reason == f"interrupted by {name}" and r.ticks == len(run.ticks)
    (stopping,) = run.events[run.events["kind"] == "stopping"].itertuples()
    assert stopping.reason.startswith(f"{name}: every cable decelerates within")
    limits = CONFIG.planner.limits
    a_stop, j_stop = min(limits.a_max, limits.a_dec), min(limits.j_max, limits.j_dec)
    stop = r.sample > fired[0]
    samples, v = r.sample[stop], r.v_desired[stop]
    assert samples[-1] - samples[0] >= 20 or late                   # it took time
    if not held:   # to rest (a loop held past the stop's last ticks ends short of them)
        assert _stop_end_skipped(r, fired[0]) == 0 and not v[-1].any()
    moving = np.abs(r.v_desired[~stop][-1]) > 0.1
    assert moving.sum() == 6 or late                                 # every moving cable
    # within the limits, on consecutive samples (a skipped tick skips its sample)
    whole = np.diff(samples) == 1
    a = np.diff(v, axis=0)[whole] * 1e3
    j = np.diff(r.a_desired[stop], axis=0)[whole] * 1e3
    a_then = np.abs(r.a_desired[~stop][-1])
    assert whole.sum() > 20
    assert np.all(np.abs(a) <= np.maximum(a_stop, a_then) * (1 + 1e-9) + 1e-9)
    assert np.abs(j).max() <= j_stop * (1 + 1e-6)
    # the motors were driven through it: the sliders of the cables it takes furthest (0.5 mm)
    # went on its way (a cut current leaves them where they were: the screws self-lock). At
    # least a quarter of it: in-process, the emulated arm shares this interpreter and the
    # loop skips deadlines (13-26 % of a move's, idle), so they lag (up to 0.3 mm seen)
    went = r.x_desired[-1] - r.x_desired[~stop][-1]
    far = np.abs(went) > 0.3
    assert far.sum() == 2 or late, (fired, np.round(went, 3).tolist())
    if far.any():
        assert np.abs(r.current[stop][:, far]).min(axis=0).max() > 0.0   # never cut on the way
    if held:   # measured: every attempt's stop was held up by the machine (make test, loaded:
        # the sliders moved 0.016 and 0.16 mm of 0.49 in one), its sliders are not judged
        warnings.warn(f"the sliders are not judged: every attempt was held ({held})",
                      stacklevel=1)
        return
    moved = (r.x[-1] - r.x[~stop][-1])[far]
    assert np.all(moved * np.sign(went[far]) > 0.25 * np.abs(went[far]))


def test_a_loop_held_past_the_runs_last_deadlines_says_which_it_did_not_play(tmp_path):
    """A loop held (here: a tick that takes 20 ms) past the run's last deadlines ends at its
    next wake-up, zero current: the samples it did not play are counted (not as skipped
    ticks, which lie between the first and the last tick run), said in the log and the
    notes and the summary."""
    n = MOVE.n_samples + 2 * round(QUICK.settle_s * 1000)
    stall_from = n - 6
    stalled: list[int] = []

    def stall(k):
        if k < stall_from:     # (a run again stalls afresh)
            stalled.clear()
        elif not stalled:
            stalled.append(k)
            time.sleep(0.02)   # at least 20 periods: the run's last 5 deadlines go by

    def held_before_the_stall(result) -> str:
        if stalled and stalled[0] < n - 1:
            return ""
        return (f"the machine held the loop from sample {stall_from} to the run's last "
                f"({result.sample[-1] if result.ticks else 'none'}) before the stall")
    outcome, arm, log, evidence = _run_not_held(tmp_path, held_before_the_stall,
                                                tick_hook=stall)
    if evidence:
        pytest.skip(f"every attempt was held up by the machine ({evidence})")
    assert not isinstance(outcome, BaseException), outcome
    run = _assert_stopped_safely(arm, log, "done")
    unplayed = n - 1 - stalled[0]   # 5, or fewer where the machine skipped to the stall
    assert unplayed >= 1 and outcome.unplayed_end_ticks == unplayed
    assert outcome.sample[-1] == stalled[0]
    warning = run.events[run.events["kind"] == "warning"]
    expected = (f"held past the run's last {unplayed} deadline{'s' if unplayed > 1 else ''} "
                f"(samples {n - unplayed}–{n - 1}, unplayed)")
    assert expected in warning["reason"].iloc[0]
    assert any(expected in note for note in outcome.notes)
    summary = outcome.summary()
    assert summary["unplayed_end_ticks"] == unplayed
    # not in the deadlines between the first and the last tick (analyze counts those)
    assert summary["skipped_ticks"] == int(outcome.sample[-1]) + 1 - outcome.ticks


@pytest.mark.parametrize("unplayed, said", [
    (0, "; every cable brought to rest first, in 0.35 s (the soft stop)"),
    (44, "; every cable decelerated for 0.35 s (the soft stop), its last 44 ticks unplayed: "
         "the loop was held past them"),
])
def test_the_soft_stop_note_says_whether_the_loop_brought_every_cable_to_rest(unplayed, said):
    from types import SimpleNamespace

    from cdmtool.cli.stream import _soft_stop_note

    result = SimpleNamespace(unplayed_end_ticks=unplayed)
    assert _soft_stop_note(result, {"stopping": 1.25, "stop": 1.6}) == said


def test_a_soft_stop_held_past_its_end_says_what_its_last_tick_commanded():
    from cdmtool.runtime.stream import _held_past_end

    text = _held_past_end(44, 611, "SIGINT", np.array([0.0, -0.021, 0.004]))
    assert text == ("the loop was held past the run's last 44 deadlines (samples 567–610, "
                    "unplayed): it ended at its next wake-up; the soft stop's last tick played "
                    "commanded up to 0.021 mm/s, and the zero current stopped the rest")
    assert _held_past_end(1, 10, None, np.zeros(3)).startswith(
        "the loop was held past the run's last 1 deadline (samples 9–9, unplayed)")


def _stop_end_skipped(result, signal_tick: int) -> int:
    """How many of a soft stop's last deadlines no tick ran at: the loop, held past them,
    ended at its next wake-up (its "stopping" event gives the stop's planned ticks, from the
    first tick after the signal's)."""
    samples = result.sample[result.sample > signal_tick]
    (planned,) = [round(float(re.search(r"\(([\d.]+) s\)", reason).group(1)) * 1e3)
                  for _, kind, reason in result.events if kind == "stopping"]
    return int(samples[0]) + planned - 1 - int(samples[-1]) if len(samples) else planned


def _held_stop(result, signal_tick: int) -> str:
    """How the machine held a soft stop up ("" if it did not): over HELD_MOVE_SHARE of its
    ticks skipped, or its last ones (measured: a CI run's loop held past the last 50-odd,
    its last tick 0.02 mm/s short of rest). (Not the emulated arm's worst tick: it is
    140-230 ms late at its start, while this process loads its kernels, in every run.)"""
    samples = result.sample[result.sample > signal_tick]
    span = int(samples[-1] - samples[0]) + 1 if len(samples) else 0
    end_skipped = _stop_end_skipped(result, signal_tick)
    if end_skipped > 0:
        return f"the stop's last {end_skipped} ticks skipped"
    return _held_share("stop", span - len(samples), span)


def test_a_stop_signal_after_the_tares_last_check_is_acted_on_at_the_first_tick(
        tmp_path, monkeypatch):
    """A signal noted after the tare's last look at the note (its last reading) and before the
    loop: the loop's first tick acts on it — at rest, zero current at once, not a run that
    goes on as if none had come."""
    from cdmtool.runtime import session, stream

    ticks = round(QUICK.tare_s * 1000)

    class LateTare(session.Tare):
        def add(self, tension):
            value = super().add(tension)
            if self.count == ticks:
                os.kill(os.getpid(), signal.SIGINT)
            return value

    monkeypatch.setattr(stream, "Tare", LateTare)
    with interrupts.noting():
        outcome, arm, log = _stream(tmp_path)
    assert isinstance(outcome, interrupts.Interrupted), outcome
    _assert_stopped_safely(arm, log, "interrupted by SIGINT")
    assert outcome.result.ticks <= 1


def test_a_second_stop_signal_cuts_the_current_at_once(tmp_path):
    # a loop held past the first signal's soft stop (0.16 s) ends it before a tick from sample
    # 260 on: no second signal to cut it
    outcome, arm, log, fired = _signalled_run(
        tmp_path, "second-signal", (250, 260), signal.SIGINT,
        lambda fired: "" if len(fired) == 2 else
        f"the soft stop from sample {fired[0]} ended before a tick from sample 260 on")
    assert isinstance(outcome, interrupts.Interrupted)
    _assert_stopped_safely(arm, log, "interrupted by SIGINT")
    assert len(fired) == 2 and outcome.result.sample[-1] == fired[1]
    assert np.abs(outcome.result.v_desired[-1]).max() > 0.1   # still moving: the hard stop


def test_ctrl_c_while_the_log_opens_ends_in_the_safe_stop(tmp_path, ctrl_c_as_the_log_opens):
    """A real SIGINT in the middle of opening the log (its writer process just started): the
    run stops safely and the log is closed with its stop event, not left cut."""
    outcome, arm, log = _stream(tmp_path)
    assert isinstance(outcome, KeyboardInterrupt)
    interrupts.NOTE.clear()   # the run acted on it; reading its log is a safe point too
    _assert_stopped_safely(arm, log, ctrl_c_as_the_log_opens)


def test_a_stalled_loop_is_stopped_by_the_watchdog_from_its_own_thread(tmp_path):
    seen = {}
    holder = {}

    def setup(arm, link):
        holder["arm"] = arm

    def hook(k):
        if k >= 300 and "during" not in seen:   # the loop hangs until the motors are zeroed:
            # only the watchdog can zero them
            emulator = holder["arm"].emulator
            end = time.monotonic() + 30
            while emulator.command.any() and time.monotonic() < end:
                time.sleep(1e-3)
            seen["during"] = emulator.command.copy()

    outcome, arm, log = _stream(tmp_path, setup=setup, tick_hook=hook)
    assert isinstance(outcome, SafetyStop) and "watchdog: the loop did not finish a tick" in \
        str(outcome)
    assert "the loop was held that long" in str(outcome)   # the cause, and the setting
    assert f"stream.watchdog_s = {CONFIG.stream.watchdog_s * 1e3:g} ms" in str(outcome)
    assert not seen["during"].any()      # zeroed while the loop was still stalled
    _assert_stopped_safely(arm, log, "watchdog")


def test_the_watchdog_keeps_a_failing_stop_for_the_loop_to_report():
    from cdmtool.runtime.realtime import Watchdog

    def stop(reason):
        raise BusError("bus 0: send of 0x200 failed: bus-off")

    dog = Watchdog(0.01, stop).start()
    end = time.monotonic() + 30
    while dog.error is None and time.monotonic() < end:   # never fed: it fires
        time.sleep(1e-3)
    dog.stop()
    assert dog.fired and dog.reason.startswith("watchdog: the loop did not finish a tick")
    assert isinstance(dog.error, BusError)


def test_error_frames_are_counted_apart_from_unknown_ones():
    link = ArmLink([can.Bus(interface="virtual", channel=f"err-{i}") for i in range(3)],
                   BUSMAP)
    try:
        link._receive(0, 1.0, 0x20000080, True, True, bytes(8))
        link._receive(0, 1.0, 0x7FF, False, False, bytes(8))
        assert (link.error_frames, link.unknown_frames) == (1, 1)
    finally:
        for bus in link.buses:
            bus.shutdown()


def _peer_buses(tag: str):
    """The link's three virtual buses and, on the same channels, the arm's side."""
    host = [can.Bus(interface="virtual", channel=f"{tag}-{i}") for i in range(3)]
    arm = [can.Bus(interface="virtual", channel=f"{tag}-{i}") for i in range(3)]
    return host, arm


@pytest.mark.parametrize("unwrapped", [True, False])
def test_every_feedback_frame_of_a_poll_is_unwrapped_not_only_the_latest(unwrapped):
    """Three frames of a motor at full speed arrive in one poll (a late tick): with the
    stream's unwrapper on the link, the two a newer one replaces are unwrapped as they are
    filed, so none counts as lost; without it, the tick would count two."""
    from cdmtool.drives.c610 import encode_feedback
    from cdmtool.drives.unwrap import RotorUnwrapper

    host, arm = _peer_buses(f"unwrap-{unwrapped}")
    link = ArmLink(host, BUSMAP)
    unwrapper = RotorUnwrapper(12)
    unwrapper.reset(np.zeros(12), 0.0, rpm=np.full(12, 18000.0))
    link.unwrapper = unwrapper if unwrapped else None
    try:
        step = 18000 / 60 * 8192 * 1e-3          # counts per 1 ms frame at 18,000 rpm
        link.poll()                              # a poll begins; its frames (with the times
        for k in (1, 2, 3):                      # they were sent: virtual buses restamp)
            link._receive(0, k * 1e-3, 0x201, False, False,
                          encode_feedback(round(k * step) % 8192, 18000, 0))
        unwrapper.update(0, int(link.angle[0]), int(link.rpm[0]), float(link.frame_time[0]))
        assert unwrapper.counts[0] == round(3 * step)
        assert unwrapper.lost_frames[0] == (0 if unwrapped else 2)
    finally:
        for bus in host + arm:
            bus.shutdown()


def test_a_run_whose_feedback_comes_crowded_says_its_positions_may_be_turns_off(tmp_path):
    """Two frames of cable 01 of other values 10 µs apart (an interface that stamps frames
    when it reads them delivers a held host's queue so): the run counts them crowded and
    says in a note, the summary and the log that its unwrapped positions may be whole turns
    off (docs/can-bus.md, "Frame timestamps")."""
    from cdmtool.drives.c610 import encode_feedback

    rig: dict = {}
    injectors: list = []

    def setup(arm, link):
        rig["link"], rig["sent"] = link, False
        injectors.append(can.Bus(interface="virtual", channel=arm.buses[0].channel_id,
                                 preserve_timestamps=True))

    def hook(k: int) -> None:
        if k >= 50 and not rig["sent"]:   # at rest, before the move (sample 100)
            rig["sent"] = True
            link, now = rig["link"], time.time()
            angle, rpm = int(link.angle[0]), int(link.rpm[0])
            for dt, a in ((0.0, angle), (1e-5, (angle + 1) % 8192)):
                injectors[-1].send(can.Message(timestamp=now + dt, arbitration_id=0x201,
                                               is_extended_id=False,
                                               data=encode_feedback(a, rpm, 0)))

    try:
        outcome, arm, log, evidence = _run_not_held(tmp_path, setup=setup, tick_hook=hook)
    finally:
        for bus in injectors:
            bus.shutdown()
    if evidence:
        pytest.skip(f"the machine held every run: {evidence}")
    assert not isinstance(outcome, Exception), outcome
    assert outcome.crowded_frames >= 1 and outcome.summary()["crowded_frames"] >= 1
    note = next(n for n in outcome.notes if "less than a quarter period" in n)
    assert "(cable 01 (bus 0 can0, ESC 1, feedback 0x201): " in note
    assert "whole rotor turns off" in note and "Frame timestamps" in note
    run = read_run_log(log)
    assert (run.events["reason"] == note).any()
    assert run.events.iloc[-1]["kind"] == "stop"
    # its log's analysis counts them from the logged frames by the same rule, and says so:
    # in time order, where the loop took them as they came (the emulated arm's next frame,
    # stamped when due, came after them with an earlier stamp: crowded to the loop too)
    from cdmtool.io.analysis_inputs import load_velocity

    said = next(n for n in load_velocity(log, CONFIG).notes if "quarter period" in n)
    counted = int(said.split()[0])
    assert 1 <= counted <= outcome.crowded_frames and "(cable 01: " in said


def test_a_poll_files_and_logs_every_frame_however_many_are_waiting():
    """More frames than one batch of rows (a stall of a second on three buses) and frames no
    row can carry (CAN FD's 12 bytes): every frame is filed and logged in order, the FD one
    counted unknown, nothing raised."""
    from cdmtool.drives.c610 import encode_feedback
    from cdmtool.drives.link import POLL_ROWS

    host, arm = _peer_buses("many")
    logged = []
    link = ArmLink(host, BUSMAP, on_frames=lambda rows: logged.append(rows.copy()))
    try:
        n = POLL_ROWS + 500
        for k in range(n):
            arm[1].send(can.Message(arbitration_id=0x202, is_extended_id=False,
                                    data=encode_feedback(k % 8192, 0, 0)))
        arm[2].send(can.Message(arbitration_id=0x123, is_fd=True, data=bytes(12)))
        assert link.poll() == n
        rows = np.concatenate(logged)
        assert len(rows) == n and (rows["bus"] == 1).all() and (rows["direction"] == 1).all()
        angles = rows["data"][:, 0].astype(int) << 8 | rows["data"][:, 1]
        assert (angles == np.arange(n) % 8192).all()         # each once, in order
        assert link.angle[5] == (n - 1) % 8192               # cable 6: bus 1, ESC 2
        assert link.unknown_frames == 1 and link.frames_in == n
    finally:
        for bus in host + arm:
            bus.shutdown()


def test_frames_are_stamped_when_their_bus_was_read_not_when_the_poll_began():
    """A poll the OS holds up half way (here: a clock that jumps 100 ms per reading) still
    stamps the frames it read after the hold-up as fresh, bus by bus: their age is the time
    since they were read, so a late poll is not taken for lost feedback."""
    from cdmtool.drives.c610 import encode_feedback
    from cdmtool.drives.tension import encode_tensions

    readings = iter(np.arange(1, 100) * 0.1)
    host, arm = _peer_buses("read-at")
    link = ArmLink(host, BUSMAP, clock=lambda: float(next(readings)))
    try:
        arm[0].send(can.Message(arbitration_id=0x201, is_extended_id=False,
                                data=encode_feedback(1, 0, 0)))
        arm[2].send(can.Message(arbitration_id=0x203, is_extended_id=False,
                                data=encode_feedback(2, 0, 0)))
        arm[2].send(can.Message(arbitration_id=0x303, is_extended_id=False,
                                data=encode_tensions([5.0] * 4)))
        link.poll()                        # bus 0 read at 0.1 s, bus 1 at 0.2, bus 2 at 0.3
        assert link.received_at[0] == pytest.approx(0.1)    # cable 1: bus 0
        assert link.received_at[10] == pytest.approx(0.3)   # cable 11: bus 2, ESC 3
        assert link.tension_received_at[8:] == pytest.approx([0.3] * 4)
        assert np.isnan(link.received_at[4])                # cable 5 sent nothing
    finally:
        for bus in host + arm:
            bus.shutdown()


def test_a_bus_that_refuses_a_send_and_what_the_log_is_handed():
    """The currents go out as each bus's command frame (cantools' bytes); a bus that refuses
    its frame: ``send_currents`` stops there (the next bus is not sent to), ``send_zero`` still
    tries every bus; either way the log is handed only the frames that went out, and the first
    failure is raised naming the bus and the frame."""
    from cdmtool.drives.c610 import decode_command

    host, arm = _peer_buses("refuse")
    logged = []
    link = ArmLink(host, BUSMAP, on_frames=lambda rows: logged.append(rows.copy()))
    try:
        link.send_currents(np.arange(12, dtype=np.int16) * 100 - 600)
        got = [arm[b].recv(1.0) for b in range(3)]
        assert [decode_command(m.data) for m in got] == \
            [(-600, -500, -400, -300), (-200, -100, 0, 100), (200, 300, 400, 500)]
        assert len(logged[-1]) == 3 and link.frames_out == 3

        def refuse(msg, timeout=None):
            raise can.CanOperationError("bus-off")
        host[1].send = refuse
        with pytest.raises(BusError, match=r"bus 1 .*send of 0x200 failed: bus-off"):
            link.send_currents(np.full(12, 50, dtype=np.int16))
        assert list(logged[-1]["bus"]) == [0] and link.frames_out == 4
        assert arm[2].recv(0.1) is None                   # not sent to after the failure
        with pytest.raises(BusError, match="bus-off"):
            link.send_zero()
        assert list(logged[-1]["bus"]) == [0, 2] and not logged[-1]["data"].any()
        assert decode_command(arm[2].recv(1.0).data) == (0, 0, 0, 0) and link.frames_out == 6
    finally:
        for bus in host + arm:
            bus.shutdown()


def test_the_send_is_compiled_for_the_loops_currents_before_the_loop():
    """The loop's currents are int16 (``ClosedLoop.command``): the compiled send has them
    once the link exists, so the loop's first tick compiles (or loads) nothing."""
    from cdmtool.control.controller import ImpedanceController
    from cdmtool.runtime.loop import ClosedLoop

    host, arm = _peer_buses("first-tick")
    try:
        link = ArmLink(host, BUSMAP)
        kernel = link._command_payloads
        before = list(kernel.signatures)
        loop = ClosedLoop(ImpedanceController(CONFIG.control, CONFIG.arm), CONFIG.arm, 1)
        link.send_currents(loop.command)
        link.send_zero()
        assert list(kernel.signatures) == before
    finally:
        for bus in host + arm:
            bus.shutdown()


def test_the_profile_is_on_the_clock_skipped_ticks_skip_their_samples(tmp_path):
    """A tick that runs late enough for the pacer to skip the next ones plays the sample of
    its deadline: every tick's desired velocity is the sample of its time, as a real-time
    trajectory's, and the run log's analysis finds them there."""
    from cdmtool.io.analysis_inputs import run_log_velocity
    from cdmtool.runtime.session import on_ticks

    def stall(i):
        if i == 150:
            time.sleep(0.02)     # some ticks skipped, however many

    result, arm, log = _stream(tmp_path, tick_hook=stall)
    assert result.stop_reason == "done" and result.skipped_ticks > 0
    played = result.sample
    assert np.all(np.diff(played) >= 1) and played.size < played[-1] + 1
    # each tick's time is its sample's deadline on the move's clock
    np.testing.assert_allclose(result.time - result.time[0],
                               (played - played[0]) * 1e-3, atol=1e-6)
    np.testing.assert_array_equal(result.v_desired, on_ticks(MOVE.velocity, 100, 100)[played])
    # the ticks' v_c is what the controller told the drives, and the log holds it
    run = read_run_log(log)
    data = run_log_velocity(run, CONFIG)
    np.testing.assert_array_equal(data.v_command, result.v_command)
    np.testing.assert_array_equal(data.v_desired, result.v_desired)


def test_sim_takes_the_emulated_arm_limits_and_the_motors_keep_theirs():
    """`stream --sim` runs with configs/emulated-arm.toml's feedback timeout and watchdog (the
    emulated arm shares the machine); the defaults, for the motors, are unchanged."""
    import tomllib
    from pathlib import Path

    from cdmtool.config.stream import EMULATED_ARM_LIMITS, with_emulated_arm_limits

    shipped = tomllib.loads((Path(__file__).parent.parent / "configs" /
                             "emulated-arm.toml").read_text())["stream"]
    assert {k: shipped[k] for k in EMULATED_ARM_LIMITS} == EMULATED_ARM_LIMITS
    motors = StreamSettings()
    assert (motors.feedback_timeout_s, motors.watchdog_s) == (0.010, 0.020)
    emulated = with_emulated_arm_limits(motors)
    assert (emulated.feedback_timeout_s, emulated.watchdog_s) == (0.2, 0.2)
    assert dataclasses.replace(emulated, **{k: getattr(motors, k)
                                            for k in EMULATED_ARM_LIMITS}) == motors


def test_nothing_slow_is_left_for_the_lead_before_the_tare(tmp_path, monkeypatch):
    """The lead between the log's time 0 and the tare (START_LEAD_S) is for opening the log:
    the profile's attachment (a long profile planned in memory takes a good part of a second
    to format as CSV), the git commit (a subprocess) and the imports of the log's writer
    (multiprocessing with it) are made before the clock is fixed, not between fixing it and
    the tare's first deadline: no module is imported there."""
    import subprocess

    import cdmtool.runtime.session as session
    import cdmtool.runtime.stream as stream_module

    where = ["before"]
    made: list[tuple[str, str]] = []
    metadata = stream_module.run_metadata   # the first thing made once the clock is fixed
    start = stream_module.Pacer.start
    profile_bytes, run = session.profile_bytes, subprocess.run

    modules = {}

    def run_metadata(*args, **kwargs):
        where[0] = "lead"
        modules["lead"] = set(sys.modules)
        return metadata(*args, **kwargs)

    def pacer_start(self, *args, **kwargs):
        where[0] = "after"
        modules["after"] = set(sys.modules)
        return start(self, *args, **kwargs)

    monkeypatch.setattr(stream_module, "run_metadata", run_metadata)
    monkeypatch.setattr(stream_module.Pacer, "start", pacer_start)
    monkeypatch.setattr(session, "profile_bytes",
                        lambda *a: made.append(("profile", where[0])) or profile_bytes(*a))
    monkeypatch.setattr(subprocess, "run",
                        lambda *a, **k: made.append(("subprocess", where[0])) or run(*a, **k))
    session.git_commit.cache_clear()
    result, arm, log = _stream(tmp_path)
    assert not isinstance(result, Exception), result
    assert ("profile", "before") in made and ("subprocess", "before") in made
    assert [m for m in made if m[1] == "lead"] == []
    assert modules["after"] - modules["lead"] == set()
    assert read_run_log(log).metadata["git_commit"] == session.git_commit()
