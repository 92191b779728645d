"""Exceptions shared by every engine module.

`InputError` is the one way the engine says "the caller gave me something I cannot use": the CLI
turns it into one line on stderr and exit code 2, the service into an HTTP 4xx with `detail`.
Anything else escaping the engine is a bug.
"""


class InputError(ValueError):
    """Bad user input (a file, a field, a parameter). The message is one line naming the problem."""


class Cancelled(Exception):
    """Raised inside a long computation when its progress callback asked it to stop."""
