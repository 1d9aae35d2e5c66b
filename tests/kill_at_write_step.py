"""``python tests/kill_at_write_step.py K LOG katanad-args...``: the real ``katanad`` CLI, killed
with SIGKILL just before the K-th file step of its first KNI write-back, as a power cut would
end it there: no ``except``, no ``finally``, no rollback.

The steps are what ``katanad.arm.kni_store`` does to the disk while it writes: each file written
and synced (``write_synced``), each rename (``os.replace``), each directory synced
(``sync_directory``), counted only inside the first ``KniStore.write`` (the campaign's other
files do not count). A write with fewer than K steps is killed just after it returns, before
the campaign records it. LOG gets one line per step seen (``k name file``) and, last, where the
process was killed (``killed before k`` or ``killed after N``), synced before the kill, so a
test knows every step there is by raising K until the write ends before it.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from katanad.arm import kni_store
from katanad.cli import main

_kill_at = int(sys.argv[1])
_log = Path(sys.argv[2])
_seen = 0
_inside = False
_done = False


def _note(line: str) -> None:
    with _log.open("a", encoding="utf-8") as handle:
        handle.write(line + "\n")
        handle.flush()
        os.fsync(handle.fileno())


def _die(line: str) -> None:
    _note(line)
    os.kill(os.getpid(), signal.SIGKILL)


def _step(name: str, real: Callable[..., Any]) -> Callable[..., Any]:
    def counted(*args: Any, **kwargs: Any) -> Any:
        global _seen
        if _inside:
            _seen += 1
            _note(f"{_seen} {name} {Path(str(args[-1] if name == 'replace' else args[0])).name}")
            if _seen == _kill_at:
                _die(f"killed before {_seen}")
        return real(*args, **kwargs)

    return counted


# (the names before issue 27 too, so the tests can be run against that code and seen to fail)
for name, kind in (("write_synced", "write"), ("sync_directory", "sync")):
    old = f"_{name}" if not hasattr(kni_store, name) else name
    setattr(kni_store, old, _step(kind, getattr(kni_store, old)))
os.replace = _step("replace", os.replace)
_real_write = kni_store.KniStore.write


def _write(self: kni_store.KniStore, *args: Any, **kwargs: Any) -> Any:
    global _inside, _done
    if _done:  # a later write (e.g. putting the old model back) is not the one cut
        return _real_write(self, *args, **kwargs)
    _inside, _done = True, True
    try:
        result = _real_write(self, *args, **kwargs)
    finally:
        _inside = False
    _die(f"killed after {_seen}")
    return result


kni_store.KniStore.write = _write  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(main(sys.argv[3:]))
