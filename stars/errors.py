"""User-facing errors.

Anything a user can cause (a bad path, a malformed file, an impossible option) raises
``UserError``; the CLI prints its message on one line and exits with code 2, without a
traceback. Programming errors stay ordinary exceptions.
"""


class UserError(Exception):
    """A mistake in the user's input: message names the file, field or value."""


class RecordError(UserError, ValueError):
    """A scenario record (or the data it was built from) is inconsistent."""


def whole_number(where: str, v, lo: int) -> int:
    """``v`` as an int if it is a whole number (not a bool) >= ``lo``; else a ``UserError`` that
    starts with ``where`` (an option such as ``--count``, or ``Class: field``)."""
    import numbers

    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo:
        raise UserError(f"{where}: expected a whole number >= {lo}, got {v!r}")
    return int(v)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``finally`` and atomic writer cleans up."""
