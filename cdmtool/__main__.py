from cdmtool.cli import entry

entry()
