"""The gateway's one exception for what its operator got wrong (a register map, a token, an address).

The gateway is its own service: it imports nothing of the engine or the workers. The `facecloning`
CLI reports a `ConfigError` as it reports the engine's bad input, in one line, exit code 2.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A register map or gateway setting that cannot be used; the message names the problem."""
