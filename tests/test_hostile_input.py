"""Hostile and degenerate plans (issue 16): bounded YAML, finite numbers in range, resume
directories whose plan is broken. Every case is refused with exit 2 naming the key, quickly,
with a short message, before anything connects or a campaign directory is made."""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from cli import run_katanad
from hypothesis import given, settings
from hypothesis import strategies as st

from katanad.errors import InputError
from katanad.interchange.yaml_input import MAX_DOCUMENT_BYTES, load_yaml
from katanad.plan import SCHEMA, validate

# A 375-byte "billion laughs": nine levels of nine aliases, inside a key the schema knows.
BOMB = "robot: katana-emu\nposes:\n  file: &a0 [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"  f{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]\n" for i in range(1, 9)
)


def plan_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "plan.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def test_an_alias_bomb_is_refused_at_once_with_a_short_message(tmp_path: Path) -> None:
    started = time.monotonic()
    done = run_katanad("run-campaign", str(plan_file(tmp_path, BOMB)), "--out", str(tmp_path / "c"))
    assert time.monotonic() - started < 30  # not 9.6 s of expansion plus the interpreter's start
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "aliases (*name) are not accepted" in done.stderr
    assert len(done.stderr) < 1000
    assert not (tmp_path / "c").exists()


def test_every_yaml_reader_bounds_its_document() -> None:
    with pytest.raises(InputError, match="at most"):
        load_yaml("x" * (MAX_DOCUMENT_BYTES + 1), "big.yaml")
    with pytest.raises(InputError, match="nested too deep"):
        load_yaml("[" * 50_000, "deep.yaml")
    with pytest.raises(InputError, match="not UTF-8"):
        load_yaml(b"robot: \xff\xfe", "binary.yaml")


def test_numbers_are_read_the_way_people_write_them() -> None:
    doc = load_yaml("a: 1e-3\nb: -1.0e9\nc: 2E+5\nd: 12\ne: 1.5\nf: '1e3'\n", "p.yaml")
    assert doc == {"a": 0.001, "b": -1.0e9, "c": 2.0e5, "d": 12, "e": 1.5, "f": "1e3"}


def _numeric_keys() -> list[tuple[str, str]]:
    """Every plan key that takes a number or numbers."""
    out = []
    for section, keys in SCHEMA.items():
        for k in keys:
            if "number" in k.expected or "integer" in k.expected:
                out.append((section, k.name))
    return out


@pytest.mark.parametrize(("section", "name"), _numeric_keys())
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_no_number_in_a_plan_is_nan_or_infinite(section: str, name: str, value: float) -> None:
    default = next(k.default for k in SCHEMA[section] if k.name == name)
    bad: Any = [value] * len(default) if isinstance(default, list) else value
    doc: dict[str, Any] = {name: bad} if section == "" else {section: {name: bad}}
    with pytest.raises(InputError, match=rf"plan: {section}\.{name}: expected "):
        validate(doc)


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        (
            {"poses": {"joint_margin_deg": 500}},
            "poses.joint_margin_deg: expected a number in [0, 30]",
        ),
        (
            {"poses": {"generator": "optimal", "candidates": 20}},
            "poses.candidates: expected at least twice poses.count (236)",
        ),
        ({"poses": {"count": 100_000}}, "poses.count: expected an integer in [20, 1000]"),
        ({"poses": {"generator": "optimal", "candidates": 100_000}}, "poses.candidates"),
        ({"write_back": {"min_improvement": 2}}, "write_back.min_improvement"),
        ({"sampling": {"max_std_mm": 1e9}}, "sampling.max_std_mm"),
        ({"motion": {"velocity_deg_s": 1e6}}, "motion.velocity_deg_s"),
        ({"tracker": {"base_translation_mm": [1e300, 0, 0]}}, "tracker.base_translation_mm"),
    ],
)
def test_numbers_outside_their_range_are_refused_naming_the_key(
    doc: dict[str, Any], message: str
) -> None:
    with pytest.raises(InputError) as refused:
        validate(doc)
    assert message in str(refused.value)


def test_a_huge_value_is_never_echoed_whole() -> None:
    with pytest.raises(InputError) as refused:
        validate({"poses": {"count": "9" * 100_000}})
    assert len(str(refused.value)) < 200


def test_nan_in_a_plan_file_is_refused_before_anything_connects(tmp_path: Path) -> None:
    path = plan_file(tmp_path, "motion:\n  settle_s: .nan\n")
    done = run_katanad("run-campaign", str(path), "--out", str(tmp_path / "c"))
    assert done.returncode == 2, done.stderr
    assert "motion.settle_s: expected a number in [0, 60], got NaN" in done.stderr
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"poses: [unclosed\n", "not valid YAML"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "not UTF-8"),
        (b"", "empty; a campaign directory keeps the plan it ran"),
    ],
)
def test_resume_of_a_directory_with_a_broken_plan_is_refused(
    tmp_path: Path, content: bytes, message: str
) -> None:
    directory = tmp_path / "c"
    directory.mkdir()
    (directory / "plan.yaml").write_bytes(content)
    plan = plan_file(tmp_path, yaml.safe_dump({"robot": "katana-test"}))
    done = run_katanad("run-campaign", str(plan), "--resume", str(directory))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert message in done.stderr
    assert sorted(p.name for p in directory.iterdir()) == ["plan.yaml"]  # nothing started


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=400))
def test_any_text_is_a_plan_or_an_input_error(text: str) -> None:
    with contextlib.suppress(InputError):
        validate(load_yaml(text, "fuzz.yaml"), "fuzz.yaml")
