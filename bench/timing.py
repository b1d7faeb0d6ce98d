"""What the benchmark scripts share: the median wall time of repeated calls, and RESULTS.md.

``bench/RESULTS.md`` is written by the scripts, never by hand: each script's last call is
``record_results(main)``, which runs ``main`` with its stdout both printed and kept, and then
replaces that script's own section of RESULTS.md (between ``<!-- begin NAME -->`` and
``<!-- end NAME -->``) with what it printed, the date, its arguments and the machine's facts.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import io
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")

# every command a bench starts runs as an installed tool does, its modules' bytecode cached: in
# a shell with PYTHONDONTWRITEBYTECODE set, a module no earlier run cached (the run log's
# writer, imported only by a run with a log) would be compiled again at every start (10-15 ms)
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

PREAMBLE = """\
# Benchmark results

Written by the scripts of `bench/` (`bench/timing.py`, `record_results`): each run of a script
replaces its own section below with what it printed, the date, its arguments and the machine.
Do not edit the figures by hand; run the script again. What each script measures, and the
goals, are in [docs/architecture.md](../docs/architecture.md#benchmarks). Earlier figures are
in git's history of this file and of README.md.
"""


def median_time(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``repeat`` calls of ``fn`` (s)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _revision() -> str:
    """", commit ABC1234" of the checkout the figures come from, "-dirty" when a file other
    than the results files (which an earlier bench run of the same sitting writes) differs
    from it; "" outside a git checkout."""
    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(RESULTS.parent), *args], capture_output=True,
                              text=True, check=False)

    commit = git("rev-parse", "--short", "HEAD")
    if commit.returncode != 0:
        return ""
    changed = git("status", "--porcelain", "--untracked-files=no", "--", ":(top)",
                  ":(top,exclude)bench/RESULTS*.md")
    dirty = "-dirty" if changed.returncode != 0 or changed.stdout.strip() else ""
    return f", commit {commit.stdout.strip()}{dirty}"


def machine_facts() -> str:
    """One line on what ran the benchmark: CPU, cores, memory, load, Python, commit."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    memory = ""
    with contextlib.suppress(OSError, ValueError, IndexError):
        kb = int(Path("/proc/meminfo").read_text().split("MemTotal:", 1)[1].split()[0])
        memory = f", {kb / 2**20:.1f} GiB"
    load = ", load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()) \
        if hasattr(os, "getloadavg") else ""
    revision = _revision()
    return (f"{platform.system()} {platform.machine()}, {cpu}, {os.cpu_count()} cores"
            f"{memory}{load}; Python {platform.python_version()}{revision}")


def section(name: str, output: str, argv: list[str], when: datetime.datetime,
            machine: str) -> str:
    """The RESULTS.md section of script ``name``: its run, the machine, and what it printed."""
    command = " ".join(["bench/" + name + ".py", *argv])
    return (f"<!-- begin {name} -->\n## `{name}.py`\n\n"
            f"`{command}`, {when:%Y-%m-%d %H:%M} UTC ({(machine)})\n\n"
            f"```\n{output.rstrip()}\n```\n<!-- end {name} -->\n")


def replace_section(document: str, name: str, new_section: str) -> str:
    """``document`` with script ``name``'s section replaced by ``new_section`` (or added).

    The other scripts' sections and the text around them are kept as they are; a new section
    goes among the others in the order of the scripts' names.
    """
    if not document.strip():
        document = PREAMBLE
    pattern = re.compile(rf"<!-- begin {re.escape(name)} -->\n.*?<!-- end {re.escape(name)} "
                         r"-->\n", re.S)
    if pattern.search(document):
        return pattern.sub(lambda _: new_section, document, count=1)
    later = [m for m in re.finditer(r"^<!-- begin (\S+) -->$", document, re.M)
             if m.group(1) > name]
    if later:
        at = later[0].start()
        return document[:at] + new_section + "\n" + document[at:]
    return document.rstrip("\n") + "\n\n" + new_section


def write_results(name: str, output: str, argv: list[str]) -> None:
    """Replace script ``name``'s section of bench/RESULTS.md (atomically, one writer at once)."""
    new = section(name, output, argv, datetime.datetime.now(datetime.timezone.utc),
                  machine_facts())
    with open(RESULTS.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = RESULTS.read_text(encoding="utf-8") if RESULTS.exists() else ""
        part = RESULTS.with_name(f".{RESULTS.name}.{os.getpid()}.part")
        part.write_text(replace_section(old, name, new), encoding="utf-8")
        os.replace(part, RESULTS)


class _Tee(io.TextIOBase):
    """Writes to the terminal and keeps a copy."""

    def __init__(self, out):
        self.out, self.kept = out, io.StringIO()

    def write(self, text: str) -> int:
        self.kept.write(text)
        return self.out.write(text)

    def flush(self) -> None:
        self.out.flush()


def record_results(main: Callable[[], int | None]) -> int | None:
    """Run a bench script's ``main``, printing as usual, then record what it printed.

    A run that fails (an exception, a non-zero return) records nothing. Returns ``main``'s
    result, for ``sys.exit``.
    """
    name = Path(sys.modules[main.__module__].__file__).stem
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        result = main()
    if not result:
        write_results(name, tee.kept.getvalue(), sys.argv[1:])
        print(f"(recorded in {RESULTS.relative_to(RESULTS.parent.parent)})")
    return result
