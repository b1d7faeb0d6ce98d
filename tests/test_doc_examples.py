"""Every `cdmtool …` example in the code blocks of README.md and docs/*.md runs as written.

Each file's examples run in a folder of their own, in the order the file gives them, so that a
later example reads what an earlier one wrote (the README's workflow: plan → sim run → stream →
analyze → report). Files an example names but no earlier example writes (a run log of the
arm, a candump log, a job file) are made first from the repository's own (`_given`). A
`stream` runs in a process of its own, as a user runs it, with `configs/emulated-arm.toml`
unless it names a config (the built-in 20 ms limits are the arm's; an emulated arm on a shared
machine needs the file's). An example exits 0, or the code its comment documents ("exit 1
outside"). In a ```console block the lines after a `$ cdmtool …` command are what it printed:
each of them (a `…` stands for lines left out) must be a line of the command's real output.

Examples that cannot run here are listed in `NOT_RUN` with the reason; the list may name only
examples the text holds, so it cannot outlive them.
"""

from __future__ import annotations

import glob
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
CDMTOOL = [str(Path(sys.executable).parent / "cdmtool")]

#: examples that are not run, and why (the command as the text gives it, without its comment)
NOT_RUN = {
    "cdmtool stream move.csv --interface socketcan --channel can0,can1,can2":
        "drives the real arm where one is connected",
    "cdmtool stream move.csv --interface socketcand --host 127.0.0.1 --port 29536":
        "needs a `sim serve` (or the arm's socketcand daemon) on port 29536",
    "cdmtool sim serve": "serves until Ctrl-C, on a fixed port (tests/test_cli_sim_serve.py)",
    "cdmtool sim serve --port 29600 --load-g 100 --on-command-loss zero":
        "serves until Ctrl-C, on a fixed port (tests/test_cli_sim_serve.py)",
    "cdmtool sim serve --from-joints 0 20 0 0 0 15 0 0 --seed 3":
        "serves until Ctrl-C, on a fixed port (tests/test_cli_sim_serve.py)",
    # docs/calibration.md's calibration run on the lab's arm, a load hung by hand between its
    # runs: the logs its calibrate example reads are made by `sim run` of the same profile
    # with lab.toml (_given)
    "cdmtool --config lab.toml stream pull.csv -o pull-0g.mcap":
        "drives the lab's arm (lab.toml's buses); pull-0g.mcap is made by `sim run`",
    "cdmtool --config lab.toml stream release.csv": "drives the lab's arm (lab.toml's buses)",
    "cdmtool --config lab.toml stream pull.csv -o pull-100g.mcap":
        "drives the lab's arm with 100 g hung by hand; pull-100g.mcap is made by `sim run`",
}


@dataclass
class Example:
    source: str                     # file:line
    command: str                    # without its comment
    comment: str
    quoted: list[str] = field(default_factory=list)   # the output the text quotes

    @property
    def allowed_codes(self) -> set[int]:
        return {0} | {int(c) for c in re.findall(r"\bexit (\d+)", self.comment)}


def examples(path: Path) -> list[Example]:
    """The `cdmtool …` lines of a Markdown file's code blocks, continuations joined; in a
    ```console block, the lines after a `$ cdmtool …` line are its quoted output."""
    found: list[Example] = []
    fence, console, pending, current = False, False, "", None
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith("```"):
            fence, console, current = not fence, line.strip() == "```console", None
            continue
        if not fence:
            continue
        text = line.strip()
        if pending:
            text, pending = pending + " " + text, ""
        elif console and current is not None and not text.startswith("$ "):
            current.quoted.append(line.rstrip())
            continue
        text = text.removeprefix("$ ")
        if not text.startswith("cdmtool "):
            continue
        if text.endswith("\\"):
            pending = text[:-1].rstrip()
            continue
        command, _, comment = text.partition(" #")
        current = Example(f"{path.name}:{number}", command.strip(), comment.strip())
        found.append(current)
    return found


EXAMPLES = {path.name: examples(path) for path in FILES}


def _given(folder: Path) -> dict[str, Callable[[Path], None]]:
    """How to make each file an example names but no earlier example writes."""
    def copy(source: Path, *extra_suffixes: str):
        def make(target: Path) -> None:
            shutil.copy(source, target)
            for suffix in extra_suffixes:
                shutil.copy(source.with_suffix(suffix), target.with_suffix(suffix))
        return make

    def stiffness(_: Path) -> None:
        if not (folder / "st" / "fig11.png").exists():
            _run_cli(["sim", "stiffness", "-o", "st"])

    def trajectory(log: str):
        def make(target: Path) -> None:
            stiffness(target)
            _run_cli(["log", "export", f"st/{log}", "-o", f"exported-{log}"])
            shutil.copy(folder / f"exported-{log}" / "end_point.csv", target)
        return make

    def calibration_run(load_g: str):
        def make(target: Path) -> None:   # docs/calibration.md's run: the bend, 3 s rests
            _run_cli(["sim", "run", "--to-joints", "0", "4", "0", "0", "0", "4", "0", "0",
                      "--settle-s", "3", "--load-g", load_g, "--no-impedance",
                      "-o", target.name])
        return make

    def lab_config(target: Path) -> None:   # what docs/calibration.md says lab.toml holds
        target.write_text("[control]\nimpedance = false\n\n[stream]\nsettle_s = 3.0\n")

    def pull_in(load_g: str):
        def make(target: Path) -> None:   # the lab's stream of pull.csv, simulated
            _run_cli(["--config", "lab.toml", "sim", "run", "pull.csv", "--settle-s", "3",
                      "--load-g", load_g, "-o", target.name])
        return make

    logs = ROOT / "logs"
    return {
        "move.csv": copy(logs / "example-profile.csv", ".json"),
        "run.mcap": copy(logs / "example-stream.mcap"),
        "logs/run.mcap": copy(logs / "example-stream.mcap"),
        "candump-2026-12-14.log": copy(logs / "example-stream.log"),
        "bench.blf": copy(ROOT / "tests" / "files" / "can" / "run.blf"),
        "many.toml": copy(ROOT / "profiles" / "cases.toml"),
        "jobs.toml": copy(ROOT / "profiles" / "cases.toml"),
        "unloaded.mcap": calibration_run("0"),
        "loaded.mcap": calibration_run("100"),
        "lab.toml": lab_config,
        "pull-0g.mcap": pull_in("0"),
        "pull-100g.mcap": pull_in("100"),
        "out/stiffness/*.mcap": lambda _: _run_cli(["sim", "stiffness", "-o", "out/stiffness"]),
        "st/1-unloaded.mcap": stiffness,
        "st/2-loaded.mcap": stiffness,
        "st/3-impedance.mcap": stiffness,
        "ref.csv": trajectory("1-unloaded.mcap"),
        "loaded.csv": trajectory("2-loaded.mcap"),
    }


