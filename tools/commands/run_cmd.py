"""Run the on-board localization loop (the same as `python -m onboard`)."""

from onboard.runtime.launcher import add_arguments, run

__all__ = ["add_arguments", "run"]  # the subcommand interface tools/cli.py expects
