"""Keeping a 1 kHz period in a Python process: the clock, the scheduling, the watchdog.

* :class:`Pacer` wakes the loop at each deadline of a monotonic clock and never sleeps past
  it; when a tick ran late it does not try to catch up (the next deadline is the next one still
  ahead). It says whether each wait began before its deadline (:attr:`Pacer.waited_on_time`):
  a wake-up that is late all the same was held up by the OS or the machine, not by the loop's
  work. It waits one of two ways (``pacing``):

  - ``"spin"``: it busy-waits on a core of its own. On a virtual machine a thread that sleeps
    is woken 0.25–5 ms late about 1–2 % of the time (the virtual CPU halts and waits for the
    host), even at SCHED_FIFO; one that never lets its core go idle is on time (measured here:
    0 of 10,000 deadlines more than 0.5 ms late). It costs that core.
  - ``"sleep"``: it sleeps until :data:`SPIN_S` before the deadline and spins the rest: what a
    machine with one core, or a real-time kernel, wants.

* :func:`realtime_scheduling` raises the loop thread's priority and pins it to one core where
  the OS allows it, moves the process's other threads and its child processes (the log writer,
  the emulated arm) to the other cores, says what it could not do, and undoes it after;
  garbage collection is kept out of the loop (collected and frozen before, re-enabled after).
  A sleeping loop gets SCHED_FIFO; a spinning one the highest nice level instead, because Linux
  throttles a SCHED_FIFO thread that never sleeps (``kernel.sched_rt_runtime_us``: a 50 ms
  stall every second).
* :class:`Watchdog` is a thread outside the loop's: when the loop has not finished a tick for
  longer than its timeout (a hang, a blocking call, a long pause) it calls the safe stop itself,
  and keeps calling it every period until the loop ends. On Linux it sleeps on a kernel timer
  that each :meth:`~Watchdog.feed` pushes back, so that it wakes only when the loop stalls (a
  thread that woke every half period to look took the interpreter lock 2,000 times a second,
  and each hand-over of the lock can cost the loop a millisecond on a virtual machine).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from cdmtool.config.stream import PACINGS

#: the last part of a wait spent spinning instead of sleeping, pacing "sleep" (s): Linux's
#: sleep overshoots by ~50–100 µs
SPIN_S = 150e-6


def resolve_pacing(pacing: str) -> str:
    """``"auto"``: ``"spin"`` where the process may use two cores or more (one for the loop,
    the rest for everything else), else ``"sleep"``."""
    if pacing not in PACINGS:
        raise ValueError(f"pacing must be one of {', '.join(PACINGS)} (got {pacing!r})")
    if pacing != "auto":
        return pacing
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else \
        range(os.cpu_count() or 1)
    return "spin" if len(cores) >= 2 else "sleep"


class Pacer:
    """Deadlines every ``period`` seconds of ``clock``, from the first call of :meth:`start`;
    ``pacing`` "spin" or "sleep" (see the module doc)."""

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic,
                 spin_s: float = SPIN_S, pacing: str = "sleep"):
        self.period = float(period)
        self.clock = clock
        self.spin_s = float(spin_s)
        if pacing not in ("spin", "sleep"):
            raise ValueError(f"a pacer spins or sleeps (got {pacing!r})")
        self.pacing = pacing
        self.start_time = 0.0
        self.tick = 0
        self.skipped = 0
        #: whether the last :meth:`wait` began before its deadline (the tick before it was done
        #: in time: any lateness of its wake-up is the OS's or the machine's)
        self.waited_on_time = True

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
        clock = self.clock
        now = clock()
        if now - deadline > self.period:
            missed = int((now - deadline) / self.period)
            self.skipped += missed
            self.tick += missed
            deadline = self.deadline()
        self.waited_on_time = now < deadline
        if self.pacing == "sleep" and deadline - now > self.spin_s:
            time.sleep(deadline - now - self.spin_s)
        while True:
            now = clock()
            if now >= deadline:
                break
        self.tick += 1
        return now - deadline


#: :func:`tick_phase`: a 1/20 of the period holding fewer than this share of the arrivals is
#: quiet; a quiet stretch shorter than MIN_QUIET of the period is no common phase
PHASE_BINS = 20
BUSY_SHARE = 0.02
MIN_QUIET = 0.3


def tick_phase(arrivals: Sequence[float], period: float) -> float | None:
    """Where in the period (s, in [0, period)) to put the loop's deadlines so that each tick
    reads the feedback that just arrived: the start of the longest quiet stretch after the
    window in which ``arrivals`` (clock times at which frames were found) fall, plus one
    bin's guard. None when there is no such window (motors on free-running timers, whose
    frames arrive at every phase) or no arrival at all: then the phase does not matter.

    A tick that reads its feedback while the frames are arriving sees them fresh in one tick
    and a period old in the next, at random: its feedback's age, and the tracking with it,
    then varies from run to run with the phase at which the run happened to start."""
    n = len(arrivals)
    if not n:
        return None
    width = period / PHASE_BINS
    counts = [0] * PHASE_BINS
    for t in arrivals:
        counts[int((t % period) / width) % PHASE_BINS] += 1
    busy = [c >= max(1.0, BUSY_SHARE * n) for c in counts]
    if all(busy) or not any(busy):
        return None
    best_start, best_length = 0, 0
    for start in range(PHASE_BINS):   # a quiet stretch begins after a busy bin
        if busy[start] or not busy[start - 1]:
            continue
        length = 0
        while length < PHASE_BINS and not busy[(start + length) % PHASE_BINS]:
            length += 1
        if length > best_length:
            best_start, best_length = start, length
    if best_length < MIN_QUIET * PHASE_BINS:
        return None
    return ((best_start + 1) % PHASE_BINS) * width


#: while :func:`realtime_scheduling` is active: the cores the loop's helpers run on
_helper_cores: set[int] | None = None


def loop_core(cores: set[int]) -> int:
    """The core the stream's loop takes by default among ``cores``: the highest."""
    return max(cores)


