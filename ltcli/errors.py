"""Errors that reach the user as one line (the CLI prints ``error: <message>`` and exits 2)."""


class LtraceError(Exception):
    """Bad input or a refused operation; the message is one line and names what to fix."""


class NotBuiltError(LtraceError):
    """A pipeline stage that does not exist yet (it says so instead of faking output)."""
