"""User-facing errors.

Every problem a user can cause (a wrong path, a bad checkpoint, a malformed config value) is
raised as a ``UserError`` whose message names the problem and the fix in one line; the command
line tools print it and exit with code 2 instead of showing a traceback.
"""

import sys
from collections.abc import Callable, Mapping


class UserError(Exception):
    """A problem with the user's input, reported as one line without a traceback."""

    exit_code = 2


def run_reporting_errors(prog: str, action: Callable[[], int],
                         failures: Mapping[type[BaseException], str] | None = None) -> int:
    """Run a command-line tool's body and turn its expected failures into one line on stderr.

    A ``UserError`` exits with its code (2), each type in ``failures`` with 1 (its message after
    the given prefix), Ctrl-C with 130; nothing the user caused ends in a traceback.
    """
    try:
        return action()
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except tuple(failures or ()) as exc:
        prefix = next(p for kind, p in (failures or {}).items() if isinstance(exc, kind))
        print(f"{prog}: error: {prefix}{exc}", file=sys.stderr)
        return 1
