"""One exception hierarchy for the package.

The core raises these; nodes catch them at their edge and turn them into a clear message, a health state and a
safe vehicle action. Each subclasses a built-in so callers that expect ``ValueError`` still work.
"""


class BpeError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(BpeError, ValueError):
    """An argument has the wrong shape, is not finite, or is out of its range (the message names it)."""


class ConfigError(BpeError, ValueError):
    """An experiment YAML or a parameter is invalid (the message names the file, key and reason)."""


class TopologyError(ConfigError):
    """The sensing graph is not a leader-follower tree (cycle, missing leader, bad numbering, ...)."""


class LinkError(BpeError, RuntimeError):
    """The MAVLink link is dead, points at a wrong endpoint, or a command failed."""


class CommandTimeout(LinkError, TimeoutError):
    """A MAVLink command got no acknowledgement in time."""
