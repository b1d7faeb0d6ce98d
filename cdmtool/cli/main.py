"""The ``cdmtool`` command: one click group, subcommands loaded on demand, errors in one place.

Every error a user can cause ends with one line ``error: …`` on stderr and the exit code of
its class (cdmtool.errors.EXIT_CODES, listed in the README); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

import click

from cdmtool import __version__
from cdmtool.cli.common import App
from cdmtool.errors import CdmError

#: subcommand name → "module:attribute"; imported only when used, so --help stays fast
SUBCOMMANDS = {
    "config": "cdmtool.cli.config_cmd:config_group",
    "plan": "cdmtool.cli.plan:plan_group",
    "sim": "cdmtool.cli.sim:sim_group",
}

EPILOG = """\b
Examples:
  cdmtool plan move -d 10,-5,2.5 --compare ruckig,jacobian --plot fig5.png
  cdmtool plan batch profiles/cases.toml -o out/cases
  cdmtool config show

Exit codes: 0 ok, 2 usage, 3 invalid input, 4 config, 5 file, 6 model, 130 interrupted."""


class CdmGroup(click.Group):
    """A group that loads its subcommands lazily and turns user errors into one line."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(SUBCOMMANDS))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in SUBCOMMANDS:
            module, attr = SUBCOMMANDS[name].split(":")
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        args = list(sys.argv[1:] if args is None else args)
        debug = "--debug" in args[: args.index("--")] if "--" in args else "--debug" in args
        try:
            rv = super().main(args=args, prog_name=prog_name or "cdmtool",
                              complete_var=complete_var, standalone_mode=False, **extra)
        except CdmError as e:
            if debug:
                raise
            _fail(str(e), e.exit_code)
        except click.UsageError as e:
            if debug:
                raise
            if e.ctx is not None:
                click.echo(e.ctx.get_usage(), err=True)
                click.echo(f"Try '{e.ctx.command_path} --help' for help.", err=True)
            _fail(e.format_message(), e.exit_code)
        except click.ClickException as e:
            if debug:
                raise
            _fail(e.format_message(), e.exit_code)
        except (KeyboardInterrupt, click.exceptions.Abort):
            _fail("interrupted", 130)
        except BrokenPipeError:
            # stdout closed early (e.g. `| head`): not an error of ours
            sys.stderr.close()
            sys.exit(0)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


def _fail(message: str, code: int) -> None:
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


@click.group(cls=CdmGroup, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="cdmtool")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), metavar="FILE",
              envvar="CDMTOOL_CONFIG",
              help="TOML file overriding the built-in defaults (the lab's prototype); "
                   "see `cdmtool config show`. Also $CDMTOOL_CONFIG.")
@click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
@click.pass_context
def cli(ctx: click.Context, config_path: str | None, debug: bool) -> None:
    """Plan, stream, simulate and analyze the drive-cable motions of a variable-stiffness
    cable-driven manipulator (4 universal modules, 8 joints, 12 cables on RM2006/C610)."""
    ctx.obj = App(config_path=config_path, debug=debug)


def main() -> None:
    from cdmtool.runtime.memory import keep_freed_memory

    keep_freed_memory()
    cli.main(prog_name="cdmtool")
