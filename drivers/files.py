"""Reading a file a user names, in bounded time and memory.

``Path.read_bytes`` trusts the file: a FIFO with no writer blocks it for ever, ``/dev/zero``
never ends (the process grows until it dies), a 54 MB file named where a configuration belongs
is read whole before anything can say it is not one (issue 27). What a user names as a
configuration, a plan or a parameter file is read here: only a regular file, only up to the
caller's limit.
"""

from __future__ import annotations

import os
import stat

from .errors import DriverInputError


class FileRefusedError(DriverInputError):
    """A file that cannot be read as a document: missing, unreadable, not a regular file, or
    larger than its limit. The message says which, without the path: the caller names it."""


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (a named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "a special file"


def read_bounded(path: str | os.PathLike[str], limit: int, what: str) -> bytes:
    """The bytes of the regular file ``path``, which must hold at most ``limit`` bytes (``what``
    names such a file in the message: "a KNI configuration file"). ``FileRefusedError`` for a
    path that cannot be opened (missing, a symlink loop, no permission), is no regular file, or
    is larger than ``limit``."""
    try:
        # Looked at before it is opened: opening a FIFO waits for a writer, opening a device may
        # act on it (a serial line raises DTR).
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):
            raise FileRefusedError(f"{_kind(mode)}, not a regular file")
        # Non-blocking, so a FIFO swapped in since the look above is not waited on either.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise FileRefusedError(f"cannot read: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefusedError(f"{_kind(info.st_mode)}, not a regular file")
        if info.st_size > limit:
            raise FileRefusedError(f"{info.st_size} bytes; {what} is at most {limit} bytes")
        chunks: list[bytes] = []
        total = 0
        while total <= limit:  # one byte past the limit tells a file that grew since fstat
            chunk = os.read(fd, min(limit + 1 - total, 1 << 16))
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)
            total += len(chunk)
        raise FileRefusedError(f"more than {limit} bytes; {what} is at most {limit} bytes")
    except OSError as exc:
        raise FileRefusedError(f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
