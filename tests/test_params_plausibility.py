"""Issue 14.4: values that must never reach an arm.

One check (katanad.interchange.params.check_writable) gates `params write`, `params restore` and
the campaign's write-back: a value a node's REAL32 cannot hold, or one outside the plausibility
band around the nominal geometry (lengths +-10 mm, angles +-5 deg), is refused before anything
is written, naming the parameter. The driver refuses non-REAL32 values too, whoever calls it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from campaign_plans import small_plan
from cli import run_katanad
from emulator_process import EmulatorProcess, emulator_process
from model_write import observe, socketcand_plan

from katanad.arm.coding import as_stored, link_records
from katanad.campaign.hardware import connect
from katanad.campaign.runner import Campaign
from katanad.errors import InputError
from katanad.interchange.params import check_writable
from katanad.kinematics.model import (
    INDEX,
    IS_ANGLE,
    NOMINAL,
    PAPER_TABLE2,
    PLAUSIBLE_DEVIATION,
    parameters_from_mapping,
    parameters_to_mapping,
)
from katanad.recording.reader import read_recording


def _with(**values: float) -> np.ndarray:
    return parameters_from_mapping(values)


@pytest.mark.parametrize(
    ("name", "value", "why"),
    [
        ("a2", 1.0e39, "does not fit the arm's REAL32"),
        ("a2", -1.0e9, "is outside 190 +- 10 mm"),
        ("alpha1", 1.0e7, "is outside 90 +- 5 deg"),
        ("d6", 200.0 + 10.001, "is outside 200 +- 10 mm"),
        ("theta3", -5.001, "is outside 0 +- 5 deg"),
    ],
)
def test_values_outside_real32_or_the_band_are_refused_naming_the_parameter(
    name: str, value: float, why: str
) -> None:
    with pytest.raises(InputError, match="refused, nothing written") as info:
        check_writable(_with(**{name: value}), "new.yaml")
    assert str(info.value).startswith(f"new.yaml: refused, nothing written: parameters.{name} = ")
    assert why in str(info.value)


def test_every_offending_parameter_is_named_at_once() -> None:
    with pytest.raises(InputError) as info:
        check_writable(_with(a2=1e39, d1=-1e9, alpha1=1e7), "x.yaml")
    for name in ("a2", "d1", "alpha1"):
        assert f"parameters.{name} = " in str(info.value)


def test_the_band_edges_and_a_real_arm_are_accepted_and_stored_within_8e_6() -> None:
    edges = [NOMINAL + PLAUSIBLE_DEVIATION, NOMINAL - PLAUSIBLE_DEVIATION]
    tiny = _with(theta1=1e-50, beta2=-1e-50)  # rounds to 0 in REAL32: a change below 1e-44
    for params in [*edges, parameters_from_mapping(PAPER_TABLE2), tiny]:
        check_writable(params, "ok.yaml")
        assert np.max(np.abs(as_stored(params) - params)) < 8e-6
    assert as_stored(tiny)[INDEX["theta1"]] == 0.0
    assert np.all(np.where(IS_ANGLE, 5.0, 10.0) == PLAUSIBLE_DEVIATION)  # the documented band


@pytest.mark.parametrize("value", [np.inf, np.nan, 1e39])
def test_the_driver_itself_never_encodes_a_value_a_real32_cannot_hold(value: float) -> None:
    with pytest.raises(ValueError, match=r"parameter 9 .* does not fit a REAL32"):
        link_records(_with(a2=value))


@pytest.fixture(scope="module")
def emu(tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmulatorProcess]:
    with emulator_process(tmp_path_factory.mktemp("nvm")) as process:
        yield process


def test_params_write_and_restore_refuse_implausible_files_before_touching_the_arm(
    emu: EmulatorProcess, tmp_path: Path
) -> None:
    plan = socketcand_plan(tmp_path / "plan.yaml", emu.can_port, "katana-plausible")
    bad = tmp_path / "bad.yaml"
    values = parameters_to_mapping(NOMINAL) | {"a2": 1.0e39, "d1": -1.0e9, "alpha1": 1.0e7}
    bad.write_text(yaml.safe_dump({"parameters": values}), encoding="utf-8")
    before = observe(emu.can_port)
    for action in ("write", "restore"):
        refused = run_katanad("params", action, str(bad), "--plan", str(plan), timeout=60)
        assert refused.returncode == 2, refused.stdout + refused.stderr
        assert len(refused.stderr.splitlines()) == 1 and "nothing written" in refused.stderr
        for name in ("a2", "d1", "alpha1"):
            assert f"parameters.{name} = " in refused.stderr
    assert observe(emu.can_port) == before
    assert not list(tmp_path.glob("bad.before-*.yaml"))  # refused before even connecting

    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(
        yaml.safe_dump({"parameters": parameters_to_mapping(NOMINAL) | {"theta1": 1.0e-50}}),
        encoding="utf-8",
    )
    accepted = run_katanad("params", "write", str(tiny), "--plan", str(plan), timeout=60)
    assert accepted.returncode == 0, accepted.stderr
    assert observe(emu.can_port)[1][0] == tuple(link_records(NOMINAL)[1])  # theta1 stored as 0


def test_a_campaign_does_not_write_back_a_calibration_outside_the_band(tmp_path: Path) -> None:
    truth = tmp_path / "far.yaml"  # an arm 15 mm longer than a Katana 450 can plausibly be
    truth.write_text(yaml.safe_dump({"name": "far", "parameters": {"d6": 215.0}}), "utf-8")
    # The arm check off: it would refuse this arm's tool (15 mm off) before the calibration
    # whose write-back this test is about.
    plan = small_plan(
        bus={"truth": str(truth)}, verification={"enabled": False}, check={"enabled": False}
    )
    with connect(plan) as hw:
        before = hw.arm.read_model()
        outcome = Campaign(plan, tmp_path / "c", echo=lambda _: None).run(hw)
        after = hw.arm.read_model()
    assert outcome.result is not None
    assert abs(outcome.result.parameters[INDEX["d6"]] - 215.0) < 0.1  # calibrated right...
    assert outcome.status == "failed" and not outcome.written  # ... and not written
    named = re.search(r"parameters\.d6 = ([-\d.]+) mm is outside 200 \+- 10 mm", outcome.message)
    assert named is not None, outcome.message  # the value as calibrated, to its noise
    assert abs(float(named[1]) - 215.0) < 0.1
    np.testing.assert_array_equal(after.params, before.params)
    assert after.stamps == before.stamps
    recording = read_recording(*sorted((tmp_path / "c").glob("campaign-*.mcap")))
    refusals = [e for e in recording.topic("/campaign/events") if e["kind"] == "not-written"]
    refused = "write-back of the calibrated parameters: refused, nothing written: parameters.d6"
    assert len(refusals) == 1 and refusals[0]["message"].startswith(refused)
    assert refused in (tmp_path / "c" / "report.md").read_text(encoding="utf-8")
