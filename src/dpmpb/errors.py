"""User-facing errors: each says what was wrong, where, and what to do.

The CLI prints these as one clean message and exits with status 2; anything else is a bug in dpmpb.
"""

from __future__ import annotations


class DpmpbError(Exception):
    """Base of every error caused by the user's input (config, data, model file, arguments, robot)."""


class ConfigError(DpmpbError):
    """A configuration file or value is invalid."""


class DataError(DpmpbError):
    """An episode file or dataset folder is unusable."""


class ModelFileError(DpmpbError):
    """A model file is missing, truncated, foreign, of another format version, or inconsistent."""


class RobotError(DpmpbError):
    """A robot interface (simulated or live) broke its contract."""
