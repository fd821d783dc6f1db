"""Run the on-board localization loop (the same as `python -m onboard`)."""

from onboard.launcher import HELP, add_arguments, run  # noqa: F401  (the subcommand interface)
