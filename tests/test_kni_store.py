"""Where a KNI arm keeps its model: the configuration file and katanad's model file, written all
or nothing, reproducing the model exactly, and counting every joint zero once."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from cli import run_katanad

from katanad.arm import kni_store
from katanad.arm.kni_arm import JointMapping, encoder_range
from katanad.arm.kni_store import KniStore, KniStoreError
from katanad.drivers.kni.config_file import parse_config
from katanad.errors import InputError
from katanad.interchange.params import write_parameters
from katanad.kinematics.model import INDEX, NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols.katana450 import KNI_CONFIG

CALIBRATED = parameters_from_mapping(PAPER_TABLE2)


@pytest.fixture
def store(tmp_path: Path) -> KniStore:
    config = tmp_path / "arm.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    return KniStore(config)


#: Per joint, +1 where KNI's angle turns with the model's, -1 where against it (joints 4, 5:
#: q = 90 - K), so a model's zero error enters the angleOffset with that sign.
KNI_TURNS_WITH_THE_MODEL = (1, 1, 1, -1, -1)


def _changed_spans(old: bytes, new: bytes) -> list[bytes]:
    """The old bytes of every stretch where ``new`` differs (both split into lines)."""
    old_lines, new_lines = old.split(b"\n"), new.split(b"\n")
    assert len(old_lines) == len(new_lines)
    return [a for a, b in zip(old_lines, new_lines, strict=True) if a != b]


def test_a_configuration_never_written_reads_as_nominal_with_its_own_segments(
    store: KniStore,
) -> None:
    files = store.read()
    config = parse_config(store.config_path.read_bytes(), "stock")
    assert np.allclose(
        files.params[[INDEX["a2"], INDEX["a3"], INDEX["d5"]]], config.segments_mm[:3]
    )
    assert files.stamp == 0 and files.calibration_id == 0 and files.disagreement is None
    offsets = [config.motors[j].angle_offset_deg for j in range(1, 6)]
    assert files.base_angle_offsets_deg.tolist() == offsets


def test_a_write_reproduces_the_model_exactly_and_changes_only_the_values(
    store: KniStore,
) -> None:
    old = store.config_path.read_bytes()
    written = store.write(CALIBRATED, calibration_id=9, stamp=1_800_000_000)
    again = KniStore(store.config_path).read()
    assert np.array_equal(again.params, CALIBRATED)
    assert (again.stamp, again.calibration_id, again.disagreement) == (1_800_000_000, 9, None)
    assert np.array_equal(written.params, again.params)
    changed = _changed_spans(old, store.config_path.read_bytes())
    # five angleOffsets (every theta of Table 2 differs from 0) and segment1..3
    assert len(changed) == 8
    assert all(line.startswith((b"angleOffset", b"segment")) for line in changed)
    assert store.config_path.with_name("arm.cfg.bak").read_bytes() == old


def test_the_joint_zero_goes_into_the_configuration_once(store: KniStore) -> None:
    before = store.read()
    store.write(CALIBRATED, calibration_id=1)
    after = store.read()
    config = after.config
    for j, sign in zip(range(1, 6), KNI_TURNS_WITH_THE_MODEL, strict=True):
        error = CALIBRATED[INDEX[f"theta{j}"]] - NOMINAL[INDEX[f"theta{j}"]]
        kni_offset = config.motors[j].angle_offset_deg
        expected = before.base_angle_offsets_deg[j - 1] + sign * error
        assert kni_offset == pytest.approx(expected, abs=1e-9)
    # katanad's angles are counted from the recorded base, not from the file's new offsets:
    # the same counts are the same model angle before and after the write.
    counts = np.array([5000, -4000, -15000, 15000, 7000])
    q_before = JointMapping.of(before.config, before.base_angle_offsets_deg).to_model(counts)
    q_after = JointMapping.of(after.config, after.base_angle_offsets_deg).to_model(counts)
    assert np.array_equal(q_before, q_after)
    # ...and a KNI user's angle (the file's offsets) includes the zero error the model holds.
    kni_after = JointMapping.of(
        config, np.array([config.motors[j].angle_offset_deg for j in range(1, 6)])
    )
    theta_errors = CALIBRATED[[INDEX[f"theta{j}"] for j in range(1, 6)]]
    assert np.allclose(kni_after.to_model(counts) - q_after, theta_errors, atol=1e-9)


def test_a_configuration_edited_behind_katanads_back_is_reported(store: KniStore) -> None:
    store.write(CALIBRATED, calibration_id=1)
    text = store.config_path.read_bytes()
    line = next(x for x in text.split(b"\n") if x.startswith(b"segment2"))
    edited = text.replace(line, line.replace(b"139.01", b"140"), 1)
    store.config_path.write_bytes(edited)
    message = store.read().disagreement
    assert message is not None and "segment2 140" in message


def test_a_model_file_that_cannot_be_replaced_puts_the_configuration_back(
    store: KniStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    old_config = store.config_path.read_bytes()
    real_replace = os.replace

    def full_disk_for_the_model(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst) == store.model_path:  # the second rename, after the configuration's
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full_disk_for_the_model)
    with pytest.raises(KniStoreError) as info:
        store.write(CALIBRATED, calibration_id=3)
    assert info.value.outcome.unchanged
    assert store.config_path.read_bytes() == old_config and not store.model_path.exists()
    assert "OLD" in str(info.value)
    assert not list(store.config_path.parent.glob(".*.tmp"))


def test_a_model_file_that_cannot_be_created_changes_nothing(tmp_path: Path) -> None:
    config = tmp_path / "arm.cfg"
    shutil.copyfile(KNI_CONFIG, config)
    (tmp_path / "not-a-directory").write_text("", encoding="utf-8")
    store = KniStore(config, tmp_path / "not-a-directory" / "model.json")
    with pytest.raises(KniStoreError) as info:
        store.write(CALIBRATED, calibration_id=3)
    assert info.value.outcome.unchanged
    assert config.read_bytes() == KNI_CONFIG.read_bytes()


def test_a_stop_before_the_renames_writes_nothing(store: KniStore) -> None:
    old_config = store.config_path.read_bytes()
    with pytest.raises(KniStoreError) as info:
        store.write(CALIBRATED, calibration_id=3, should_stop=lambda: True)
    assert info.value.outcome.unchanged
    assert store.config_path.read_bytes() == old_config and not store.model_path.exists()


def test_an_unreadable_model_file_is_named(store: KniStore) -> None:
    store.model_path.write_text("{not json", encoding="utf-8")
    with pytest.raises(InputError, match=str(store.model_path)):
        store.read()


def test_the_encoder_range_is_the_configurations(store: KniStore) -> None:
    limits = encoder_range(store.read().config)
    assert limits[0].tolist() == [-17213, 31000]  # joint 1: 31000 - 339 deg of 142.2 counts/deg
    assert limits[2].tolist() == [-31000, 1318]  # joint 3 counts up (rotationDirection -1)


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        ({"parameters": {}}, "parameters: missing alpha0"),
        ({"parameters": {"a2": "abc"}}, "parameters.a2: expected a number"),
        ({"parameters": {"zz": 1.0}}, "parameters: unknown name(s) zz"),
        ({"base_angle_offsets_deg": ["x", 0, 0, 0, 0]}, "base_angle_offsets_deg: expected 5"),
    ],
)
def test_a_hand_edited_model_file_is_refused_naming_the_key(
    store: KniStore, edit: dict[str, object], named: str
) -> None:
    store.write(CALIBRATED, calibration_id=1)
    doc = json.loads(store.model_path.read_text(encoding="utf-8"))
    if edit.get("parameters") == {}:
        doc["parameters"] = {}
    elif "parameters" in edit:
        doc["parameters"].update(edit["parameters"])  # type: ignore[arg-type]
    else:
        doc.update(edit)
    store.model_path.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(named)):
        store.read()


class _Killed(BaseException):
    """A kill where it is raised: no ``except OSError`` of the write sees it, nothing is undone."""


def _kill_at_the_rename_of(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_replace = os.replace

    def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if Path(dst) == path:
            raise _Killed
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)


def test_a_write_cut_between_the_renames_is_recognised_and_completed_counting_zeros_once(
    store: KniStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    stock = store.read()
    _kill_at_the_rename_of(store.config_path, monkeypatch)
    with pytest.raises(_Killed):
        store.write(CALIBRATED, calibration_id=1)
    monkeypatch.undo()
    # The model file first: it stands, new, beside the configuration it replaces.
    assert store.config_path.read_bytes() == KNI_CONFIG.read_bytes()
    cut = store.read()
    assert cut.disagreement is not None and "cut between its two renames" in cut.disagreement
    assert np.array_equal(cut.base_angle_offsets_deg, stock.base_angle_offsets_deg)
    # Written again (a resume), the zeros are counted from the recorded base, once.
    store.write(CALIBRATED, calibration_id=1)
    done = store.read()
    assert done.disagreement is None
    expected = kni_store.config_angle_offsets(CALIBRATED, stock.base_angle_offsets_deg)
    assert np.allclose(done.config.angle_offsets_deg, expected, atol=1e-9)
    assert not list(store.config_path.parent.glob(".*.tmp"))  # the cut write's leftovers


def test_a_configuration_that_cannot_be_replaced_puts_the_model_file_back(
    store: KniStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    store.write(CALIBRATED, calibration_id=1)
    config, model = store.config_path.read_bytes(), store.model_path.read_bytes()
    real_replace = os.replace

    def full_disk_for_the_configuration(
        src: str | os.PathLike[str], dst: str | os.PathLike[str]
    ) -> None:
        if Path(dst) == store.config_path:  # the second rename, after the model file's
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", full_disk_for_the_configuration)
    with pytest.raises(KniStoreError) as info:
        store.write(CALIBRATED + 0.001, calibration_id=2)
    assert info.value.outcome.unchanged, info.value
    assert (store.config_path.read_bytes(), store.model_path.read_bytes()) == (config, model)


def test_a_configuration_an_older_katanad_cut_from_its_model_file_is_never_a_fresh_base(
    store: KniStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An earlier katanad renamed the configuration first: killed before the model file's
    rename, it left the new configuration and its model file in a temporary file only."""
    store.write(CALIBRATED, calibration_id=1)
    leftover = store.model_path.with_name(f".{store.model_path.name}.4242.tmp")
    store.model_path.rename(leftover)
    with pytest.raises(InputError) as info:
        store.read()
    message = str(info.value)
    assert str(leftover) in message and "fresh base" in message and "arm.cfg.bak" in message
    with pytest.raises(InputError):
        store.write(CALIBRATED, calibration_id=2)  # nothing counted twice
    # A leftover of a write cut before anything was renamed names another configuration.
    store.config_path.write_bytes(KNI_CONFIG.read_bytes())
    assert store.read().stamp == 0


