"""The systemd unit as docs/LAB.md installs it: ``systemd-analyze verify`` and ``security`` on a
scratch root laid out by the documented install steps (the unit file unchanged), and a campaign
run under the unit's memory and /proc restrictions (MemoryDenyWriteExecute=, ProcSubset=pid)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
from campaign_plans import TOOL_DEFINITIONS
from netutil import free_port

ROOT = Path(__file__).resolve().parents[1]
LAB = (ROOT / "docs" / "LAB.md").read_text(encoding="utf-8")
VENV_KATANAD = Path(sys.executable).parent / "katanad"
UNIT = "katanad.service"


def analyze() -> str:
    path = shutil.which("systemd-analyze")
    assert path is not None, "systemd-analyze is installed on this machine"
    return path


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A filesystem root with katanad installed as LAB.md's Install section says."""
    root = tmp_path_factory.mktemp("root")
    # The distribution's units (network-online.target, sysinit.target, ...), as on the host.
    system_units = Path("/usr/lib/systemd/system")
    shutil.copytree(system_units, root / system_units.relative_to("/"), symlinks=True)
    steps = re.findall(r"^sudo install -m 0644 (\S+) (/\S+)", LAB, re.MULTILINE)
    assert [dest for _, dest in steps] == [
        "/etc/katanad/katanad.yaml",
        f"/etc/systemd/system/{UNIT}",
    ]
    for source, dest in steps:
        target = root / dest.lstrip("/")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / source, target)
    assert "sudo /opt/katanad/.venv/bin/pip install /path/to/katanad" in LAB
    assert "sudo cp -r /path/to/katanad/docs /opt/katanad/" in LAB
    # What `pip install` puts there: the katanad entry point (this checkout's).
    bin_dir = root / "opt/katanad/.venv/bin"
    bin_dir.mkdir(parents=True)
    shutil.copy2(VENV_KATANAD, bin_dir / "katanad")
    shutil.copytree(ROOT / "docs", root / "opt/katanad/docs")
    return root


def test_installed_unit_verifies(installed: Path) -> None:
    done = subprocess.run(
        [analyze(), "verify", f"--root={installed}", UNIT],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "katanad" not in done.stdout + done.stderr  # no warning about the unit at all


def security(installed: Path, *options: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [analyze(), "security", "--offline=true", f"--root={installed}", *options, UNIT],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_security_exposure_is_the_score_lab_md_states(installed: Path) -> None:
    stated = re.search(r"`systemd-analyze security katanad` rates the unit (\d+\.\d)", LAB)
    assert stated is not None, "LAB.md states the unit's exposure"
    done = security(installed)
    assert done.returncode == 0, done.stderr
    measured = re.search(r"Overall exposure level for katanad\.service: (\d+\.\d)", done.stdout)
    assert measured is not None, done.stdout
    assert measured[1] == stated[1]
    # --threshold counts in tenths: above the stated score the check fails.
    assert security(installed, f"--threshold={round(float(stated[1]) * 10) - 1}").returncode != 0
    report: list[dict[str, Any]] = json.loads(security(installed, "--json=short").stdout)
    in_force = {item["json_field"] for item in report if item["set"]}
    for setting in (
        "MemoryDenyWriteExecute",
        "ProcSubset",
        "UMask",
        "SystemCallFilter_resources",
        "RestrictAddressFamilies_AF_PACKET",
        "ProtectSystem",
        "NoNewPrivileges",
    ):
        assert setting in in_force, setting


SANDBOX = textwrap.dedent(
    """
    # Inside a mount and pid namespace whose /proc is mounted subset=pid,hidepid=invisible (the
    # unit's ProcSubset=pid, ProtectProc=invisible): refuse W+X memory as MemoryDenyWriteExecute=
    # does (prctl PR_SET_MDWE, which systemd uses where the kernel has it), check both are in
    # force, then run the command.
    import ctypes, mmap, os, sys
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1
    if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
        sys.exit(f"PR_SET_MDWE: {os.strerror(ctypes.get_errno())}")
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    except PermissionError:
        pass
    else:
        sys.exit("a W+X mapping was allowed")
    if os.path.exists("/proc/meminfo"):
        sys.exit("/proc/meminfo is visible")
    print("sandbox in force", flush=True)
    os.execv(sys.argv[1], sys.argv[1:])
    """
)


def test_a_campaign_runs_under_memory_deny_write_execute_and_proc_subset(tmp_path: Path) -> None:
    """numpy, the report's plots, canopen, mcap and a Zenoh session: all of
    katanad's native code runs with W+X memory refused and only /proc/<pid> visible."""
    unshare = shutil.which("unshare")
    assert unshare is not None
    truth = ROOT / "config" / "emulator" / "paper-table2.yaml"
    plan = tmp_path / "plan.yaml"
    plan.write_text(
        textwrap.dedent(
            f"""
            robot: katana-sandbox
            bus: {{kind: emulator, truth: {truth}, speed: 0, heartbeat_ms: 250}}
            tracker: {{tool_definitions: [{TOOL_DEFINITIONS[0]}]}}
            motion: {{settle_s: 0}}
            poses: {{count: 24, seed: 4}}
            sampling: {{frames: 10, min_frames: 8}}
            write_back: {{mode: apply}}
            verification: {{count: 4}}
            zenoh: {{listen: ["tcp/127.0.0.1:{free_port()}"]}}
            output: {{directory: {tmp_path / "out"}}}
            """
        ),
        encoding="utf-8",
    )
    sandbox = tmp_path / "sandbox.py"
    sandbox.write_text(SANDBOX, encoding="utf-8")
    env = {**os.environ, "KATANAD_LOCK_DIR": str(tmp_path), "MPLBACKEND": "Agg"}
    mount = 'mount -t proc -o subset=pid,hidepid=invisible proc /proc && exec "$@"'
    done = subprocess.run(
        [unshare, "--mount", "--pid", "--fork", "--propagation", "private",
         "sh", "-c", mount, "sh",
         sys.executable, str(sandbox), str(VENV_KATANAD), "run-campaign", str(plan)],
        capture_output=True, text=True, timeout=300, check=False, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.startswith("sandbox in force\n")
    (campaign,) = (tmp_path / "out").iterdir()
    assert json.loads((campaign / "result.json").read_text())["calibration"]["poses"] > 0
    assert sorted(p.name for p in campaign.glob("*.svg")) == ["errors.svg", "influence.svg"]
