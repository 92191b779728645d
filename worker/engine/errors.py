"""Exceptions shared by every engine module.

`InputError` is the one way the engine says "the caller gave me something I cannot use": the CLI
turns it into one line on stderr and exit code 2, the service into an HTTP 4xx with `detail`.
`NotConverged` says a simulation the run depends on found no equilibrium (valid input the solver
could not follow): one line and exit code 1, a failed job with that reason. Anything else escaping
the engine is a bug.
"""


class InputError(ValueError):
    """Bad user input (a file, a field, a parameter). The message is one line naming the problem."""


class Cancelled(Exception):
    """Raised inside a long computation when its progress callback asked it to stop."""


class NotConverged(RuntimeError):
    """A simulation the computation needs found no equilibrium; the message says which and where."""
