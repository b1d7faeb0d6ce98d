"""Keeping the 1 kHz period: the pacer's two ways of waiting, the loop's core of its own, the
watchdog that wakes only when the loop stalls."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from hypothesis import given, strategies as st

from cdmtool.runtime import realtime
from cdmtool.runtime.realtime import (
    Pacer,
    Watchdog,
    realtime_scheduling,
    resolve_pacing,
    tick_phase,
)

LINUX_2_CORES = pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs Linux and two cores")


class FakeClock:
    """A clock that advances by ``step`` each time it is read."""

    def __init__(self, step: float):
        self.now, self.step = 0.0, step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


@pytest.mark.parametrize("pacing", ["spin", "sleep"])
def test_the_pacer_never_wakes_before_a_deadline_and_skips_what_it_missed(pacing):
    clock = FakeClock(1e-5)
    pacer = Pacer(1e-3, clock=clock, pacing=pacing, spin_s=2e-3)  # "sleep" never sleeps here
    pacer.start(at=0.01)
    for k in range(5):
        late = pacer.wait()
        assert clock.now >= 0.01 + k * 1e-3 and 0 <= late < 2e-5
    clock.now += 3.5e-3                       # a tick that took 3.5 ms: now 17.5 ms
    late = pacer.wait()                       # deadlines 15 and 16 ms skipped, 17 ms late
    assert pacer.skipped == 2 and pacer.tick == 8 and late == pytest.approx(0.5e-3, abs=3e-5)
    assert not pacer.waited_on_time           # late by the tick's own work


class HeldClock(FakeClock):
    """A clock the OS holds for ``hold`` seconds at its ``at``-th reading."""

    def __init__(self, step: float, at: int, hold: float):
        super().__init__(step)
        self.reads, self.at, self.hold = 0, at, hold

    def __call__(self) -> float:
        self.reads += 1
        if self.reads == self.at:
            self.now += self.hold
        return super().__call__()


@pytest.mark.parametrize("pacing", ["spin", "sleep"])
def test_the_pacer_tells_a_wake_up_the_os_held_from_a_tick_that_overran(pacing):
    """A wait that began before its deadline and woke late all the same: the OS or the
    machine held the loop (a held deadline miss); one that began after it: the tick before
    overran."""
    clock = HeldClock(1e-5, at=5, hold=0.8e-3)   # held while spinning toward the 1st deadline
    pacer = Pacer(1e-3, clock=clock, pacing=pacing, spin_s=2e-3)
    pacer.start(at=1e-4)
    late = pacer.wait()
    assert pacer.waited_on_time and late > 0.5e-3
    late = pacer.wait()                            # the next one, on time
    assert pacer.waited_on_time and late < 2e-5
    clock.now += 1.6e-3                            # a tick of 1.6 ms: past the next deadline
    late = pacer.wait()
    assert not pacer.waited_on_time and late > 0.5e-3


PERIOD = 1e-3
BIN = PERIOD / realtime.PHASE_BINS


@given(st.floats(0.0, 1.0), st.floats(0.05, 0.6), st.integers(0, 2**32 - 1),
       st.floats(0.0, 5e3))
def test_the_ticks_go_just_after_the_window_the_feedback_arrives_in(start, width, seed, t0):
    """Frames arriving at one phase of each period (a window of any width up to 60 % of it,
    anywhere, a few strays elsewhere): the ticks go after the window, within two bins of
    its end (one of guard, one of binning), never inside it."""
    rng = np.random.default_rng(seed)
    periods = t0 + PERIOD * np.arange(200)
    arrivals = periods + PERIOD * ((start + width * rng.random(200)) % 1.0)
    strays = t0 + PERIOD * 200 * rng.random(2)         # 1 % anywhere
    phase = tick_phase(np.concatenate([arrivals, strays]).tolist(), PERIOD)
    assert phase is not None and 0 <= phase < PERIOD
    after_window = (phase / PERIOD - (t0 / PERIOD + start + width)) % 1.0
    assert after_window <= 2 * BIN / PERIOD + 1e-9


def test_feedback_at_every_phase_or_none_moves_no_tick():
    """Free-running drives, frames at every phase: no common phase; no frames: none."""
    rng = np.random.default_rng(1)
    assert tick_phase((PERIOD * 500 * rng.random(500)).tolist(), PERIOD) is None
    assert tick_phase([], PERIOD) is None
    # four windows a quarter period apart leave no quiet stretch long enough to choose from
    four = [k * PERIOD + p for k in range(100) for p in (0.01e-3, 0.26e-3, 0.51e-3, 0.76e-3)]
    assert tick_phase(four, PERIOD) is None


def test_the_pacer_spins_or_sleeps_and_nothing_else():
    with pytest.raises(ValueError, match="spins or sleeps"):
        Pacer(1e-3, pacing="auto")
    with pytest.raises(ValueError, match="pacing must be one of"):
        resolve_pacing("fast")
    assert resolve_pacing("sleep") == "sleep"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    assert resolve_pacing("auto") == ("spin" if cores >= 2 else "sleep")


@LINUX_2_CORES
def test_the_loop_gets_a_core_of_its_own_and_everything_else_the_others():
    """Inside: this thread alone on its core at nice -20 (spinning: not SCHED_FIFO, which
    Linux throttles), the process's other threads and its children on the other cores, and a
    helper thread started inside moves off by itself; after: all as before."""
    before = os.sched_getaffinity(0)
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait, daemon=True)
    helper.start()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        with realtime_scheduling(True, pacing="spin") as notes:
            core = max(before)
            if notes:   # an unprivileged user: nothing to check but that it said so
                pytest.skip(f"not allowed here: {notes}")
            assert os.sched_getaffinity(0) == {core}
            assert os.getpriority(os.PRIO_PROCESS, 0) == -20
            assert os.sched_getscheduler(0) == os.SCHED_OTHER
            assert core not in os.sched_getaffinity(helper.native_id)
            assert core not in os.sched_getaffinity(child.pid)
            seen = {}

            def started_inside():
                realtime.leave_loop_core()
                seen["cores"] = os.sched_getaffinity(0)
                seen["nice"] = os.getpriority(os.PRIO_PROCESS, 0)

            inside = threading.Thread(target=started_inside)
            inside.start()
            inside.join()
            assert core not in seen["cores"] and seen["nice"] == 0
        assert os.sched_getaffinity(0) == before
        assert os.getpriority(os.PRIO_PROCESS, 0) == 0
        assert os.sched_getaffinity(helper.native_id) == before
        assert os.sched_getaffinity(child.pid) == before
    finally:
        stop.set()
        child.kill()
        child.wait()


def _fed_every_ms(dog, n: int, gaps: list | None = None) -> float:
    """Feed ``dog`` n times a millisecond apart; the longest gap between two feeds (a busy
    machine holds this thread now and then: what a test of quiet must allow for)."""
    gaps = [] if gaps is None else gaps
    last = time.monotonic()
    for _ in range(n):
        dog.feed()
        now = time.monotonic()
        gaps.append(now - last)
        last = now
        time.sleep(1e-3)
    return max(gaps)


@pytest.mark.parametrize("kernel_timer", [True, False])
def test_the_watchdog_fires_when_not_fed_and_keeps_calling_until_stopped(kernel_timer):
    if kernel_timer and not realtime.kernel_timer_available():
        pytest.skip("no kernel timer on this OS")
    calls = []
    dog = Watchdog(0.02, calls.append, period=1e-3, kernel_timer=kernel_timer).start()
    assert dog.kernel_timer is kernel_timer
    worst_gap = _fed_every_ms(dog, 100)         # fed every ms for 0.1 s: quiet
    if worst_gap < 0.015:                       # (unless the machine held this test that long)
        assert not dog.fired and not calls
    started = time.monotonic()
    while len(calls) < 5 and time.monotonic() - started < 10.0:
        time.sleep(1e-3)
    dog.stop()
    assert dog.fired and dog.reason.startswith("watchdog: the loop did not finish a tick")
    # at its timeout, not before: the stall it measured when it fired (how soon after it on a
    # quiet machine is the bench's to measure, not a test's on a shared one)
    stalled_ms = float(re.search(r"for ([\d.]+) ms", dog.reason)[1])
    assert stalled_ms >= 20.0
    assert len(calls) >= 5                      # then again every period until stopped
    count = len(calls)
    time.sleep(0.01)
    assert len(calls) == count                  # stopped means stopped


@pytest.mark.parametrize("kernel_timer", [True, False])
def test_a_watchdog_started_unarmed_watches_from_its_first_feed(kernel_timer):
    """Started before the loop's first deadline (its thread and timer take milliseconds to
    start: not the first tick's work), it does not fire however long the first tick is to
    come; from the first feed on it does."""
    if kernel_timer and not realtime.kernel_timer_available():
        pytest.skip("no kernel timer on this OS")
    calls = []
    dog = Watchdog(0.02, calls.append, period=1e-3, kernel_timer=kernel_timer).start(
        armed=False)
    try:
        time.sleep(0.1)                         # five timeouts before the first tick
        assert not dog.fired and not calls
        dog.feed()
        started = time.monotonic()
        while not calls and time.monotonic() - started < 10.0:
            time.sleep(1e-3)
        assert dog.fired and float(re.search(r"for ([\d.]+) ms", dog.reason)[1]) >= 20.0
    finally:
        dog.stop()


def test_a_fed_watchdog_on_a_kernel_timer_does_not_wake():
    """What it is for: the loop's interpreter lock is never taken by a watchdog looking."""
    if not realtime.kernel_timer_available():
        pytest.skip("no kernel timer on this OS")
    looks = []
    dog = Watchdog(0.02, lambda reason: None, period=1e-3).start()
    look = dog._look
    dog._look = lambda: (looks.append(1), look())
    gaps = []
    _fed_every_ms(dog, 300, gaps)
    dog.stop()
    held = sum(gap > 0.015 for gap in gaps)   # feeds the machine held back near the timeout
    if dog.fired:   # one held back past the timeout: rightly fired, then it looks every period
        assert held
    else:           # a polling watchdog would have looked ~600 times
        assert len(looks) <= 2 + held


