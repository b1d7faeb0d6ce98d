"""The command line: one module per command group (parse, call, print); errors become exit
codes in main.py."""
