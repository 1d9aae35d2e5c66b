"""A model beyond geometry on disk and in the arm: parameter files with the joint-effects
section (format 3, a geometric model's without it), its checks, the KNI model file carrying
the effects, `katanad params` moving them between a file and the arm, and the files of
katanad's old joint convention (parameter formats 1 and 2, KNI model formats 1 and 2) refused."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli import run_katanad
from emulator_process import emulator_process
from model_write import effects_of, socketcand_plan

from katanad.arm.kni_store import KniStore
from katanad.errors import InputError
from katanad.interchange.params import (
    check_writable,
    parse_model,
    read_model_file,
    read_parameters,
    write_parameters,
)
from katanad.kinematics.model import (
    EFFECT_NAMES,
    NO_EFFECTS,
    PAPER_TABLE2,
    FloatArray,
    effects_to_mapping,
    parameters_from_mapping,
    parameters_to_mapping,
)
from katanad.protocols.katana450 import KNI_CONFIG

CALIBRATED = parameters_from_mapping(PAPER_TABLE2)
#: compliance1..5 (deg per N·m), backlash1..5 (deg), as a compliance+backlash campaign gives.
EFFECTS = np.array([0.0, 0.004, 0.006, 0.008, 0.002, 0.03, 0.05, 0.05, 0.04, 0.03])
EFFECTS[1:4] += 1.234567e-10  # digits a rounding to 1e-9 would lose


def _document(path: Path) -> dict[str, object]:
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    return doc


def test_a_model_with_joint_effects_is_written_as_format_3_and_read_back_exactly(
    tmp_path: Path,
) -> None:
    path = tmp_path / "model.yaml"
    write_parameters(path, CALIBRATED, {"campaign": "c1"}, EFFECTS)
    doc = _document(path)
    assert doc["format"] == "katanad-parameters/3"
    assert list(doc["joint_effects"]) == list(EFFECT_NAMES)  # type: ignore[call-overload]
    params, effects = read_model_file(path)
    np.testing.assert_allclose(params, CALIBRATED, atol=1e-9)
    np.testing.assert_array_equal(effects, EFFECTS)  # unrounded: as the arm's REAL32 held them
    # A reader of the geometry alone (URDF, KNI configuration) still reads the parameters.
    np.testing.assert_allclose(read_parameters(path), CALIBRATED, atol=1e-9)


def test_a_geometric_model_is_format_3_without_the_section(tmp_path: Path) -> None:
    path = tmp_path / "geometric.yaml"
    for effects in (None, NO_EFFECTS):
        write_parameters(path, CALIBRATED, None, effects)
        doc = _document(path)
        assert doc["format"] == "katanad-parameters/3" and "joint_effects" not in doc
        params, read = read_model_file(path)
        assert not read.any()
        np.testing.assert_allclose(params, CALIBRATED, atol=1e-9)


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"joint_effects": {"compliance1": 0.0}}, "joint_effects: missing compliance2"),
        ({"joint_effects": {"stiffness2": 1.0}}, "joint_effects: unknown name(s) stiffness2"),
        ({"joint_effects": [0.0] * 10}, "joint_effects: expected a mapping"),
        ({"format": "katanad-parameters/9"}, "format: 'katanad-parameters/9' is not one"),
    ],
)
def test_a_malformed_effects_section_is_refused_naming_what_is_wrong(
    change: dict[str, object], expected: str
) -> None:
    doc: dict[str, object] = {
        "format": "katanad-parameters/3",
        "parameters": parameters_to_mapping(CALIBRATED),
        "joint_effects": effects_to_mapping(EFFECTS),
    }
    with pytest.raises(InputError) as refused:
        parse_model(doc | change, "model.yaml")
    assert str(refused.value).startswith("model.yaml: ") and expected in str(refused.value)


def _says_old_convention(message: str, start: str) -> None:
    """``message`` begins with ``start`` (what was refused, where) and says why and what to do."""
    assert message.startswith(start), message
    for says in (
        "written under katanad's old joint convention",
        "its joint zeros theta1..theta5 are counted from another angle base",
        "recalibrate the arm",
        "cannot be converted exactly to the arm's convention",
    ):
        assert says in message, message


@pytest.mark.parametrize(
    ("version", "effects"),
    [("katanad-parameters/1", None), ("katanad-parameters/2", EFFECTS)],
    ids=["geometric", "with-effects"],
)
def test_a_parameter_file_of_the_old_joint_convention_is_refused_naming_it_and_why(
    tmp_path: Path, version: str, effects: FloatArray | None
) -> None:
    old = tmp_path / "old.yaml"
    write_parameters(old, CALIBRATED, {"campaign": "c1"}, effects)
    doc = _document(old)
    old.write_text(yaml.safe_dump(doc | {"format": version}, sort_keys=False), encoding="utf-8")
    for read in (read_model_file, read_parameters):
        with pytest.raises(InputError) as refused:
            read(old)
        _says_old_convention(str(refused.value), f"{old}: refused: a {version} file, written")
    # Written into the arm it is refused before the arm is reached (nothing listens on port 9).
    plan = socketcand_plan(tmp_path / "plan.yaml", 9, "katana-old-file")
    written = run_katanad("params", "write", str(old), "--plan", str(plan), timeout=60)
    assert written.returncode == 2 and written.stdout == "", written.stdout + written.stderr
    (line,) = written.stderr.splitlines()
    _says_old_convention(line, f"katanad params: {old}: refused: a {version} file")
    # The same file without its format, as one written by hand, is read: the version is refused.
    del doc["format"]
    old.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    params, read_effects = read_model_file(old)
    np.testing.assert_allclose(params, CALIBRATED, atol=1e-9)
    assert read_effects.any() == (effects is not None)


def test_a_joint_effect_that_is_not_a_number_is_named() -> None:
    effects = effects_to_mapping(EFFECTS) | {"backlash3": "0.05 deg"}
    doc = {"parameters": parameters_to_mapping(CALIBRATED), "joint_effects": effects}
    with pytest.raises(InputError, match=r"joint_effects\.backlash3: expected a number"):
        parse_model(doc, "model.yaml")


def test_implausible_joint_effects_are_refused_naming_each_and_its_band() -> None:
    check_writable(CALIBRATED, "ok", EFFECTS)  # a real arm's effects pass
    bad = EFFECTS.copy()
    bad[EFFECT_NAMES.index("compliance3")] = 0.6  # a unit slip: deg per N·m read as per N·cm
    bad[EFFECT_NAMES.index("backlash2")] = -0.5  # negative play beyond any noise
    bad[EFFECT_NAMES.index("backlash4")] = np.nan
    with pytest.raises(InputError) as refused:
        check_writable(CALIBRATED, "model.yaml", bad)
    message = str(refused.value)
    assert "nothing written" in message
    for name in ("compliance3", "backlash2", "backlash4"):
        assert f"joint_effects.{name} = " in message
    assert "compliance +- 0.1 deg per N·m" in message and "backlash -0.1 .. 1 deg" in message


@pytest.fixture
def store(tmp_path: Path) -> KniStore:
    config = tmp_path / "arm.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    return KniStore(config)


def test_the_kni_model_file_carries_the_joint_effects_and_the_configuration_does_not(
    store: KniStore,
) -> None:
    stock = store.config_path.read_bytes()
    geometric = KniStore(store.config_path.with_name("twin.cfg"))
    shutil.copyfile(store.config_path, geometric.config_path)
    written = store.write(CALIBRATED, 7, stamp=1_800_000_000, effects=EFFECTS)
    geometric.write(CALIBRATED, 7, stamp=1_800_000_000)
    np.testing.assert_array_equal(written.effects, EFFECTS)
    np.testing.assert_array_equal(store.read().stored().effects, EFFECTS)
    doc = json.loads(store.model_path.read_text(encoding="utf-8"))
    assert doc["format"] == "katanad-kni-model/3"
    assert doc["joint_effects"] == effects_to_mapping(EFFECTS)
    # KNI's own kinematics has no joint effects: the configuration is the geometric one's.
    assert store.config_path.read_bytes() == geometric.config_path.read_bytes() != stock
    # A later geometric write clears them: the model is always the file's whole model.
    assert not store.write(CALIBRATED, 8).effects.any()
    assert not store.read().effects.any()
    doc = json.loads(store.model_path.read_text(encoding="utf-8"))
    assert doc["format"] == "katanad-kni-model/3" and "joint_effects" not in doc


@pytest.mark.parametrize("version", ["katanad-kni-model/1", "katanad-kni-model/2"])
def test_a_kni_model_file_of_the_old_joint_convention_is_refused_naming_it_and_why(
    store: KniStore, tmp_path: Path, version: str
) -> None:
    """`katanad params read` of a KNI arm whose model file an earlier katanad wrote (1 for a
    geometric model, 2 with effects) refuses it before connecting; moved aside, the configuration
    reads as one katanad never wrote, where a new calibration starts."""
    store.write(CALIBRATED, 7, effects=EFFECTS if version.endswith("/2") else None)
    doc = json.loads(store.model_path.read_text(encoding="utf-8"))
    store.model_path.write_text(json.dumps(doc | {"format": version}), encoding="utf-8")
    bus = {"kind": "kni", "host": "127.0.0.1", "port": 9, "config": str(store.config_path)}
    plan = tmp_path / "kni.yaml"
    plan.write_text(
        yaml.safe_dump({"robot": "katana-old-kni", "bus": bus, "zenoh": {"enabled": False}}),
        encoding="utf-8",
    )
    read = run_katanad("params", "read", "--plan", str(plan), timeout=60)
    assert read.returncode == 2 and read.stdout == "", read.stdout + read.stderr
    (line,) = read.stderr.splitlines()
    _says_old_convention(line, f"katanad params: {store.model_path}: refused: a {version} model")
    assert (
        f"move it aside and recalibrate the arm (without it katanad reads {store.config_path}"
        in line
    )
    store.model_path.rename(tmp_path / "old-model.json")
    files = store.read()
    assert (files.stamp, files.disagreement) == (0, None) and not files.effects.any()


def test_a_hand_edited_effect_in_the_kni_model_file_is_named(store: KniStore) -> None:
    store.write(CALIBRATED, 7, effects=EFFECTS)
    doc = json.loads(store.model_path.read_text(encoding="utf-8"))
    doc["joint_effects"]["compliance2"] = None
    store.model_path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(InputError, match=r"joint_effects\.compliance2: expected a number"):
        store.read()


def test_params_write_read_and_restore_carry_the_joint_effects_through_the_arm(
    tmp_path: Path,
) -> None:
    """`katanad params` on a CANopen arm in its own process: a format-2 file goes into the
    joint nodes' 0x2103 with the geometry, `read --out` gives it back, and restoring the
    backup (a geometric model) clears them in every node."""
    with emulator_process(tmp_path / "nvm") as emu:
        plan = socketcand_plan(tmp_path / "plan.yaml", emu.can_port, "katana-effects")
        model = tmp_path / "model.yaml"
        write_parameters(model, CALIBRATED, {"campaign": "c1"}, EFFECTS)
        written = run_katanad("params", "write", str(model), "--plan", str(plan), timeout=60)
        assert written.returncode == 0, written.stderr
        assert re.search(r"^backlash3 +0.050000 deg$", written.stdout, re.MULTILINE), written.stdout
        held = emu.stored()
        assert {n: held[n][3] for n in range(1, 6)} == effects_of(EFFECTS)
        assert held[6][3] == ()  # the gripper holds no joint

        read = run_katanad(
            "params", "read", "--plan", str(plan), "--out", str(tmp_path / "r.yaml"), timeout=60
        )
        assert read.returncode == 0, read.stderr
        params, effects = read_model_file(tmp_path / "r.yaml")
        np.testing.assert_allclose(effects, EFFECTS, rtol=1e-7)  # REAL32 in the nodes
        np.testing.assert_allclose(params, CALIBRATED, atol=1e-4)

        (first,) = tmp_path.glob("model.before-*.yaml")
        assert "joint_effects" not in _document(first)  # a fresh arm: geometric
        # A geometric file clears them, says so, and its backup holds them.
        cleared = run_katanad("params", "write", str(first), "--plan", str(plan), timeout=60)
        assert cleared.returncode == 0, cleared.stderr
        assert "joint effects: none (a geometric model)" in cleared.stdout
        assert "the arm's joint effects were cleared" in cleared.stdout
        assert all(emu.stored()[n][3] == (0.0, 0.0) for n in range(1, 6))
        (backup,) = tmp_path.glob("model.before-*.before-*.yaml")
        assert _document(backup)["format"] == "katanad-parameters/3"
        assert "joint_effects" in _document(backup)
        restored = run_katanad("params", "restore", str(backup), "--plan", str(plan), timeout=60)
        assert restored.returncode == 0, restored.stderr
        held = emu.stored()
        assert {n: held[n][3] for n in range(1, 6)} == effects_of(EFFECTS)


def test_the_urdf_and_kni_configuration_of_a_model_with_effects_say_they_hold_its_geometry(
    tmp_path: Path,
) -> None:
    model = tmp_path / "model.yaml"
    write_parameters(model, CALIBRATED, None, EFFECTS)
    urdf = run_katanad("urdf", str(model), "--out", str(tmp_path / "k.urdf"), timeout=60)
    assert urdf.returncode == 0, urdf.stderr
    assert "geometric only" in urdf.stdout and "left out" in urdf.stdout
    assert "Geometric model only" in (tmp_path / "k.urdf").read_text(encoding="utf-8")
    out = tmp_path / "new.cfg"
    config = run_katanad(
        "kni-config", str(model), "--base", str(KNI_CONFIG), "--out", str(out), timeout=60
    )
    assert config.returncode == 0, config.stderr
    assert "no place in a KNI configuration" in config.stdout and out.is_file()
