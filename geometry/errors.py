"""The one base class of errors a user can fix: bad input, a bad option, a missing or corrupt file.

Every layer raises its own subclass (``CheckpointError``, ``DatasetError``, ``InputError``, ``ConfigError`` ...),
so the command-line entry points (``pipelines/cli.py``) can tell a user error, printed as one line plus an
optional hint with exit status 2, from an internal error, which keeps its traceback. It lives in the lowest
layer so that every package can raise it without climbing the dependency rule.
"""
from __future__ import annotations


class UserError(Exception):
    """An error the user can fix; ``str(err)`` names the file, option or argument and what was expected.

    ``hint`` (optional) is one more line that says what to do about it.
    """

    def __init__(self, message: str, hint: str | None = None):
        super().__init__(message)
        self.hint = hint


class ConfigError(UserError, ValueError):
    """A config key or command-line option with a wrong name, type or value."""


class DataError(UserError, ValueError):
    """An input file or folder that is missing a part, unreadable, or not in the expected format."""


class InputError(UserError, ValueError):
    """An argument handed to a function (an array, a mesh, a pose, an option) with the wrong shape, unit or
    content; the message says which and what was expected (``inference`` re-exports it)."""
