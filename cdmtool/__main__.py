from cdmtool.cli.main import main

try:
    main()
finally:
    # CPython (3.11) remembers a KeyboardInterrupt raised inside an exec() of a string (the
    # code dataclasses, namedtuple and numba generate on a lazy import) even when it was
    # caught, and `python -m` then ends the process by SIGINT instead of main()'s exit 130.
    # Each exec() of a string forgets it when it starts: this one does.
    exec("pass")  # noqa: S102
