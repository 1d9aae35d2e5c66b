"""No runtime import cycle: every katanad module imports first, alone, in a fresh state.

A cycle shows only when the import starts at one of its members (``a`` imports ``b`` imports
``a``: importing ``b`` first fails, importing ``a`` first may not), so each module is imported
as the very first katanad module, its whole package tree purged between two.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import importlib, sys, traceback
failed = []
for name in sys.argv[1:]:
    for loaded in [m for m in sys.modules if m == "katanad" or m.startswith("katanad.")]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
    except Exception:
        failed.append(name + ": " + traceback.format_exc(limit=-2).strip().splitlines()[-1])
print("\\n".join(failed))
"""


def _modules() -> list[str]:
    """Every module's name; drivers/ and protocols/ are installed as katanad.drivers and
    katanad.protocols (the symlinks under katanad/ are not walked)."""
    names = []
    for folder, package in (
        ("katanad", ()),
        ("drivers", ("katanad",)),
        ("protocols", ("katanad",)),
    ):
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = (*package, *path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__main__":
                continue  # running it is the CLI, not an import
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_every_module_imports_first_and_alone() -> None:
    modules = _modules()
    assert "katanad.drivers.katana.arm" in modules and "katanad.service.daemon" in modules
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, *modules],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == ""
