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
    from cdmtool.io.config import Config
    from cdmtool.params import iter_params

    for name, _, _ in iter_params(Config()):
        assert f"`{name}`" in DOCS, f"config key {name} is not in the README or docs/"
