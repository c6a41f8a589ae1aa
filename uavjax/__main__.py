"""`python -m uavjax ...` is the `uavjax` command."""

from .app.cli import main

main()
