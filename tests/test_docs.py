"""The README and docs/ document the CLI as it is: every command and option, and the exit codes.

The README is what a newcomer reads first; the reference lives in docs/*.md. The checks of
commands, options, config keys and exit codes read both together.
"""

import re
from pathlib import Path

import click
import pytest

from cdmtool.cli.main import cli
from cdmtool.errors import EXIT_CODES

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
DOCS = "\n".join([README] + [p.read_text(encoding="utf-8")
                             for p in sorted((ROOT / "docs").glob("*.md"))])


def _commands(group: click.Group, ctx: click.Context, path: str = "cdmtool"):
    for name in group.list_commands(ctx):
        command = group.get_command(ctx, name)
        yield f"{path} {name}", command
        if isinstance(command, click.Group):
            yield from _commands(command, ctx, f"{path} {name}")


CTX = click.Context(cli)
COMMANDS = [(p, c) for p, c in _commands(cli, CTX) if not isinstance(c, click.Group)]


def test_the_quick_start_is_make_demo_and_make_test():
    quick = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    assert re.findall(r"^make \w+$", quick, flags=re.M) == ["make demo", "make test"]


@pytest.mark.parametrize("path,command", COMMANDS, ids=[p for p, _ in COMMANDS])
def test_every_command_and_option_is_documented(path, command):
    assert f"`{path}" in DOCS, f"{path} is not in the README or docs/"
    for param in command.params:
        if isinstance(param, click.Option):
            for opt in param.opts:
                if opt.startswith("--") and opt != "--help":
                    assert opt in DOCS, f"{path} {opt} is not in the README or docs/"


def test_the_exit_codes_table_matches_the_code():
    section = re.split(r"^#+ .*[Ee]xit codes.*$", DOCS, maxsplit=1, flags=re.M)[1]
    section = re.split(r"^#+ ", section, maxsplit=1, flags=re.M)[0]
    rows = dict(re.findall(r"^\| (\d+) \| (.+?) \|$", section, flags=re.M))
    assert {int(k) for k in rows} == set(EXIT_CODES)


def test_every_config_key_is_in_the_readme():
    from cdmtool.config import Config
    from cdmtool.params import iter_params

    for name, _, _ in iter_params(Config()):
        assert f"`{name}`" in DOCS, f"config key {name} is not in the README or docs/"


@pytest.mark.parametrize("page", ["README.md"] + [f"docs/{p.name}" for p in
                                                  sorted((ROOT / "docs").glob("*.md"))])
def test_every_link_to_a_file_of_the_project_leads_to_one(page):
    """A newcomer follows the README's and the docs' links: none leads nowhere."""
    text = (ROOT / page).read_text(encoding="utf-8")
    folder = (ROOT / page).parent
    broken = [target for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
              if "://" not in target and not target.startswith("mailto:")
              and not (folder / target).exists()]
    assert not broken, f"{page} links to what is not there: {broken}"


def test_the_fault_campaign_figures_quoted_are_those_its_bench_wrote():
    """The README and docs/safety.md quote bench/RESULTS-faults.md, which
    bench/bench_faults.py writes itself."""
    results = (ROOT / "bench" / "RESULTS-faults.md").read_text(encoding="utf-8")
    met, runs, readable, logs = re.search(
        r"runs within 3 ticks \(SIGKILL: \d+ periods\): (\d+) of (\d+); logs readable with "
        r"the reason: (\d+) of (\d+)\.", results).groups()
    readme = " ".join(README.split())
    assert f"{met} of {runs} runs reached zero current within the goal and {readable} of " \
           f"{logs} logs read back" in readme
    safety = " ".join((ROOT / "docs" / "safety.md").read_text(encoding="utf-8").split())
    assert f"{met} of {runs} runs met their goal and {readable} of {logs} logs read back" in \
        safety
