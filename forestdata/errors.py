"""What counts as the user's error, as opposed to a bug (see ``forestdata.cli.run``).

A user error is a problem in what the user gave: a path that does not exist or already exists,
a bag, profile, site or dataset that cannot be used, an option naming something unknown. The
command line shows it as one line ``error: ...`` and exits with status 2. Anything else is a
bug: exit status 1 with the traceback. ``forestdata --debug`` shows the traceback of a user
error too.

The project's error classes derive from ``UserError``; the built-in base each one also has
(``ValueError``, ``KeyError``, ``RuntimeError``) keeps ``except ValueError`` and friends working.
``FileNotFoundError`` and ``FileExistsError`` are user errors as well: the paths the commands
touch are the user's.
"""

from __future__ import annotations

import traceback


class UserError(Exception):
    """A problem in the user's input: shown as one line, exit status 2."""


class InputError(UserError, ValueError):
    """A value the user gave (an option, a file's content) that cannot be used."""


class UnknownNameError(UserError, KeyError):
    """A name the user gave (a model, preset, site, trajectory, episode) that is not known."""

    def __str__(self) -> str:  # a KeyError quotes its message; this one reads as a sentence
        return str(self.args[0]) if self.args else ""


class WorkerDiedError(UserError, RuntimeError):
    """A worker process ended without a result (killed by the system, most often for memory)."""


#: Built-in exceptions that are user errors wherever they come from.
USER_BUILTINS: tuple[type[BaseException], ...] = (FileNotFoundError, FileExistsError)


def is_user_error(err: BaseException) -> bool:
    """Whether ``err`` is the user's error (one line, exit 2) rather than a bug (exit 1)."""
    return isinstance(err, (UserError, *USER_BUILTINS))


def message(err: BaseException) -> str:
    """The one line shown for a user error, its notes (``add_note``: what was kept, what to
    do next) after it."""
    text = err.args[0] if isinstance(err, KeyError) and err.args else err
    notes = "".join(f"; {n}" for n in getattr(err, "__notes__", ()))
    return f"error: {text}{notes}"


def report(err: BaseException, debug: bool = False) -> int:
    """Print ``err`` on stderr as the command line shows it; returns the exit status (2 for a
    user error, 1 for a bug). The traceback is printed for a bug, and with ``debug``."""
    import sys

    user = is_user_error(err)
    if debug or not user:
        traceback.print_exception(err, file=sys.stderr)
    if user:
        print(message(err), file=sys.stderr)
        return 2
    print(
        f"internal error: {type(err).__name__} (a bug in forestdata; the traceback is above)",
        file=sys.stderr,
    )
    return 1
