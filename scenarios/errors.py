"""The error every ``flightbench`` command reports without a traceback."""

from __future__ import annotations

__all__ = ["USER_ERROR", "UserError"]

#: Exit status for a problem with what the user asked for.
USER_ERROR = 2


class UserError(Exception):
    """A problem with what the user asked for: printed as one line, exit status 2."""