def keep_off_loop_core() -> str:
    """Move this process's threads, and those it starts from now on, off the core a stream's
    loop on this machine takes (:func:`loop_core`), where they may use another; returns what
    was done, or "" (one core, or an OS that cannot pin threads). For ``sim serve`` started
    apart: its real-time threads would otherwise preempt the loop on its own core."""
    if not hasattr(os, "sched_setaffinity"):
        return ""
    try:
        cores = os.sched_getaffinity(0)
        if len(cores) < 2:
            return ""
        kept_off = loop_core(cores)
        os.sched_setaffinity(0, cores - {kept_off})
    except OSError:
        return ""
    _move_off(cores - {kept_off})   # the threads already running (numpy's, …)
    return f"keeps off core {kept_off}, which a stream's loop on this machine takes"


def leave_loop_core(normal_priority: bool = True) -> None:
    """Called first in a helper thread started during the loop (it inherits the loop's core and
    priority): move to the other cores, and (``normal_priority``) back to normal priority."""
    cores = _helper_cores
    if cores:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cores)
        if not normal_priority:
            return
        if hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, 0)


def _threads_but_this() -> list[int]:
    """The Linux thread IDs of this process's other threads and of its child processes'
    threads (and theirs)."""
    me = threading.get_native_id()
    found: list[int] = []
    pending = [os.getpid()]
    seen = set()
    while pending:
        pid = pending.pop()
        if pid in seen:
            continue
        seen.add(pid)
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            continue
        for tid in tids:
            if tid != me:
                found.append(tid)
            try:
                with open(f"/proc/{pid}/task/{tid}/children") as f:
                    pending.extend(int(c) for c in f.read().split())
            except OSError:
                pass
    return found


