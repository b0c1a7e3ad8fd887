"""Run the command-line tool as ``python -m predyn``."""

from predyn.cli import main

raise SystemExit(main())
