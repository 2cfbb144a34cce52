"""What every entry point in ``pipelines/`` shares: one error path and parser, signals, option types.

    @cli.command
    def main(argv=None) -> int: ...

    if __name__ == "__main__":
        raise SystemExit(main())          # also the console script: ``pipelines.NAME:main``

Exit status of every tool:

    0    done
    1    the job ran but did not finish everything it was asked (say, scenes that failed; the tool says how many)
    2    a user error: a bad option or override, a missing or corrupt input, a full or read-only disk.
         One line ``error: ...`` (plus ``hint: ...``) on stderr, no traceback; nothing half-written.
    130  interrupted by Ctrl-C (SIGINT); 143: stopped by SIGTERM (what cluster schedulers send). Both stop
         child processes and keep what was finished, so the same command resumes.

Internal errors (bugs) keep their traceback. ``--debug`` (or ``FPSYNTH_DEBUG=1``) shows the traceback of user
errors too.
"""
from __future__ import annotations

import argparse
import errno
import functools
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from geometry.errors import ConfigError, UserError

EXIT_OK, EXIT_INCOMPLETE, EXIT_USER_ERROR, EXIT_SIGINT, EXIT_SIGTERM = 0, 1, 2, 130, 143
DEBUG_ENV = "FPSYNTH_DEBUG"
CONFIG_HINT = ("--help lists the command's options; a key=value override names a key of its config under configs/ "
               "and gives a value of that key's type")
"""The hint of a bad option or override whose error brings none of its own."""
LIBRARY_ENV = "FPSYNTH_LIBRARY"
"""Where the built-in asset library is built on first use (default ``~/.cache/fpsynth/library-builtin``)."""
_USER_OS_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOENT,
                   errno.ENOTDIR, errno.EISDIR, errno.EEXIST}
# raised by the project with a message and no errno ("dataset folder X does not exist"): user errors too
_USER_OS_TYPES = (FileNotFoundError, FileExistsError, PermissionError, NotADirectoryError, IsADirectoryError)


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so that it stops work exactly like Ctrl-C does."""


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise Terminated()


def builtin_library_dir() -> Path | None:
    """The built-in library's folder named by ``$FPSYNTH_LIBRARY`` (None: the library's default); read here, at
    the entry points, and passed down (``generate_dataset(builtin_library=...)``)."""
    value = os.environ.get(LIBRARY_ENV)
    return Path(value) if value else None


def debug_enabled(argv: Sequence[str] | None = None) -> bool:
    return "--debug" in (argv if argv is not None else sys.argv[1:]) or os.environ.get(DEBUG_ENV, "") not in ("", "0")


def user_error_lines(exc: BaseException) -> list[str] | None:
    """The one or two lines that describe a user error, or None when ``exc`` is an internal error."""
    if isinstance(exc, UserError):
        hint = exc.hint or (CONFIG_HINT if isinstance(exc, ConfigError) else None)
        return [f"error: {exc}"] + ([f"hint: {hint}"] if hint else [])
    if isinstance(exc, _USER_OS_TYPES) or (isinstance(exc, OSError) and exc.errno in _USER_OS_ERRORS):
        where = f": {exc.filename}" if exc.filename else ""
        lines = [f"error: {exc.strerror or exc}{where}"]
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            lines.append("hint: free space (or choose another output folder) and run the same command again; "
                         "finished work is kept")
        elif exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            lines.append("hint: choose an output folder you can write to")
        return lines
    return None


def run(main: Callable[[list[str]], int | None], argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)`` under the shared error path; returns the exit status (module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = debug_enabled(argv)
    argv = [a for a in argv if a != "--debug"]
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _is_main_thread() else None
    try:
        rc = main(argv)
        return EXIT_OK if rc is None else int(rc)
    except Terminated:
        print("\nstopped by SIGTERM: finished work is kept; run the same command again to resume", file=sys.stderr)
        return EXIT_SIGTERM
    except KeyboardInterrupt:
        print("\ninterrupted: finished work is kept; run the same command again to resume", file=sys.stderr)
        return EXIT_SIGINT
    except Exception as exc:
        lines = user_error_lines(exc)
        if lines is None or debug:
            raise
        print("\n".join(lines), file=sys.stderr)
        return EXIT_USER_ERROR
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def command(main: Callable[[list[str]], int | None]) -> Callable[[Sequence[str] | None], int]:
    """Decorator of an entry point's ``main(argv)``: calling it (from ``__main__``, a console script or a test)
    runs it under :func:`run` and returns the exit status; ``main.unwrapped`` is the plain function."""
    @functools.wraps(main)
    def wrapper(argv: Sequence[str] | None = None) -> int:
        return run(main, argv)

    wrapper.unwrapped = main
    return wrapper


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ------------------------------------------------------------------------------------------- the parser
class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser whose errors (an unknown option, a bad choice, a value of the wrong type, a missing
    one) are :class:`~geometry.errors.ConfigError`: :func:`run` prints them as every user error is printed,
    one line ``error: ...`` and a ``hint:``, and exits with status 2 (argparse's own would print its usage)."""

    def error(self, message: str):
        raise ConfigError(message, hint=f"{self.prog} --help lists the options and their values")


# ------------------------------------------------------------------------------------------- option types
def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0 (argparse names the option in its message)."""
    return _int_at_least(text, 0)


def pos_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
    return value


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value}")
    return value


# ----------------------------------------------------------------------------------- shared options
def add_debug_flag(parser: argparse.ArgumentParser) -> None:
    """``--debug`` in ``--help`` (``run`` strips it from argv before parsing)."""
    parser.add_argument("--debug", action="store_true", help=f"show tracebacks of user errors too (or {DEBUG_ENV}=1)")


def require(args: argparse.Namespace, dest: str, what: str) -> None:
    """A user error unless ``args.dest`` is set (for a value that may come from either of two arguments)."""
    if getattr(args, dest, None) is None:
        raise UserError(f"--{dest.replace('_', '-')} is required: {what}")
