"""User-facing errors.

Every problem a user can cause (a wrong path, a bad checkpoint, a malformed config value) is
raised as a ``UserError`` whose message names the problem and the fix in one line; the command
line tools print it and exit with code 2 instead of showing a traceback.
"""

import os
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager


class UserError(Exception):
    """A problem with the user's input, reported as one line without a traceback."""

    exit_code = 2


#: Where an unexpected error shows its traceback: ``--debug`` on any tool, or this variable set.
DEBUG_ENV = "LASTMETER_DEBUG"
#: The longest error line a tool prints.
MAX_LINE = 300


@contextmanager
def doing(what: str) -> Iterator[None]:
    """Name what the tool is doing (``reading the bundle manifest``), for the one line an unexpected
    error becomes: ``lm-run: error: while reading the bundle manifest: ...``."""
    try:
        yield
    except Exception as exc:
        if not hasattr(exc, "lastmeter_while"):  # the innermost activity names it
            try:
                exc.lastmeter_while = what
            except AttributeError:  # a type that takes no attributes
                pass
        raise


def add_debug_flag(parser) -> None:
    parser.add_argument("--debug", action="store_true",
                        help=f"show the traceback of an unexpected error (or set {DEBUG_ENV}=1)")


def one_line(text: str, limit: int | None = None) -> str:
    """``text`` on one line (its lines joined by " / "), cut to ``limit`` characters where given."""
    text = " / ".join(part.strip() for part in str(text).splitlines() if part.strip())
    return text if limit is None or len(text) <= limit else text[: limit - 3] + "..."


def run_reporting_errors(prog: str, action: Callable[[], int],
                         failures: Mapping[type[BaseException], str] | None = None, debug: bool = False) -> int:
    """Run a command-line tool's body and turn every failure into one line on stderr.

    A ``UserError`` exits with its code (2), each type in ``failures`` with 1 (its message after
    the given prefix), Ctrl-C with 130, and any other exception (a bug, or an input nobody foresaw)
    with 2, in one line naming what the tool was doing, unless ``debug`` asks for the traceback. The
    robot is stopped before this runs: each driver's exit sends the zero command.
    """
    try:
        return action()
    except UserError as exc:
        print(one_line(f"{prog}: error: {exc}"), file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except tuple(failures or ()) as exc:
        prefix = next(p for kind, p in (failures or {}).items() if isinstance(exc, kind))
        print(one_line(f"{prog}: error: {prefix}{exc}"), file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 (the boundary: nothing past it but one line)
        if debug or os.environ.get(DEBUG_ENV):
            raise
        activity = getattr(exc, "lastmeter_while", None)
        where = f"while {activity}: " if activity else ""
        hint = " (--debug shows the traceback)"
        print(one_line(f"{prog}: error: {where}{type(exc).__name__}: {exc}", MAX_LINE - len(hint)) + hint, file=sys.stderr)
        return 2
