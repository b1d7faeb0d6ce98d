"""``cdmtool config``: the effective configuration."""

from __future__ import annotations

import click

from cdmtool.cli.common import App, OnceOnlyGroup, emit_json, pass_app
from cdmtool.cli.options import json_option


@click.group("config", cls=OnceOnlyGroup)
def config_group() -> None:
    """Show the configuration (built-in defaults, updated by --config FILE)."""


@config_group.command("show")
@json_option
@pass_app
def show(app: App, as_json: bool) -> None:
    """Print the effective configuration as documented TOML (or JSON).

    Every key has a comment with its meaning and unit. Save the output, keep the keys you
    change, and pass the file with `cdmtool --config FILE`.

    \b
    Examples:
      cdmtool config show > lab.toml
      cdmtool --config lab.toml config show --json
    """
    from cdmtool.config import to_dict, to_toml

    config = app.config
    if as_json:
        emit_json(to_dict(config))
    else:
        source = app.config_path or "built-in defaults"
        click.echo(f"# cdmtool configuration ({source})\n")
        click.echo(to_toml(config))