@contextlib.contextmanager
def realtime_scheduling(enabled: bool = True, priority: int = 10, core: int | None = None,
                        pacing: str = "sleep") -> Iterator[list[str]]:
    """Raise the calling thread's priority (SCHED_FIFO ``priority`` for ``pacing`` "sleep",
    nice −20 for "spin"), pin it to ``core`` (default the highest) and move the process's other
    threads and its children to the other cores, where allowed; yields the list of what could
    not be done (for the run's notes); everything is restored on exit. Inside, what exists is
    frozen (never scanned again), garbage collection is off, and the interpreter switches
    threads every 0.5 ms (so that the watchdog thread runs promptly)."""
    global _helper_cores
    notes: list[str] = []
    restore: list[Callable[[], None]] = []
    if enabled and pacing == "spin":
        try:
            nice = os.getpriority(os.PRIO_PROCESS, 0)
            os.setpriority(os.PRIO_PROCESS, 0, -20)
            restore.append(lambda: os.setpriority(os.PRIO_PROCESS, 0, nice))
        except (OSError, AttributeError) as e:
            notes.append(f"could not raise the loop's priority to nice -20 "
                         f"({getattr(e, 'strerror', None) or e}: needs CAP_SYS_NICE); "
                         "running at normal priority")
    elif enabled:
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
    if enabled:
        if hasattr(os, "sched_setaffinity"):
            try:
                cores = os.sched_getaffinity(0)
                chosen = loop_core(cores) if core is None else core
                os.sched_setaffinity(0, {chosen})
                restore.append(lambda: os.sched_setaffinity(0, cores))
                others = set(cores) - {chosen}
                if others:
                    _helper_cores = others
                    restore.append(_move_off(others))
                elif pacing == "spin":
                    notes.append("the loop spins on the only core it may use: everything "
                                 "else waits for it")
            except OSError as e:
                notes.append(f"could not pin the loop to a core ({e.strerror or e})")
        else:
            notes.append("this OS cannot pin a thread to a core")
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    # what exists now is never scanned again, and nothing is collected in the loop; no full
    # collection first: it scans every object (120,000 once numba is loaded: 80 ms, inside
    # the lead before the tare), and what garbage it would find waits for the unfreeze below
    gc.freeze()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield notes
    finally:
        _helper_cores = None
        if was_enabled:
            gc.enable()
        gc.unfreeze()
        sys.setswitchinterval(switch)
        for undo in reversed(restore):
            with contextlib.suppress(OSError):
                undo()


def _move_off(cores: set[int]) -> Callable[[], None]:
    """Move every other thread of this process and of its children to ``cores``; returns what
    puts them back (those still running)."""
    moved = []
    for tid in _threads_but_this():
        try:
            before = os.sched_getaffinity(tid)
            os.sched_setaffinity(tid, cores & before or cores)
            moved.append((tid, before))
        except OSError:   # gone meanwhile, or not ours to move
            pass

    def undo() -> None:
        for tid, before in moved:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(tid, before)
    return undo


class _KernelTimer:
    """A POSIX timer (``timer_create``, CLOCK_MONOTONIC) that sends :data:`WATCHDOG_SIGNAL` to
    one thread (SIGEV_THREAD_ID, Linux): :meth:`arm` (re)starts it without taking or giving up
    the interpreter lock (about a microsecond)."""

    class _Sigevent(ctypes.Structure):
        # struct sigevent on Linux (64 bytes): sigev_value, sigev_signo, sigev_notify, then a
        # union whose first int is the target thread ID
        _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int),
                    ("notify", ctypes.c_int), ("thread_id", ctypes.c_int),
                    ("_pad", ctypes.c_int * 11)]

    class _Itimerspec(ctypes.Structure):
        _fields_ = [("interval_s", ctypes.c_long), ("interval_ns", ctypes.c_long),
                    ("value_s", ctypes.c_long), ("value_ns", ctypes.c_long)]

    _SIGEV_THREAD_ID = 4

    def __init__(self, thread_id: int, signo: int):
        # PyDLL: the calls keep the interpreter lock (a release and re-take is what we avoid);
        # the process's own symbols, libc's among them (ctypes.util.find_library would run
        # ldconfig in a subprocess: most of the watchdog's 5 ms start, inside the lead)
        libc = ctypes.PyDLL(None, use_errno=True)
        try:
            self._create, self._settime, self._delete = \
                libc.timer_create, libc.timer_settime, libc.timer_delete
        except AttributeError:   # glibc < 2.34 keeps them in librt
            librt = ctypes.PyDLL("librt.so.1", use_errno=True)
            self._create, self._settime, self._delete = \
                librt.timer_create, librt.timer_settime, librt.timer_delete
        self._create.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
        self._settime.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                                  ctypes.c_void_p]
        self._delete.argtypes = [ctypes.c_void_p]
        event = self._Sigevent(signo=signo, notify=self._SIGEV_THREAD_ID, thread_id=thread_id)
        self._timer = ctypes.c_void_p()
        if self._create(time.CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(self._timer)):
            raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
        self._spec = self._Itimerspec()
        self._spec_ref = ctypes.byref(self._spec)

    def arm(self, seconds: float) -> None:
        """Fire once ``seconds`` from now (0: disarm)."""
        ns = max(int(seconds * 1e9), 0)
        self._spec.value_s, self._spec.value_ns = divmod(ns, 1_000_000_000)
        self._settime(self._timer, 0, self._spec_ref, None)

    def delete(self) -> None:
        if self._timer is not None:
            self._delete(self._timer)
            self._timer = None


