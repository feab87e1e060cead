"""The errors vprfuse raises for a user's mistake or a damaged input, one base class for all of them.

The command line turns any :class:`VprfuseError` into one line, ``vprfuse: error: ...``, and exit code 2; every
other exception is a bug. Programming errors (a wrong type or value passed by calling code) stay ``TypeError`` /
``ValueError``.

Each message names the file or argument, the field and what was expected, on one line.
"""

from __future__ import annotations

__all__ = ["BagError", "ConfigError", "DataError", "MonitorFileError", "SolverError", "VprfuseError"]


class VprfuseError(Exception):
    """Base of every error a user can cause or fix: bad arguments, files or data."""


class ConfigError(VprfuseError):
    """An argument, option or configuration value is not what was expected."""


class DataError(VprfuseError):
    """Data do not fit: a traverse or observation field with the wrong shape, missing, non-finite or inconsistent."""


class BagError(DataError):
    """A bag log cannot be read as asked: missing, damaged, or without the topics or message types needed."""


class MonitorFileError(DataError):
    """A monitor file cannot be loaded, or does not fit the data it is applied to."""


class SolverError(VprfuseError):
    """A localization problem the solver cannot solve even after the recovery steps (see the message)."""
