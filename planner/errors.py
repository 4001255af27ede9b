"""The one base of errors a bench engineer can act on.

Every room's specific errors (RigError, CloudError, LinkError, ...) derive from `UserError`; the
`hil` command line prints their message, without a traceback, and exits with status 2.
"""


class UserError(Exception):
    """An error caused by input or equipment, with a message that says what to fix."""
