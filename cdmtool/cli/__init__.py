"""The command line: one module per command group (parse, call, print); errors become exit
codes in main.py."""


def entry() -> None:
    """The ``cdmtool`` process (its console script and ``python -m cdmtool``): the stop
    signals are noted from its first statement, before the CLI's imports, in which a Ctrl-C
    gave a traceback or killed the process; one noted there ends it with 130 before any
    command begins."""
    import sys

    from cdmtool import interrupts

    interrupts.install()
    from cdmtool.cli.main import main as run

    if interrupts.noted():
        interrupts.ignore_from_now()
        sys.stderr.write(f"error: interrupted by {interrupts.noted()}\n")
        sys.exit(130)
    run()
