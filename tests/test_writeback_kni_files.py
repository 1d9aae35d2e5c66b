"""Issue 27, defects 4 and 8: the files a KNI write-back replaces, through the real CLI against a
`katanad emulate --kni-port` process.

4. Each file keeps its mode and owner (the configuration, its ``.bak``, the model file; a new
   model file takes the configuration's), whatever katanad's umask (the unit's ``UMask=0077``)
   and user: KNI or ROS running as another user must still read them.
8. A configuration directory the write-back could not write in is refused when the campaign
   starts (exit 2, naming the directory and what to do), not found after the whole campaign;
   and ``--resume`` of a campaign whose write-back failed retries the write-back once the cause
   is fixed, instead of saying "already done".

A directory is made unwritable, even for root, as the unit's ``ProtectSystem=strict`` makes one
not in its ``ReadWritePaths=``: read-only, by a bind mount in a mount namespace of katanad's
process alone (``unshare``; remounted read-only half-way with ``nsenter``), so nothing outside
the test's processes sees it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from emulator_process import EmulatorProcess, emulator_process, write_back_plan

from katanad.arm.kni_store import KniStore, default_model_path
from katanad.interchange.params import write_parameters
from katanad.kinematics.model import INDEX, NOMINAL, parameters_from_mapping
from katanad.protocols.katana450 import KNI_CONFIG
from katanad.recording.reader import read_recording

ROOT = os.geteuid() == 0
THETA = [INDEX[f"theta{j}"] for j in range(1, 6)]
KNI_TURNS_WITH_THE_MODEL = np.array([1, 1, 1, -1, -1])


@pytest.fixture(scope="module")
def emulator(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorProcess]:
    with emulator_process(tmp_path_factory.mktemp("kni-files"), kni=True) as process:
        yield process


def _lab(emulator: EmulatorProcess, lab: Path, robot: str) -> Path:
    """The plan and the arm's configuration (a copy of the stock one) in ``lab``."""
    config = lab / "katana450.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    doc = write_back_plan(emulator, robot, str(config))
    plan = lab / "plan.yaml"
    plan.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return plan


def _katanad(
    *args: str, timeout: float = 300, prefix: tuple[str, ...] = (), **popen: Any
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*prefix, sys.executable, "-m", "katanad", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        **popen,
    )


def _ownership(path: Path) -> tuple[str, int, int]:
    found = path.stat()
    return oct(found.st_mode & 0o7777), found.st_uid, found.st_gid


@pytest.mark.skipif(not ROOT, reason="giving files to another user needs root")
def test_a_kni_write_back_keeps_each_files_mode_and_owner(
    emulator: EmulatorProcess, tmp_path: Path
) -> None:
    lab = tmp_path / "lab"
    lab.mkdir()
    plan = _lab(emulator, lab, "katana-kni-owner")
    config = lab / "katana450.cfg"
    model = default_model_path(config)
    bak = config.with_name(config.name + ".bak")
    os.chown(config, 65534, 65534)  # KNI's or ROS's, not katanad's
    config.chmod(0o664)
    directory = tmp_path / "campaign"
    # katanad as root (as in the issue), under the unit's umask
    done = _katanad("run-campaign", str(plan), "--out", str(directory), umask=0o077)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "written to the arm: yes" in done.stdout
    for path in (config, bak, model):  # the model file new: the configuration's
        assert _ownership(path) == (oct(0o664), 65534, 65534), path
    # Each one replaced again keeps its own.
    os.chown(model, 0, 65534)
    model.chmod(0o640)
    restored = _katanad(
        "params", "restore", str(directory / "params-before.yaml"), "--plan", str(plan),
        umask=0o077,
    )  # fmt: skip
    assert restored.returncode == 0, restored.stdout + restored.stderr
    assert _ownership(config) == (oct(0o664), 65534, 65534)
    assert _ownership(bak) == (oct(0o664), 65534, 65534)
    assert _ownership(model) == (oct(0o640), 0, 65534)
    assert config.read_bytes() == KNI_CONFIG.read_bytes()


def _namespaces_work() -> bool:
    if not ROOT or shutil.which("unshare") is None or shutil.which("nsenter") is None:
        return False
    probe = subprocess.run(
        ["unshare", "--mount", "--propagation", "private", "mount", "--bind", "/", "/"],
        capture_output=True,
        check=False,
    )
    return probe.returncode == 0


needs_mount_namespaces = pytest.mark.skipif(
    not _namespaces_work(), reason="needs root, unshare and nsenter (a private read-only mount)"
)


def _with_directory(lab: Path, read_only: bool) -> tuple[str, ...]:
    """A command prefix: what follows runs in a mount namespace of its own, where ``lab`` is a
    bind mount of itself (read-only if asked), as systemd's ProtectSystem=strict mounts it."""
    mount = 'mount --bind -o ro "$0" "$0"' if read_only else 'mount --bind "$0" "$0"'
    return ("unshare", "--mount", "--propagation", "private", "sh", "-c",
            f'{mount} && exec "$@"', str(lab))  # fmt: skip


