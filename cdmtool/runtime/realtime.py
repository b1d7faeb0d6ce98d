"""Keeping a 1 kHz period in a Python process: the clock, the scheduling, the watchdog.

* :class:`Pacer` wakes the loop at each deadline of a monotonic clock: it sleeps until shortly
  before the deadline and spins the rest, never sleeps past it, and when a tick ran late it does
  not try to catch up (the next deadline is the next one still ahead).
* :func:`realtime_scheduling` raises the process's priority (SCHED_FIFO) and pins the loop's
  thread to one core where the OS allows it, says what it could not do, and undoes it after;
  garbage collection is kept out of the loop (collected and frozen before, re-enabled after).
* :class:`Watchdog` is a thread outside the loop's: when the loop has not finished a tick for
  longer than its timeout (the loop stalled: a hang, a blocking call, a long pause) it calls the
  safe stop itself, and keeps calling it every period until the loop ends.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator

#: the last part of a wait spent spinning instead of sleeping (s): Linux's sleep overshoots by
#: ~50–100 µs
SPIN_S = 150e-6


class Pacer:
    """Deadlines every ``period`` seconds of ``clock``, from the first call of :meth:`start`."""

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic,
                 spin_s: float = SPIN_S):
        self.period = float(period)
        self.clock = clock
        self.spin_s = float(spin_s)
        self.start_time = 0.0
        self.tick = 0
        self.skipped = 0

    def start(self, at: float | None = None) -> float:
        """The first deadline: ``at`` (on the clock) or now."""
        self.start_time = self.clock() if at is None else float(at)
        self.tick = 0
        self.skipped = 0
        return self.start_time

    def deadline(self, tick: int | None = None) -> float:
        return self.start_time + (self.tick if tick is None else tick) * self.period

    def wait(self) -> float:
        """Wait for the next tick's deadline; returns how late the wake-up was (s, ≥ 0). If the
        deadline has passed by more than a period, the ticks in between are skipped
        (:attr:`skipped`) and the returned lateness is measured from the last of them."""
        deadline = self.deadline()
        now = self.clock()
        if now - deadline > self.period:
            missed = int((now - deadline) / self.period)
            self.skipped += missed
            self.tick += missed
            deadline = self.deadline()
        remaining = deadline - now
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while True:
            now = self.clock()
            if now >= deadline:
                break
        self.tick += 1
        return now - deadline


@contextlib.contextmanager
def realtime_scheduling(enabled: bool = True, priority: int = 10,
                        core: int | None = None) -> Iterator[list[str]]:
    """Raise the priority and pin to a core where allowed; yields the list of what could not be
    done (for the run's notes); everything is restored on exit. Garbage collection is collected,
    frozen and disabled inside, and the interpreter switches threads every 0.5 ms (so that the
    watchdog thread runs promptly)."""
    notes: list[str] = []
    restore: list[Callable[[], None]] = []
    if enabled:
        if hasattr(os, "sched_setscheduler"):
            try:
                policy = os.sched_getscheduler(0)
                param = os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                restore.append(lambda: os.sched_setscheduler(0, policy, param))
            except OSError as e:
                notes.append(f"could not raise the scheduling priority to SCHED_FIFO "
                             f"{priority} ({e.strerror or e}: needs CAP_SYS_NICE or an "
                             "rtprio limit); running at normal priority")
        else:
            notes.append("this OS has no SCHED_FIFO; running at normal priority")
        if hasattr(os, "sched_setaffinity"):
            try:
                cores = os.sched_getaffinity(0)
                chosen = max(cores) if core is None else core
                os.sched_setaffinity(0, {chosen})
                restore.append(lambda: os.sched_setaffinity(0, cores))
            except OSError as e:
                notes.append(f"could not pin the loop to a core ({e.strerror or e})")
        else:
            notes.append("this OS cannot pin a thread to a core")
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    gc.collect()
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield notes
    finally:
        if was_enabled:
            gc.enable()
        gc.unfreeze()
        sys.setswitchinterval(switch)
        for undo in reversed(restore):
            with contextlib.suppress(OSError):
                undo()


class Watchdog:
    """Calls ``on_stall(reason)`` from its own thread when :meth:`feed` has not been called for
    ``timeout`` seconds, then again every ``period`` until :meth:`stop`. ``fired`` says it did."""

    def __init__(self, timeout: float, on_stall: Callable[[str], None],
                 period: float = 1e-3, clock: Callable[[], float] = time.monotonic):
        self.timeout = float(timeout)
        self.period = float(period)
        self.on_stall = on_stall
        self.clock = clock
        self.fired = False
        self.reason = ""
        self.error: BaseException | None = None
        self._last = clock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cdmtool-watchdog", daemon=True)

    def start(self) -> Watchdog:
        self._last = self.clock()
        self._thread.start()
        return self

    def feed(self) -> None:
        self._last = self.clock()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period / 2 if not self.fired else self.period):
            stalled = self.clock() - self._last
            if stalled <= self.timeout and not self.fired:
                continue
            if not self.fired:
                self.fired = True
                self.reason = (f"watchdog: the loop did not finish a tick for "
                               f"{stalled * 1e3:.1f} ms (timeout {self.timeout * 1e3:g} ms)")
            try:
                self.on_stall(self.reason)
            except BaseException as e:  # noqa: BLE001 (kept for the loop to report)
                self.error = e
