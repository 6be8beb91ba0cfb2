"""User-facing errors.

Anything a user can cause (a bad path, a malformed file, an impossible option) raises
``UserError``; the CLI prints its message on one line and exits with code 2, without a
traceback. Programming errors stay ordinary exceptions.
"""


class UserError(Exception):
    """A mistake in the user's input: message names the file, field or value."""


class RecordError(UserError, ValueError):
    """A scenario record (or the data it was built from) is inconsistent."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``finally`` and atomic writer cleans up."""
