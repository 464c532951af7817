"""User-facing errors.

Every problem a user can cause (a wrong path, a bad checkpoint, a malformed config value) is
raised as a ``UserError`` whose message names the problem and the fix in one line; the command
line tools print it and exit with code 2 instead of showing a traceback.
"""


class UserError(Exception):
    """A problem with the user's input, reported as one line without a traceback."""

    exit_code = 2
