"""What every ``quad-gym`` command does with an error its user can fix: one line, an exit code."""

from __future__ import annotations

import sys

__all__ = ["user_error"]


def user_error(message: str, debug: bool = False, code: int = 2) -> int:
    """Print ``message`` as one line on stderr and return the exit ``code`` (2: bad input); with
    ``debug`` (``--debug``) re-raise the exception being handled instead, traceback and all.
    Call it from an ``except`` clause: ``return user_error(f"error: {e}", args.debug)``."""
    if debug:
        raise  # noqa: PLE0704 - the exception this except clause is handling
    print(message, file=sys.stderr)
    return code