def test_each_file_keeps_its_mode_and_owner_and_a_new_one_takes_the_configurations(
    store: KniStore,
) -> None:
    if os.geteuid() != 0:
        pytest.skip("giving files to another user needs root")
    os.chown(store.config_path, 65534, 65534)
    os.chmod(store.config_path, 0o664)
    previous = os.umask(0o077)  # the unit's
    try:
        store.write(CALIBRATED, calibration_id=1)
        for path in (store.config_path, store.model_path, store._backup_path):
            found = path.stat()
            assert (oct(found.st_mode & 0o7777), found.st_uid, found.st_gid) == (
                oct(0o664),
                65534,
                65534,
            ), path
        os.chown(store.model_path, 0, 65534)
        os.chmod(store.model_path, 0o640)
        store.write(CALIBRATED + 0.001, calibration_id=2)
    finally:
        os.umask(previous)
    found = store.model_path.stat()
    assert (found.st_mode & 0o7777, found.st_uid, found.st_gid) == (0o640, 0, 65534)
    found = store.config_path.stat()
    assert (found.st_mode & 0o7777, found.st_uid, found.st_gid) == (0o664, 65534, 65534)


def test_check_writable_tries_the_directory_and_changes_nothing(
    store: KniStore, tmp_path: Path
) -> None:
    before = sorted(p.name for p in tmp_path.iterdir())
    store.check_writable()
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    store._backup_path.mkdir()
    with pytest.raises(InputError, match=re.escape("arm.cfg.bak: not a file")):
        store.check_writable()
    store._backup_path.rmdir()
    elsewhere = KniStore(store.config_path, tmp_path / "missing" / "model.json")
    with pytest.raises(InputError, match="cannot be written back here") as info:
        elsewhere.check_writable()
    assert "dry-run" in str(info.value)


