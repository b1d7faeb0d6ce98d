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

    def wait_listening(self, timeout: float) -> int:
        assert self._ready.wait(timeout) and self.port, "".join(self.lines)
        return self.port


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
