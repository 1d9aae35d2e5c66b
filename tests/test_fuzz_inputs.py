"""Property-based tests: arbitrary or mutated input to the plan loader, the CSV reader and the
MCAP reader gives a result or a typed, clear error (InputError), never a crash or a hang, and
the CLI never prints a traceback for it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli import run_katanad
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from katanad.errors import InputError
from katanad.interchange.csv import read_measurements
from katanad.plan import SCHEMA, load_plan, validate
from katanad.recording.pose_record import PoseRecord
from katanad.recording.reader import read_recording
from katanad.recording.writer import CampaignRecorder

ROOT = Path(__file__).resolve().parents[1]
DEMO = (ROOT / "config" / "plans" / "demo.yaml").read_bytes()
SETTINGS = settings(
    max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=12),
)
values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
section_names = st.sampled_from([s for s in SCHEMA if s] + ["robot", "bogus"])


def key_names(section: str) -> st.SearchStrategy[str]:
    return st.sampled_from([k.name for k in SCHEMA.get(section, [])] + ["bogus"])


@st.composite
def plan_documents(draw: st.DrawFn) -> dict[str, Any]:
    """Plan-shaped documents: real sections and keys, arbitrary values."""
    doc: dict[str, Any] = {}
    for section in draw(st.lists(section_names, max_size=5, unique=True)):
        if section in ("robot", "bogus"):
            doc[section] = draw(values)
        else:
            doc[section] = {
                k: draw(values) for k in draw(st.lists(key_names(section), max_size=4, unique=True))
            }
    return doc


def mutate(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for position, byte in edits:
        if out:
            out[position % len(out)] = byte
    return bytes(out)


edits = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6)


@SETTINGS
@given(plan_documents())
def test_plan_validation_never_crashes(doc: dict[str, Any]) -> None:
    try:
        plan = validate(doc, "fuzz.yaml")
    except InputError as exc:
        assert str(exc).startswith("fuzz.yaml: ")
    else:
        assert set(plan.document()) == {k.name for k in SCHEMA[""]} | (set(SCHEMA) - {""})


@SETTINGS
@given(edits, st.integers(0, len(DEMO)))
def test_mutated_plan_files_load_or_are_refused(
    tmp_path: Path, changes: list[tuple[int, int]], cut: int
) -> None:
    path = tmp_path / "plan.yaml"
    path.write_bytes(mutate(DEMO, changes)[: cut or None])
    try:
        load_plan(path)
    except InputError as exc:
        assert str(path) in str(exc)


GOOD_CSV = b"pose_id,q1,q2,q3,q4,q5,x,y,z,split\n" + b"".join(
    f"p{i},{10 + i},{20 + i},{-30 + i},{40 - i},{50 + i},{300 + i},{-200 + i},{100 + i},calib\n".encode()
    for i in range(8)
)


@SETTINGS
@given(st.one_of(st.binary(max_size=400), st.builds(mutate, st.just(GOOD_CSV), edits)))
def test_csv_reader_reads_or_refuses(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "poses.csv"
    path.write_bytes(data)
    try:
        table = read_measurements(path)
    except InputError as exc:
        assert str(path) in str(exc)
    else:
        assert np.all(np.isfinite(table.measurements.q_deg))


@pytest.fixture(scope="module")
def recording_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("mcap") / "c.mcap"
    with CampaignRecorder(path, {"plan": {"robot": "fuzz"}}) as rec:
        for i in range(6):
            rec.pose(
                PoseRecord(
                    pose_index=i,
                    q_deg=(i, 10, 20, -30, 40),
                    encoder=(0,) * 5,
                    position_mm=(300, -200, 100),
                    orientation_deg=None,
                    samples=1,
                    std_mm=(0, 0, 0),
                )
            )
    return path.read_bytes()


@SETTINGS
@given(data=st.data())
def test_mcap_reader_recovers_or_refuses(
    tmp_path: Path, recording_bytes: bytes, data: st.DataObject
) -> None:
    blob = data.draw(st.builds(mutate, st.just(recording_bytes), edits))
    blob = blob[: data.draw(st.integers(0, len(blob)))]
    path = tmp_path / "c.mcap"
    path.write_bytes(blob)
    try:
        recording = read_recording(path)
    except InputError as exc:
        assert str(path) in str(exc)
    else:
        assert len(recording.poses) <= 6


@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.sampled_from(["calibrate", "poses"]), edits)
def test_cli_never_shows_a_traceback_for_bad_files(
    tmp_path: Path, command: str, changes: list[tuple[int, int]]
) -> None:
    path = tmp_path / ("in.csv" if command == "calibrate" else "plan.yaml")
    path.write_bytes(mutate(GOOD_CSV if command == "calibrate" else DEMO, changes))
    done = run_katanad(command, str(path))
    assert done.returncode in (0, 2), done.stderr
    assert "Traceback" not in done.stderr