def test_the_watchdog_starts_without_a_subprocess(monkeypatch):
    """Its start is inside the lead before the tare: no subprocess (ctypes.util.find_library
    runs ldconfig in one, most of what the start cost)."""
    if not realtime.kernel_timer_available():
        pytest.skip("no kernel timer on this OS")

    started = []

    def refuse(*args, **kwargs):   # (it may be called on the watchdog's thread)
        started.append(args)
        raise OSError("no subprocess here")

    monkeypatch.setattr(subprocess.Popen, "__init__", refuse)
    monkeypatch.setattr(os, "popen", refuse)
    dog = Watchdog(0.02, lambda reason: None, period=1e-3).start(armed=False)
    dog.stop()
    assert started == [] and dog.kernel_timer and not dog.fired


@pytest.mark.parametrize("pacing", ["spin", "sleep"])
def test_the_loop_says_what_the_os_would_not_allow(monkeypatch, pacing):
    """An unprivileged user: no raised priority, no pinned core; the run goes on and its notes
    say so (the stream prints them and logs them as warnings)."""
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    monkeypatch.setattr(os, "sched_setaffinity", refuse, raising=False)
    with realtime_scheduling(True, pacing=pacing) as notes:
        pass
    text = " ".join(notes)
    assert ("nice -20" if pacing == "spin" else "SCHED_FIFO") in text
    assert "Operation not permitted" in text
    if hasattr(os, "sched_getaffinity"):
        assert "could not pin the loop to a core" in text


