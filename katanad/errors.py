"""The two kinds of failure a user sees, and the exit codes DESIGN.md section 11 gives them."""

from __future__ import annotations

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