#: the signal the watchdog's kernel timer sends to the watchdog's thread (which alone waits for
#: it; it is blocked there, so it can reach no other thread's handler)
WATCHDOG_SIGNAL = getattr(signal, "SIGRTMIN", 34) + 3


def kernel_timer_available() -> bool:
    return (sys.platform.startswith("linux") and hasattr(signal, "sigwait")
            and hasattr(signal, "pthread_sigmask"))


class Watchdog:
    """Calls ``on_stall(reason)`` from its own thread when :meth:`feed` has not been called for
    ``timeout`` seconds, then again every ``period`` until :meth:`stop`. ``fired`` says it did.

    ``kernel_timer``: sleep on a kernel timer that :meth:`feed` pushes back (default where
    available, Linux) instead of waking every half ``period`` to look (see the module doc)."""

    def __init__(self, timeout: float, on_stall: Callable[[str], None],
                 period: float = 1e-3, clock: Callable[[], float] = time.monotonic,
                 kernel_timer: bool | None = None):
        self.timeout = float(timeout)
        self.period = float(period)
        self.on_stall = on_stall
        self.clock = clock
        self.fired = False
        self.reason = ""
        self.error: BaseException | None = None
        self.kernel_timer = kernel_timer_available() if kernel_timer is None else kernel_timer
        self._timer: _KernelTimer | None = None
        self._ready = threading.Event()
        self._last = clock()
        self._armed = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cdmtool-watchdog", daemon=True)

    def start(self, armed: bool = True) -> Watchdog:
        """Start its thread (and its kernel timer); ``armed`` False: it watches from the first
        :meth:`feed` on (a thread and a timer take milliseconds to start: before the loop's
        first deadline, not in its first tick)."""
        self._last = self.clock()
        self._armed = armed
        self._thread.start()
        self._ready.wait(1.0)
        return self

    def feed(self) -> None:
        self._last = self.clock()
        self._armed = True
        timer = self._timer
        if timer is not None:
            timer.arm(self.timeout)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            if self._timer is not None:
                with contextlib.suppress(OSError, ValueError):
                    signal.pthread_kill(self._thread.ident, WATCHDOG_SIGNAL)
            self._thread.join(1.0)

    def _run(self) -> None:
        leave_loop_core(normal_priority=False)   # the safety net keeps the loop's priority
        if self.kernel_timer:
            try:
                signal.pthread_sigmask(signal.SIG_BLOCK, {WATCHDOG_SIGNAL})
                timer = _KernelTimer(threading.get_native_id(), WATCHDOG_SIGNAL)
            except (OSError, AttributeError, ValueError):   # no such timer here: look instead
                self.kernel_timer = False
            else:
                if self._armed:
                    timer.arm(self.timeout)
                self._timer = timer
        self._ready.set()
        try:
            while not self._stop.is_set():
                if self._timer is not None and not self.fired:
                    signal.sigwait({WATCHDOG_SIGNAL})      # a stall, or stop()
                elif self._stop.wait(self.period if self.fired else self.period / 2):
                    break
                if self._stop.is_set():
                    break
                self._look()
        finally:
            if self._timer is not None:
                self._timer.delete()

    def _look(self) -> None:
        if not self._armed:
            return
        stalled = self.clock() - self._last
        if stalled <= self.timeout and not self.fired:
            if self._timer is not None:   # fed just as it fired: wait out the rest
                self._timer.arm(self.timeout - stalled + 1e-4)
            return
        if not self.fired:
            self.fired = True
            self.reason = (f"watchdog: the loop did not finish a tick for "
                           f"{stalled * 1e3:.1f} ms (timeout {self.timeout * 1e3:g} ms)")
        try:
            self.on_stall(self.reason)
        except BaseException as e:  # noqa: BLE001 (kept for the loop to report)
            self.error = e
