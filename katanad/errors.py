"""The two kinds of failure a user sees, and their exit codes: 1 a fault, 2 bad input.

The drivers below katanad have their own error tree (``katanad.drivers.errors``); ``exit_code``
maps both onto the same two outcomes, so a caller catches ``REPORTED`` and never a driver class.
"""

from __future__ import annotations

from katanad.drivers.errors import DriverError, DriverInputError

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_BAD_INPUT = 2


def clip(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters: a message never echoes an unbounded value (a hostile
    plan's 300 MB string must not become a 300 MB reply)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


class KatanadError(Exception):
    """Base of every error katanad reports to a user as a message rather than a traceback."""

    exit_code = EXIT_FAULT


class InputError(KatanadError):
    """Bad input: the message names the file, row, column or key and what was expected."""

    exit_code = EXIT_BAD_INPUT


class FaultError(KatanadError):
    """A fault during work (hardware, connection, numerical failure)."""

    exit_code = EXIT_FAULT


#: Every error reported to a user as a message rather than a traceback: katanad's and the drivers'.
REPORTED: tuple[type[Exception], ...] = (KatanadError, DriverError)


def exit_code(exc: BaseException) -> int:
    """The exit code of a reported error: 2 for bad input (katanad's or a request a driver
    refused), 1 for any fault."""
    if isinstance(exc, KatanadError):
        return exc.exit_code
    return EXIT_BAD_INPUT if isinstance(exc, DriverInputError) else EXIT_FAULT
