"""Ctrl-C and SIGTERM: the handler notes the signal, the code acts on it where it is safe.

A Python signal handler runs between two bytecodes of the main thread, wherever that thread
is — inside a callback from C too (numba loading its cache calls back through ctypes), where an
exception raised by the handler can crash the process (DESIGN, Signals). So the handlers
:func:`noting` installs only note the signal (its name, and an :class:`threading.Event` that a
wait can wake on); the code looks at the note at its safe points — the loop's tick, between
chunks of a simulation, between the pre-flight's steps, between the moves of a batch, before a
file is written — and there raises :class:`Interrupted` (:func:`check`), in its own Python code.
Everything then ends as a Ctrl-C did before: the same cleanup, the safe stop, exit 130
(docs/signals.md).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

#: the signals that end a command early, as Ctrl-C does
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """Raised at a safe point after a stop signal was noted: a KeyboardInterrupt (every
    cleanup of Ctrl-C runs), carrying the signal's name."""

    def __init__(self, signal_name: str = "SIGINT"):
        super().__init__(signal_name)
        self.signal_name = signal_name

    def __str__(self) -> str:
        return f"interrupted by {self.signal_name}"


class StopNote:
    """Which stop signal came first (``signal_name``, "" while none did), how many came
    (``count``: a stream's soft stop gives way to a second one), and an event set with it: one
    attribute to look at on a 1 kHz tick, an event for a wait to wake on; ``holds``: how many
    :func:`held` blocks are open (no safe point acts within one)."""

    __slots__ = ("signal_name", "count", "event", "holds")

    def __init__(self) -> None:
        self.signal_name = ""
        self.count = 0
        self.event = threading.Event()
        self.holds = 0

    def note(self, signum: int, frame: object = None) -> None:
        """The handler: note the first signal's name, count it, set the event; nothing else
        (no raise, no I/O, no lock)."""
        if not self.signal_name:
            self.signal_name = signal.Signals(signum).name
        self.count += 1
        self.event.set()

    def clear(self) -> None:
        self.signal_name = ""
        self.count = 0
        self.event.clear()


#: the process's note (the handlers of :func:`noting` write it)
NOTE = StopNote()


def noted() -> str:
    """The name of the stop signal noted ("" if none)."""
    return NOTE.signal_name


def check() -> None:
    """A safe point: raise :class:`Interrupted` if a stop signal was noted (not within
    :func:`held`)."""
    if NOTE.signal_name and not NOTE.holds:
        raise Interrupted(NOTE.signal_name)


def wait(seconds: float) -> None:
    """Sleep ``seconds``, or less if a stop signal comes (then :class:`Interrupted`)."""
    if NOTE.event.wait(seconds):
        check()


def install() -> dict:
    """From now on SIGINT and SIGTERM are noted, never raised (a signal ignored stays ignored):
    what ``cdmtool`` does first, for the whole life of its process. The handlers it replaced.
    Main thread only (elsewhere nothing changes)."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in STOP_SIGNALS:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                previous[signum] = signal.signal(signum, NOTE.note)
    return previous


def ignore_from_now() -> None:
    """Ignore SIGINT and SIGTERM from now on: for a process whose result is set, at the end of
    its main function. Python's finalization gives every signal with a Python handler back its
    default action (death by the signal) while it still tears down for tens of milliseconds; an
    ignored signal stays ignored through it."""
    if threading.current_thread() is threading.main_thread():
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)


def installed() -> bool:
    """Whether the stop signals are noted (:func:`install`)."""
    return any(signal.getsignal(s) == NOTE.note for s in STOP_SIGNALS)


@contextlib.contextmanager
def noting() -> Iterator[StopNote]:
    """:func:`install` within the block (a process that embeds cdmtool; the tests): the note
    is cleared before and after it, and the handlers before it are restored."""
    NOTE.clear()
    previous = install()
    try:
        yield NOTE
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        NOTE.clear()


@contextlib.contextmanager
def held() -> Iterator[None]:
    """For what must finish once begun (renames that must all happen or none, the safe stop of
    a run and its log's close): within the block no safe point acts on a stop signal; after it
    the next one does. Where the signals are not noted (cdmtool used as a library, Python's own
    handler raising KeyboardInterrupt), they are held back by note-only handlers for the block
    and delivered when it ends — whichever of the process's threads the OS hands them to (a
    blocked signal mask would hold them for one thread only)."""
    NOTE.holds += 1
    caught: list[int] = []
    previous = {}
    if threading.current_thread() is threading.main_thread() and not installed():
        for signum in STOP_SIGNALS:
            if signal.getsignal(signum) is not signal.SIG_IGN:
                previous[signum] = signal.signal(signum, lambda s, f: caught.append(s))
    try:
        yield
    finally:
        NOTE.holds -= 1
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if caught:
            signal.raise_signal(caught[0])


@contextlib.contextmanager
def blocked_for_children() -> Iterator[None]:
    """Block SIGINT and SIGTERM in the calling thread within the block: a child process started
    within it begins with them blocked (the mask is inherited through fork and exec), so that a
    Ctrl-C to the terminal's process group cannot kill it before it has set its own handling
    (:func:`unblock_ignored`). Signals sent meanwhile wait, and are noted after the block."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def unblock_ignored() -> None:
    """In a child started within :func:`blocked_for_children` that leaves the stop to its
    parent: ignore SIGINT and SIGTERM, then unblock them (one sent meanwhile is dropped)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
