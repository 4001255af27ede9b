"""The one base of errors a bench engineer can act on.

Every room's specific errors (RigError, CloudError, LinkError, ...) derive from `UserError`; the
`hil` command line prints their message, without a traceback, and exits with status 2.
"""


class UserError(Exception):
    """An error caused by input or equipment, with a message that says what to fix."""


def shown(value) -> str:
    """A path or name as text that can be printed, drawn and written as UTF-8: bytes of a
    file name that are not UTF-8 (kept by Python as surrogates) become U+FFFD."""
    return str(value).encode("utf-8", "surrogateescape").decode("utf-8", "replace")