def test_no_garbage_collection_scans_the_loop_and_everything_comes_back_after():
    """Inside the loop's scheduling nothing collects (a collection would stall a tick for as
    long as it scans) and what existed before is frozen; no full collection is made on the way
    in (it scans every object: 80 ms once numba is loaded, inside the lead before the tare).
    On exit the collector, its frozen objects and the switch interval are as they were."""
    import gc

    class Cycle:
        def __init__(self):
            self.me = self

    was_enabled, switch = gc.isenabled(), sys.getswitchinterval()
    gc.enable()
    try:
        gc.collect()
        garbage = Cycle()          # unreachable, but only a collection would find it
        del garbage
        where = ["before"]
        collected = []             # (where, generation) of each collection started
        gc.callbacks.append(lambda phase, info: phase == "start" and collected.append(
            (where[0], info["generation"])))
        try:
            where[0] = "entering"
            with realtime_scheduling(False):
                where[0] = "inside"
                assert not gc.isenabled()
                assert gc.get_freeze_count() > 0
                assert sys.getswitchinterval() == pytest.approx(0.0005)
                for _ in range(100_000):   # what would start a collection of generation 0
                    Cycle()
                where[0] = "after"
        finally:
            gc.callbacks.pop()
        assert [c for c in collected if c[0] == "inside"] == []
        assert ("entering", 2) not in collected     # no full collection on the way in
        assert gc.isenabled() and gc.get_freeze_count() == 0
        assert sys.getswitchinterval() == switch
    finally:
        gc.unfreeze()
        (gc.enable if was_enabled else gc.disable)()
        gc.collect()