@pytest.mark.parametrize(
    ("failing", "left"),
    [
        # the model file's directory, synced before the configuration's rename: a cut write
        (1, {"configuration": "old", "model_file": "new"}),
        # the configuration's, after both renames
        (2, {"configuration": "new", "model_file": "new"}),
    ],
)
def test_a_sync_failure_says_what_each_file_holds_and_writing_again_completes_it(
    store: KniStore, monkeypatch: pytest.MonkeyPatch, failing: int, left: dict[str, str]
) -> None:
    real_sync = kni_store.sync_directory
    calls: list[Path] = []

    def failing_sync(directory: Path) -> None:
        calls.append(directory)
        if len(calls) == failing:
            raise OSError(5, "Input/output error")
        real_sync(directory)

    monkeypatch.setattr(kni_store, "sync_directory", failing_sync)
    with pytest.raises(KniStoreError) as info:
        store.write(CALIBRATED, calibration_id=3)
    assert info.value.outcome.to_json() == left
    monkeypatch.undo()
    assert (store.read().disagreement is None) == (left["configuration"] == "new")
    store.write(CALIBRATED, calibration_id=3)
    again = KniStore(store.config_path).read()
    assert again.disagreement is None and np.array_equal(again.params, CALIBRATED)


def test_kni_config_counts_the_zeros_a_written_configuration_holds_once(
    store: KniStore, tmp_path: Path
) -> None:
    store.write(CALIBRATED, calibration_id=1)
    write_parameters(tmp_path / "p.yaml", CALIBRATED, {})
    out = tmp_path / "again.cfg"
    done = run_katanad(
        "kni-config", str(tmp_path / "p.yaml"), "--base", str(store.config_path), "--out", str(out)
    )
    assert done.returncode == 0, done.stderr
    # the same model into a configuration that already holds it: the same bytes
    assert out.read_bytes() == store.config_path.read_bytes()
