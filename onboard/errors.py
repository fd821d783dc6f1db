"""Exceptions that carry a one-line, user-facing message.

Every error a user can cause (a bad file, a bad record, a bad option) is raised
as a subclass of `LeggedMclError`; the CLI prints `str(error)` on one line and
exits non-zero, never a traceback.
"""


class LeggedMclError(Exception):
    """Base class: the message names the file / record / field at fault."""


class ConfigError(LeggedMclError):
    """A TOML file (field, config, calibration) is missing, malformed or invalid."""


class LogError(LeggedMclError):
    """A log record is malformed; the message names the record index and field."""


class HalError(LeggedMclError):
    """A HAL backend URL is unknown or malformed, or a device cannot be opened."""


class DeployError(LeggedMclError):
    """A deployment bundle or installation is incomplete, altered or invalid."""
