"""katanad: acquisition and kinematic calibration of a Neuronics Katana 450 arm."""

from __future__ import annotations

import functools


@functools.cache
def _version() -> str:
    # Asked on first use, not at import: importlib.metadata costs tens of milliseconds, and every
    # command imports this package before its Ctrl-C handling is in place.
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("katanad")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0.0.0+source"


def __getattr__(name: str) -> str:
    if name == "__version__":
        return _version()
    raise AttributeError(f"module 'katanad' has no attribute {name!r}")