@needs_mount_namespaces
def test_an_unwritable_configuration_directory_is_refused_before_anything_connects(
    emulator: EmulatorProcess, tmp_path: Path
) -> None:
    lab = tmp_path / "lab"
    lab.mkdir()
    plan = _lab(emulator, lab, "katana-kni-unwritable")
    out = tmp_path / "out"
    read_only = _with_directory(lab, read_only=True)
    started = time.monotonic()
    refused = _katanad("run-campaign", str(plan), "--out", str(out / "c"), prefix=read_only)
    took = time.monotonic() - started
    nominal = tmp_path / "nominal.yaml"
    write_parameters(nominal, NOMINAL, {})
    params = _katanad("params", "write", str(nominal), "--plan", str(plan), prefix=read_only)
    text = refused.stdout + refused.stderr
    assert refused.returncode == 2, text
    assert "Traceback" not in text
    assert f"{lab}: the KNI arm's model cannot be written back here" in refused.stderr, text
    assert "Read-only file system" in refused.stderr
    assert "make the directory writable for uid" in refused.stderr and "dry-run" in refused.stderr
    assert not list((out / "c").glob("campaign-*.mcap"))  # nothing connected, nothing measured
    assert took < 30, took
    assert params.returncode == 2, params.stdout + params.stderr  # `params write` too
    assert "cannot be written back here" in params.stderr
    assert sorted(p.name for p in lab.iterdir()) == ["katana450.cfg", "plan.yaml"]
    print(f"\nrefused: {refused.stderr.strip()}")


@needs_mount_namespaces
def test_resume_of_a_campaign_whose_write_back_failed_retries_it(
    emulator: EmulatorProcess, tmp_path: Path
) -> None:
    lab = tmp_path / "lab"
    lab.mkdir()
    plan = _lab(emulator, lab, "katana-kni-retry")
    config = lab / "katana450.cfg"
    directory = tmp_path / "out" / "c"
    proc = subprocess.Popen(
        [*_with_directory(lab, read_only=False), sys.executable, "-m", "katanad",
         "run-campaign", str(plan), "--out", str(directory)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:  # once it measures (its start checked), the directory becomes read-only for it
        deadline = time.monotonic() + 60
        while not (directory / "campaign-001.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        subprocess.run(
            ["nsenter", "-t", str(proc.pid), "-m", "mount", "-o", "remount,bind,ro", str(lab)],
            check=True,
        )
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stdout + stderr
    assert "written to the arm: no (the write-back failed and was rolled back" in stdout, stdout
    assert "Read-only file system" in stderr, stderr
    retry = f"retry it with: katanad run-campaign {plan} --resume {directory}"
    assert retry in stderr, stderr
    assert config.read_bytes() == KNI_CONFIG.read_bytes()
    assert "retries the write-back" in (directory / "report.md").read_text(encoding="utf-8")

    # Resumed with the directory still read-only: refused at the start, naming it.
    segments = sorted(directory.glob("campaign-*.mcap"))
    refused = _katanad(
        "run-campaign", str(plan), "--resume", str(directory),
        prefix=_with_directory(lab, read_only=True),
    )  # fmt: skip
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert f"{lab}: the KNI arm's model cannot be written back here" in refused.stderr
    assert sorted(directory.glob("campaign-*.mcap")) == segments

    # The cause fixed: the resume writes back (no pose measured again), verifies, reports.
    resumed = _katanad("run-campaign", str(plan), "--resume", str(directory))
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "already done" not in resumed.stdout
    assert "written to the arm: yes" in resumed.stdout, resumed.stdout
    assert "campaign c: done, 40/40 poses" in resumed.stdout
    result = yaml.safe_load((directory / "result.json").read_text(encoding="utf-8"))
    calibrated = parameters_from_mapping(result["parameters"])
    held = KniStore(config).read()
    assert held.disagreement is None and np.array_equal(held.params, calibrated)
    once = held.base_angle_offsets_deg + KNI_TURNS_WITH_THE_MODEL * (
        calibrated[THETA] - NOMINAL[THETA]
    )
    np.testing.assert_allclose(held.config.angle_offsets_deg, once, atol=1e-9)
    assert "Write-back: apply, written." in (directory / "report.md").read_text(encoding="utf-8")
    again = read_recording(directory / "campaign-002.mcap")
    assert again.poses == []  # nothing measured again
    print(f"\nfailed run: {stderr.strip()}\nresume, read-only: {refused.stderr.strip()}")
    print(f"resume, fixed: {resumed.stdout.splitlines()[-3:]}")
