"""The one help layout of every `legged-mcl` command: descriptions as written (their
line breaks kept: a path such as /opt/legged-mcl is never broken at its hyphen), and
each option's default where it has one worth saying."""

import argparse


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    def _get_help_string(self, action):
        text = action.help or ""
        if (action.default in (None, False, argparse.SUPPRESS) or action.required or "default" in text
                or not action.option_strings or isinstance(action.default, (list, tuple)) and not action.default):
            return text
        return f"{text} (default: %(default)s)"
