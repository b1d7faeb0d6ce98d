from cdmtool.cli.main import main

main()
