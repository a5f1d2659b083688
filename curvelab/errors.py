"""Errors raised by curvelab.

Every error message is one line that names the thing that is wrong (a file, an argument, a count),
so that the command line can print it as is and exit with status 2.
"""

__all__ = ["CurvelabError", "InputError"]


class CurvelabError(ValueError):
    """Base class of curvelab's own errors (a ``ValueError``: bad input, not a bug)."""


class InputError(CurvelabError):
    """A malformed or unusable input: file, mesh, argument or option.

    Parameters
    ----------
    message : str
        What is wrong, with counts and the first offending index where it helps.
    source : str, optional
        The file (or argument name) the problem was found in; prefixed to the message.
    """

    def __init__(self, message: str, source: str | None = None):
        self.source = source
        self.detail = message
        text = f"{source}: {message}" if source else str(message)
        super().__init__(_printable(text))


def _printable(text: str) -> str:
    """``text`` on one line: control characters (a newline in a file name) are escaped."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
