"""`cdmtool sim serve` in a process of its own, for the end-to-end tests: started on a free
port, waited for by the line that names its port (never by a sleep), stopped by SIGTERM."""

from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

CDM = [sys.executable, "-c", "from cdmtool.cli.main import main; main()"]
LISTENING = re.compile(r"listening on 127\.0\.0\.1:(\d+)")


class Served:
    """A running `sim serve`: its ``port``, the ``lines`` it wrote on stderr so far and, once
    it has stopped, its stdout (``out``)."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process, self.lines, self.port, self.out = process, [], 0, ""
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stderr:
            self.lines.append(line)
            found = LISTENING.search(line)
            if found and not self.port:
                self.port = int(found[1])
                self._ready.set()
        self._ready.set()   # it ended without listening

    def worst_tick_late_ms(self) -> float:
        """How late the emulated arm's worst tick ended (ms), from its closing lines."""
        worst = re.search(r"its worst tick ([\d.]+) ms late", self.out)
        assert worst, "".join(self.lines)
        return float(worst[1])

    def wait_listening(self, timeout: float) -> int:
        assert self._ready.wait(timeout) and self.port, "".join(self.lines)
        return self.port


#: A run the machine held up, to be run again (by the end-to-end tests), on measured evidence
#: only — the run's own numbers, never its stop reason alone:
#: - more than HELD_UP of its deadline misses came after a wait begun on time (the OS or the
#:   machine held the loop, not its work: ``held_misses``). This VM now and then holds a core
#:   for ~0.6 ms every 4 ms for ~0.2 s (a bare C loop reading the clock on an idle core sees it
#:   too); a stream caught in it (34 held misses) tracked its deceleration 0.24 mm/s worse than
#:   `sim run`, which no machine holds. A quiet run has 0–3;
#: - the emulated arm's worst tick ended more than EMULATOR_HELD_MS late (its frames held that
#:   long, then sent at once; 5–9 ms in a quiet run, 28–133 ms seen);
#: - a tick of the loop started more than LOOP_HELD_MS after its deadline (``late_us_worst``;
#:   the loop's own work is ~0.1 ms a tick: that long is the machine's);
#: - more than HELD_UP deadlines skipped (a skipped deadline held the loop over a period).
#: A stop on lost feedback or on the watchdog is retried only with such evidence beside it (a
#: held emulator or loop is what makes one); without it, it fails like any other stop.
HELD_UP = 10
EMULATOR_HELD_MS = 20.0
LOOP_HELD_MS = 20.0


def held_evidence(stream: dict, emulator_late_ms: float) -> list[str]:
    """What the run measured that says the machine held it up ([] if nothing did)."""
    evidence = []
    if stream["held_misses"] > HELD_UP:
        evidence.append(f"{stream['held_misses']} deadline misses after a wait begun on time "
                        f"(more than {HELD_UP})")
    if emulator_late_ms > EMULATOR_HELD_MS:
        evidence.append(f"the emulated arm's worst tick {emulator_late_ms:.1f} ms late (more "
                        f"than {EMULATOR_HELD_MS:g})")
    skipped = stream["skipped_ticks"] + stream.get("tare_skipped_ticks", 0)
    if skipped > HELD_UP:
        evidence.append(f"{skipped} deadlines skipped, the tare's too (more than {HELD_UP})")
    if stream["late_us_worst"] > LOOP_HELD_MS * 1e3:
        evidence.append(f"a tick started {stream['late_us_worst'] / 1e3:.1f} ms late (more "
                        f"than {LOOP_HELD_MS:g})")
    return evidence


@contextlib.contextmanager
def served(config: Path, *args: str, cwd: Path, timeout: float = 60,
           stop_timeout: float = 30) -> Iterator[Served]:
    """`cdmtool --config CONFIG sim serve --port 0 ARGS…`, listening, for the block."""
    process = subprocess.Popen(CDM + ["--config", str(config), "sim", "serve", "--port", "0",
                                      *args], cwd=cwd, stderr=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    server = Served(process)
    try:
        server.wait_listening(timeout)
        yield server
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(stop_timeout)
        server.out = process.stdout.read()
