"""Errors a user can cause (bad file, bad parameter, unreachable port).

Their message is meant to be shown as is: it says what is wrong and where.
"""


class UserError(Exception):
    """A problem with the user's input, printed without a traceback."""


class FormatError(UserError, ValueError):
    """A file that does not parse: the message names the file and the place."""
