"""The ``cdmtool`` command: one click group, subcommands loaded on demand, errors in one place.

Every error a user can cause ends with one line ``error: …`` on stderr and the exit code of
its class (cdmtool.errors.EXIT_CODES, listed in docs/exit-codes.md); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import os
import sys
import traceback
from collections.abc import Iterator
from typing import Any

import click

from cdmtool import __version__, interrupts
from cdmtool.cli.common import App, OnceOnly
from cdmtool.errors import EXIT_CODE_WORDS, CdmError
from cdmtool.interrupts import Interrupted

#: subcommand name → "module:attribute"; imported only when used, so --help stays fast
SUBCOMMANDS = {
    "analyze": "cdmtool.cli.analyze:analyze_group",
    "config": "cdmtool.cli.config_cmd:config_group",
    "log": "cdmtool.cli.log:log_group",
    "plan": "cdmtool.cli.plan:plan_group",
    "sim": "cdmtool.cli.sim:sim_group",
    "stream": "cdmtool.cli.stream:stream_command",
}

EPILOG = """\b
Examples:
  cdmtool plan move -d 10,-5,2.5 --compare ruckig,jacobian --plot fig5.png
  cdmtool plan batch profiles/cases.toml -o out/cases
  cdmtool config show

Exit codes: """ + ", ".join(f"{code} {words}" for code, words in EXIT_CODE_WORDS.items()) + "."


#: the group's own options, which go before the subcommand
GLOBAL_OPTIONS = ("--config", "--debug", "--version")


class _ClosedPipe(Exception):
    """stdout was closed by its reader (``| head``); carried past click's own EPIPE handling,
    which would exit 1."""


@contextlib.contextmanager
def _closed_pipe_carried() -> Iterator[None]:
    try:
        yield
    except OSError as e:
        if isinstance(e, BrokenPipeError) or e.errno == errno.EPIPE:
            raise _ClosedPipe from e
        raise


class CdmGroup(OnceOnly, click.Group):
    """A group that loads its subcommands lazily and turns user errors into one line."""

    #: whether --debug was given (set while parsing the group's options)
    debug = False

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(SUBCOMMANDS))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in SUBCOMMANDS:
            module, attr = SUBCOMMANDS[name].split(":")
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def make_context(self, *args: Any, **kwargs: Any) -> click.Context:
        with _closed_pipe_carried():  # --help and --version print while parsing
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx: click.Context) -> Any:
        with _closed_pipe_carried():
            rv = super().invoke(ctx)
            sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
            return rv

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        args = list(sys.argv[1:] if args is None else args)
        CdmGroup.debug = False
        try:
            rv = super().main(args=args, prog_name=prog_name or "cdmtool",
                              complete_var=complete_var, standalone_mode=False, **extra)
        except CdmError as e:
            from cdmtool.config import full_config_keys

            _fail(full_config_keys(str(e)), e.exit_code)
        except click.exceptions.NoArgsIsHelpError as e:
            # `cdmtool plan` alone: its help, as click prints it, not as an error message
            click.echo(e.ctx.get_help(), err=True)
            sys.exit(e.exit_code)
        except click.UsageError as e:
            if e.ctx is not None:
                click.echo(e.ctx.get_usage(), err=True)
                click.echo(f"Try '{e.ctx.command_path} --help' for help.", err=True)
            hint = _global_option_hint(e)
            _fail(e.format_message().rstrip(".") + hint if hint else e.format_message(),
                  e.exit_code)
        except click.ClickException as e:
            _fail(e.format_message(), e.exit_code)
        except (KeyboardInterrupt, click.exceptions.Abort) as e:
            # a stop signal acted on at a safe point names itself ("interrupted by SIGTERM");
            # click turns a KeyboardInterrupt into Abort, the interrupt its cause
            cause = e if isinstance(e, Interrupted) else e.__cause__
            _fail(str(cause) if isinstance(cause, Interrupted) else "interrupted", 130)
        except _ClosedPipe:
            # stdout closed early (e.g. `| head`): not an error; later writes go nowhere
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            sys.exit(0)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


def _global_option_hint(error: click.UsageError) -> str:
    """Where a global option given after the subcommand belongs."""
    name = getattr(error, "option_name", None)
    if not isinstance(error, click.NoSuchOption) or name not in GLOBAL_OPTIONS:
        return ""
    where = error.ctx.command_path.split(" ", 1)[1:] if error.ctx is not None else []
    return f" ({name} goes before the command: cdmtool {' '.join([name, *where])} …)"


def _fail(message: str, code: int) -> None:
    """One line ``error: …`` and the exit code of its class; with --debug the traceback of the
    error first (the exit code is the same with or without it)."""
    if CdmGroup.debug:
        traceback.print_exc()
    click.echo(f"error: {message}", err=True)
    sys.exit(code)


def _set_debug(ctx: click.Context, param: click.Parameter, value: bool) -> bool:
    CdmGroup.debug = bool(value)
    return value


@click.group(cls=CdmGroup, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="cdmtool")
@click.option("--config", "config_path", type=click.Path(), metavar="FILE",
              envvar="CDMTOOL_CONFIG",
              help="TOML file overriding the built-in defaults (the lab's prototype); "
                   "see `cdmtool config show`. Also $CDMTOOL_CONFIG.")
@click.option("--debug", is_flag=True, is_eager=True, callback=_set_debug,
              help="Show the full traceback of an error (the exit code stays the same).")
@click.pass_context
def cli(ctx: click.Context, config_path: str | None, debug: bool) -> None:
    """Plan, stream, simulate and analyze the drive-cable motions of a variable-stiffness
    cable-driven manipulator (4 universal modules, 8 joints, 12 cables on RM2006/C610)."""
    ctx.obj = App(config_path=config_path, debug=debug)


def main() -> None:
    """The ``cdmtool`` process: Ctrl-C and SIGTERM are noted from here to its end, never
    raised (:mod:`cdmtool.interrupts`); each command acts on them at its safe points and ends
    with exit 130, or with its own result if it had finished."""
    interrupts.install()
    from cdmtool.runtime.memory import keep_freed_memory

    keep_freed_memory()
    try:
        cli.main(prog_name="cdmtool")
    except SystemExit as e:
        if interrupts.noted() and e.code != 130:
            click.echo(f"note: {interrupts.noted()} came after the command's last safe "
                       "point; it finished (its exit code stands)", err=True)
        raise
    finally:
        # the result is set: a signal from here on has nothing left to stop (and Python's
        # finalization would make it the process's death)
        interrupts.ignore_from_now()
