"""The package's errors: one base, so that the command line catches them in one place.

Every error the package raises on bad input derives from :class:`HydraulicArcError` and
carries a one-line message naming what is wrong (a key, a path, a topic). The command line
prints it as ``hydraulic_arc: error: <message>`` with exit status 2; nodes log it and refuse
the transition. Each subclass also derives from the builtin error it replaced, so that an
``except ValueError`` written against the old classes still catches it.
"""


class HydraulicArcError(Exception):
    """Base of every error the package raises on bad input; the message is one line."""


class ConfigError(HydraulicArcError, ValueError):
    """A configuration value or file is invalid; the message is one line naming the key."""


class BagError(HydraulicArcError, RuntimeError):
    """A bag cannot be opened, written or read; the message is one line naming the path."""


class WireError(HydraulicArcError, ValueError):
    """Bytes are not a well-formed CDR message of the expected type (too short, bad header,
    a length or count that does not fit); the message says which field."""


class CliError(HydraulicArcError):
    """Bad input on the command line: printed as one line, exit status 2."""