def _run_cli(args: list[str]):
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, f"{args}: {result.output}"
    return result


def _run(example: Example) -> tuple[int, str]:
    """Run one example in the current folder as a user types it; its exit code and output."""
    words = shlex.split(example.command)
    stdout_to = None
    if ">" in words:
        at = words.index(">")
        words, stdout_to = words[:at], words[at + 1]
    args: list[str] = []
    for word in words[1:]:
        matches = sorted(glob.glob(word)) if any(c in word for c in "*?[") else []
        args.extend(matches or [word])
    if "stream" in args:
        # the stream takes a core, a priority and signal handlers of its own: it runs as a
        # user runs it, in a process of its own, with the emulated arm's allowances where the
        # example gives no config (on a shared machine the built-in 20 ms watchdog stops runs)
        env = dict(os.environ)
        env.setdefault("CDMTOOL_CONFIG", str(ROOT / "configs" / "emulated-arm.toml"))
        done = subprocess.run(CDMTOOL + args, capture_output=True, text=True, check=False,
                              timeout=600, env=env)
        code, out, err = done.returncode, done.stdout, done.stderr
    else:
        result = CliRunner().invoke(cli, args)
        if result.exception and not isinstance(result.exception, SystemExit):
            raise result.exception
        code, out, err = result.exit_code, result.stdout, result.stderr
    if stdout_to:
        Path(stdout_to).write_text(out, encoding="utf-8")
    return code, out + err


OUTPUT_OPTIONS = {"-o", "--output", "--output-dir", "--log", "--plot", "--candump", ">"}


def _prepare(example: Example, folder: Path) -> None:
    """Make the input files the example names that are not there yet (never its outputs)."""
    given = _given(folder)
    words = shlex.split(example.command)
    for before, word in zip(["cdmtool", *words], words):
        if word in given and before not in OUTPUT_OPTIONS and not (folder / word).exists():
            (folder / word).parent.mkdir(parents=True, exist_ok=True)
            given[word](folder / word)


@pytest.fixture(scope="module")
def workspaces(tmp_path_factory):
    """One folder per documentation file, with the repository's configs and job files."""
    made = {}

    def folder(name: str) -> Path:
        if name not in made:
            path = tmp_path_factory.mktemp(name.replace(".", "_"))
            for shared in ("configs", "profiles"):
                (path / shared).symlink_to(ROOT / shared)
            made[name] = path
        return made[name]
    return folder


def test_the_not_run_list_names_only_examples_the_text_holds():
    commands = {e.command for found in EXAMPLES.values() for e in found}
    assert set(NOT_RUN) <= commands, set(NOT_RUN) - commands


def _subcommand(command: str) -> str:
    """`plan move`, `stream`, … of an example, after the global options."""
    words = shlex.split(command)[1:]
    while words and words[0].startswith("--"):
        words = words[2:] if words[0] == "--config" else words[1:]
    groups = ("plan", "sim", "log", "analyze", "config")
    return " ".join(words[:2] if words and words[0] in groups else words[:1])


def test_the_readme_has_a_worked_example_with_output_per_workflow_step():
    steps = iter(["plan move", "sim run", "stream", "analyze velocity", "analyze report"])
    quoted = [_subcommand(e.command) for e in EXAMPLES["README.md"] if e.quoted]
    assert all(step in quoted for step in steps), quoted   # in this order, others between
    assert "calibrate: see docs/calibration.md" in (ROOT / "README.md").read_text()


@pytest.mark.parametrize("name", [p.name for p in FILES if EXAMPLES[p.name]])
def test_every_example_runs_and_prints_what_the_text_quotes(name, workspaces, monkeypatch):
    folder = workspaces(name)
    monkeypatch.chdir(folder)
    monkeypatch.setenv("COLUMNS", "200")
    os.makedirs("logs", exist_ok=True)
    failures = []   # every example is run, and every failure reported at once
    for example in EXAMPLES[name]:
        if example.command in NOT_RUN:
            continue
        _prepare(example, folder)
        code, output = _run(example)
        if code not in example.allowed_codes:
            failures.append(f"{example.source}: `{example.command}` exited {code}:\n{output}")
            continue
        lines = {line.rstrip() for line in output.splitlines()}
        missing = [q for q in example.quoted if q.strip() not in ("", "…") and q not in lines]
        if missing:
            failures.append(f"{example.source}: `{example.command}` did not print "
                            f"{missing}:\n{output}")
    assert not failures, "\n\n".join(failures)
