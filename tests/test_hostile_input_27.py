"""Hostile and implausible input, issue 27 (defects 5, 6, 9, 10, 11), through the real CLI and a
real `katanad serve`: every case is bad input, refused with exit 2 and a short message naming
the file, line or key, in bounded time and memory, before anything connects or is written.

Every subprocess runs with a timeout, and those that could read a device whole run with their
address space capped (``bounded_katanad``), so a regression fails the test instead of hanging
it or eating the machine. Only 127.0.0.1 is used: KNI plans point at a free loopback port
nothing listens on, so "refused before connecting" is visible as exit 2 instead of "cannot
connect" (exit 1).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml
import zenoh
from cli import run_katanad
from netutil import free_port
from service_fixtures import ROBOT, Service, ask

from katanad.interchange.params import write_parameters
from katanad.kinematics.model import NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols import katana450

STOCK_CFG = katana450.stock_config()
FIVE_THOUSAND_DIGITS = "9" * 5000
#: The address space a refused command runs in: plenty for katanad's imports (numpy, canopen,
#: zenoh), far less than reading /dev/zero until memory runs out.
ADDRESS_SPACE = 2 << 30


def bounded_katanad(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    """``katanad ARGS`` as ``run_katanad`` runs it, its address space capped at ADDRESS_SPACE."""
    return run_katanad(*args, timeout=timeout, address_space=ADDRESS_SPACE)


def refused(done: subprocess.CompletedProcess[str], *parts: str) -> None:
    """Exit 2, a short message holding every one of ``parts``, no traceback."""
    assert done.returncode == 2, (done.returncode, done.stdout[-2000:], done.stderr[-2000:])
    assert "Traceback" not in done.stderr and "internal error" not in done.stderr, done.stderr
    assert len(done.stderr) < 1000, done.stderr
    for part in parts:
        assert part in done.stderr, (part, done.stderr)


def kni_plan(tmp_path: Path, config: str | Path) -> Path:
    """A plan for a KNI arm whose configuration is ``config``, its controller on a loopback
    port nothing listens on: reaching the connection is exit 1, "cannot connect"."""
    path = tmp_path / "kni-plan.yaml"
    bus = {"kind": "kni", "host": "127.0.0.1", "port": free_port(), "config": str(config)}
    path.write_text(yaml.safe_dump({"robot": "katana-27", "bus": bus}), encoding="utf-8")
    return path


def stock_with(key: str, value: str, section: str = "") -> bytes:
    """The stock configuration with the first ``key`` line after ``section`` holding ``value``."""
    lines = STOCK_CFG.split(b"\n")
    start = lines.index(section.encode()) if section else 0
    at = next(i for i in range(start, len(lines)) if lines[i].startswith(key.encode()))
    lines[at] = f'{key} = "{value}";'.encode()
    return b"\n".join(lines)


def parameter_file(tmp_path: Path, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    write_parameters(path, parameters_from_mapping(PAPER_TABLE2), {})
    return path


# -- defect 5: a key given twice --------------------------------------------------------------


def test_a_plan_giving_write_back_twice_is_refused_naming_both_lines(tmp_path: Path) -> None:
    # The plan: dry-run, then apply further down. YAML kept the last: it wrote the arm.
    plan = tmp_path / "plan.yaml"
    plan.write_text(
        "robot: katana-27\n"
        "bus: {kind: emulator, speed: 0}\n"
        "poses: {count: 20, seed: 5}\n"
        "sampling: {frames: 6, min_frames: 4}\n"
        "verification: {enabled: false}\n"
        "write_back:\n"
        "  mode: dry-run\n"
        "motion: {settle_s: 0}\n"
        "write_back:\n"
        "  mode: apply\n",
        encoding="utf-8",
    )
    done = run_katanad("run-campaign", str(plan), "--out", str(tmp_path / "c"), timeout=100)
    refused(done, f"{plan}: line 9: write_back: given a second time (first at line 6)")
    assert not (tmp_path / "c").exists()  # nothing started, nothing written


def test_a_parameter_file_giving_a_parameter_twice_is_refused(tmp_path: Path) -> None:
    params = parameter_file(tmp_path)
    lines = params.read_text(encoding="utf-8").splitlines(keepends=True)
    at = next(i for i, line in enumerate(lines) if line.strip().startswith("a2:"))
    lines.insert(at + 3, "  a2: 191.0\n")
    params.write_text("".join(lines), encoding="utf-8")
    done = run_katanad("urdf", str(params), "--out", str(tmp_path / "k.urdf"))
    refused(done, f"{params}: line {at + 4}: a2: given a second time (first at line {at + 1})")
    assert not (tmp_path / "k.urdf").exists()


def test_a_truth_file_giving_a_key_twice_is_refused(tmp_path: Path) -> None:
    truth = tmp_path / "truth.yaml"
    truth.write_text(
        "name: twice\nparameters:\n  a2: 190.5\n  d5: 147.4\n  a2: 189.5\n", encoding="utf-8"
    )
    ports = ("--can-port", "0", "--tracker-port", "0")  # free loopback ports, if it ever serves
    done = run_katanad("emulate", "--truth", str(truth), *ports, "--speed", "0", timeout=30)
    refused(done, f"{truth}: line 5: a2: given a second time (first at line 3)")


def test_a_service_config_giving_a_key_twice_is_refused_at_start(tmp_path: Path) -> None:
    config = tmp_path / "katanad.yaml"
    zenoh_section = {"listen": [f"tcp/127.0.0.1:{free_port()}"], "multicast_scouting": False}
    text = yaml.safe_dump(
        {
            "robot": "katana-27",
            "bus": {"kind": "emulator", "speed": 0},
            "zenoh": zenoh_section,
            "service": {"data_directory": str(tmp_path / "data")},
        }
    )
    config.write_text(text + "robot: katana-28\n", encoding="utf-8")
    done = run_katanad("serve", "--config", str(config), timeout=30)  # else: it serves on
    robot_line = text.splitlines().index("robot: katana-27") + 1
    last_line = len(text.splitlines()) + 1
    refused(
        done, f"{config}: line {last_line}: robot: given a second time (first at line {robot_line})"
    )


# -- defect 6: a KNI configuration no Katana 450 can have ------------------------------------


IMPLAUSIBLE = {
    # key, value, section to look in, what the message says
    "segment1 1e300": (
        "segment1",
        "1e300",
        "",
        'segment1: "1e300" mm: a Katana 450\'s segment1 is 190 +- 10 mm',
    ),
    "angleOffset 1e308": (
        "angleOffset",
        "1e308",
        "[MOT[1]]",
        "[MOT[1]] [INIT] angleOffset: \"1e308\" deg: a Katana 450's joint 2's KNI angle at its stop",
    ),
    "angleRange 0": (
        "angleRange",
        "0",
        "[MOT[0]]",
        '[MOT[0]] [INIT] angleRange: "0" deg: a Katana 450\'s joint 1 turns from stop to stop over 339 +- 5 deg',
    ),
    "encodersPerCycle 1": (
        "encodersPerCycle",
        "1",
        "[MOT[2]]",
        "[MOT[2]] [INIT] encodersPerCycle: 1 encoders per cycle: a Katana 450's joint 3 has 47488",
    ),
    "segment2 1e-12": (
        "segment2",
        "1e-12",
        "",
        'segment2: "1e-12" mm: a Katana 450\'s segment2 is 139 +- 10 mm',
    ),
}


@pytest.mark.parametrize(
    ("key", "value", "section", "message"), IMPLAUSIBLE.values(), ids=IMPLAUSIBLE.keys()
)
def test_an_implausible_kni_configuration_is_refused_before_connecting(
    tmp_path: Path, key: str, value: str, section: str, message: str
) -> None:
    config = tmp_path / "arm.cfg"
    config.write_bytes(stock_with(key, value, section))
    line = stock_with(key, value, section).split(b"\n").index(f'{key} = "{value}";'.encode()) + 1
    done = run_katanad("params", "read", "--plan", str(kni_plan(tmp_path, config)))
    refused(done, f"{config}, line {line}: ", message)
    assert "cannot connect" not in done.stderr


def test_an_implausible_kni_configuration_stops_a_campaign_before_it_connects(
    tmp_path: Path,
) -> None:
    config = tmp_path / "arm.cfg"
    config.write_bytes(stock_with("segment1", "1e300"))  # once: "internal error: LinAlgError"
    plan = kni_plan(tmp_path, config)
    done = run_katanad("run-campaign", str(plan), "--out", str(tmp_path / "c"))
    refused(done, f"{config}, line ", 'segment1: "1e300" mm')
    assert "cannot connect" not in done.stderr
    # The campaign directory, if the runner made it, holds the plan and no recording.
    assert sorted(p.name for p in (tmp_path / "c").glob("*")) in ([], ["plan.yaml"])


# -- defect 9: bad input reported as an internal error ----------------------------------------


def test_a_five_thousand_digit_integer_in_a_plan_or_parameter_file_is_refused(
    tmp_path: Path,
) -> None:
    plan = tmp_path / "plan.yaml"
    plan.write_text(f"robot: katana-27\nposes:\n  seed: {FIVE_THOUSAND_DIGITS}\n", encoding="utf-8")
    done = run_katanad("run-campaign", str(plan), "--out", str(tmp_path / "c"))
    refused(done, f"{plan}: line 3: an integer of 5000 characters")
    assert not (tmp_path / "c").exists()
    params = parameter_file(tmp_path)
    text = params.read_text(encoding="utf-8")
    a2 = next(line for line in text.splitlines() if line.strip().startswith("a2:"))
    params.write_text(text.replace(a2, f"  a2: {FIVE_THOUSAND_DIGITS}"), encoding="utf-8")
    line = text.splitlines().index(a2) + 1
    done = run_katanad("urdf", str(params), "--out", str(tmp_path / "k.urdf"))
    refused(done, f"{params}: line {line}: an integer of 5000 characters")


def _symlink_loop(tmp_path: Path) -> Path:
    (tmp_path / "loop-a").symlink_to(tmp_path / "loop-b")
    (tmp_path / "loop-b").symlink_to(tmp_path / "loop-a")
    return tmp_path / "loop-a"


def _fifo(tmp_path: Path) -> Path:
    os.mkfifo(tmp_path / "fifo.cfg")  # no writer: reading it would wait for ever
    return tmp_path / "fifo.cfg"


def _fifty_four_megabytes(tmp_path: Path) -> Path:
    # Comment lines before the real file: every key's search from the top went through them
    # (40 s) before the file was taken.
    path = tmp_path / "huge.cfg"
    path.write_bytes(b"# padding\n" * (54_000_000 // 10) + STOCK_CFG)
    return path


BAD_FILES = {
    "a symlink loop": (_symlink_loop, "cannot read: Too many levels of symbolic links"),
    "/dev/zero": (lambda _: Path("/dev/zero"), "a device, not a regular file"),
    "a FIFO": (_fifo, "a FIFO (a named pipe), not a regular file"),
    "54 MB": (_fifty_four_megabytes, "bytes; a KNI configuration file is at most 1048576 bytes"),
    "missing": (lambda tmp: tmp / "missing.cfg", "cannot read: No such file or directory"),
    "a directory": (lambda tmp: tmp, "a directory, not a regular file"),
}


@pytest.mark.parametrize(("make", "problem"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_a_bad_file_as_bus_config_is_refused_at_once(
    tmp_path: Path, make: object, problem: str
) -> None:
    assert callable(make)
    config = make(tmp_path)
    started = time.monotonic()
    done = bounded_katanad("params", "read", "--plan", str(kni_plan(tmp_path, config)))
    refused(done, f"bus.config {config}: the KNI configuration: ", problem)
    assert time.monotonic() - started < 20  # the interpreter's start, not the file


@pytest.mark.parametrize(("make", "problem"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_a_bad_file_as_kni_config_base_is_refused_at_once(
    tmp_path: Path, make: object, problem: str
) -> None:
    assert callable(make)
    base = make(tmp_path)
    params = parameter_file(tmp_path)
    done = bounded_katanad(
        "kni-config", str(params), "--base", str(base), "--out", str(tmp_path / "n.cfg")
    )
    refused(done, f"--base {base}: the KNI configuration: ", problem)
    assert not (tmp_path / "n.cfg").exists()


def test_a_bad_file_as_urdf_kni_config_is_refused_at_once(tmp_path: Path) -> None:
    params = parameter_file(tmp_path)
    for config, problem in (
        (Path("/dev/zero"), "a device, not a regular file"),
        (_fifo(tmp_path), "a FIFO (a named pipe), not a regular file"),
        (_symlink_loop(tmp_path), "cannot read: Too many levels of symbolic links"),
    ):
        done = bounded_katanad(
            "urdf", str(params), "--out", str(tmp_path / "k.urdf"), "--kni-config", str(config)
        )
        refused(done, f"--kni-config {config}: the KNI configuration: {problem}")
        assert not (tmp_path / "k.urdf").exists()


def test_a_fifo_or_a_device_named_as_a_plan_is_refused_at_once(tmp_path: Path) -> None:
    for plan, problem in (
        (_fifo(tmp_path), "a FIFO (a named pipe), not a regular file"),
        (Path("/dev/zero"), "a device, not a regular file"),
    ):
        done = bounded_katanad("poses", str(plan))
        refused(done, f"{plan}: {problem}")


def test_hostile_control_requests_are_refused_as_bad_input(
    service: Service, session: zenoh.Session
) -> None:
    for suffix, payload, message in (
        ("control/abort", "[" * 100_000, "abort: nested too deep to be a request"),
        (
            "control/start",
            f"robot: {ROBOT}\nposes:\n  seed: {FIVE_THOUSAND_DIGITS}\n",
            "plan: line 3: an integer of 5000 characters",
        ),
        (
            "control/start",
            f"robot: {ROBOT}\nwrite_back: {{mode: dry-run}}\nwrite_back: {{mode: apply}}\n",
            "plan: line 3: write_back: given a second time (first at line 2)",
        ),
    ):
        started = time.monotonic()
        reply = ask(session, suffix, payload)
        assert time.monotonic() - started < 10
        assert reply["ok"] is False and reply["exit_code"] == 2, reply
        assert message in reply["error"] and len(reply["error"]) < 1000, reply
        assert "internal error" not in reply["error"]
    assert ask(session, "status")["campaign"]["running"] is False
    assert "started over zenoh" not in service.log_text()


# -- defect 10: --out a hard link to --base ---------------------------------------------------


def test_kni_config_out_as_a_hard_link_or_symlink_to_the_base_leaves_the_base_alone(
    tmp_path: Path,
) -> None:
    params = parameter_file(tmp_path)
    base = tmp_path / "arm.cfg"
    base.write_bytes(STOCK_CFG)
    hard = tmp_path / "hard.cfg"
    os.link(base, hard)
    soft = tmp_path / "soft.cfg"
    soft.symlink_to(base)
    for out, how in ((hard, "a hard link to it"), (soft, "a symlink to it")):
        done = run_katanad("kni-config", str(params), "--base", str(base), "--out", str(out))
        refused(done, f"--out {out}: the same file as --base {base} ({how})")
        assert base.read_bytes() == STOCK_CFG
    done = run_katanad(
        "kni-config", str(params), "--base", str(base), "--out", str(tmp_path / "n.cfg")
    )
    assert done.returncode == 0, done.stderr
    assert base.read_bytes() == STOCK_CFG and (tmp_path / "n.cfg").read_bytes() != STOCK_CFG


# -- defect 11: a URDF of a model no Katana 450 can have ---------------------------------------


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("1.0e+308", "parameters.a2 = 1e+308 does not fit"),
        ("250.0", "parameters.a2 = 250 mm is outside 190 +- 10 mm"),
    ],
)
def test_urdf_refuses_an_implausible_model_as_write_back_does(
    tmp_path: Path, value: str, message: str
) -> None:
    params = tmp_path / "p.yaml"
    write_parameters(params, NOMINAL, {})
    text = params.read_text(encoding="utf-8")
    a2 = next(line for line in text.splitlines() if line.strip().startswith("a2:"))
    params.write_text(text.replace(a2, f"  a2: {value}"), encoding="utf-8")
    done = run_katanad("urdf", str(params), "--out", str(tmp_path / "k.urdf"))
    refused(done, f"{params}: refused, nothing written: {message}", "plausibility band")
    assert not (tmp_path / "k.urdf").exists()
