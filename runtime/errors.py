"""Errors that a user can act on.

The CLI prints these as one line (``error: ...``) and exits non-zero; anything else is a bug
and shows a traceback with ``--debug``.
"""


class TraceNetError(Exception):
    """Base class for errors caused by bad input (files, configuration, arguments)."""


class DriveLogError(TraceNetError):
    """A drive log is malformed. The message names the file (and line, where there is one)."""

    def __init__(self, path, message, line=None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")
