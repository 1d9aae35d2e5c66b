"""The JSON Schemas in protocols/schemas are strict Draft 2020-12: Ajv compiles them in strict
mode (installed by ``make test`` with ``npm ci`` from tests/ajv's lock file), Python's jsonschema accepts
them against the 2020-12 meta-schema, and every ``required`` name is defined beside it."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = sorted((ROOT / "protocols" / "schemas").glob("*.json"))
AJV = Path(__file__).resolve().parent / "ajv"
DRAFT = "https://json-schema.org/draft/2020-12/schema"


def load(path: Path) -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return loaded


@pytest.fixture(scope="module")
def ajv() -> Path:
    """tests/ajv/strict.js, with the Ajv that `make test` installs from tests/ajv's lock file."""
    assert shutil.which("node") is not None, "node is installed"
    assert (AJV / "node_modules" / "ajv").is_dir(), "Ajv installed: `make test` runs npm ci"
    return AJV / "strict.js"


def ajv_strict(script: Path, *paths: Path) -> subprocess.CompletedProcess[str]:
    node = shutil.which("node")
    assert node is not None
    return subprocess.run(
        [node, str(script), *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_ajv_strict_mode_compiles_every_schema(ajv: Path, tmp_path: Path) -> None:
    assert len(SCHEMAS) >= 11
    done = ajv_strict(ajv, *SCHEMAS)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.splitlines() == [f"ok {path}" for path in SCHEMAS]
    # The defect issue 16 reported, so a strict mode that stopped checking would show here.
    undefined = tmp_path / "undefined.json"
    undefined.write_text(
        json.dumps(
            {
                "$schema": DRAFT,
                "type": "object",
                "properties": {"ok": {"type": "boolean"}, "error": {"type": "string"}},
                "if": {"properties": {"ok": {"const": False}}},
                "then": {"required": ["error"]},
            }
        )
    )
    refused = ajv_strict(ajv, undefined)
    assert refused.returncode == 1
    assert 'required property "error" is not defined at "#/then"' in refused.stdout


@pytest.mark.parametrize("path", SCHEMAS, ids=[p.stem for p in SCHEMAS])
def test_schema_is_valid_draft_2020_12(path: Path) -> None:
    schema = load(path)
    assert schema["$schema"] == DRAFT
    assert schema["title"] == path.stem
    jsonschema.Draft202012Validator.check_schema(schema)


def subschemas(node: Any, where: str = "#") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every schema object inside ``node``, with its JSON pointer."""
    if isinstance(node, dict):
        yield where, node
        for key, value in node.items():
            if key in ("const", "enum", "default", "examples"):
                continue  # values, not schemas
            yield from subschemas(value, f"{where}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from subschemas(value, f"{where}/{i}")


@pytest.mark.parametrize("path", SCHEMAS, ids=[p.stem for p in SCHEMAS])
def test_every_required_name_is_defined_in_the_same_subschema(path: Path) -> None:
    for where, schema in subschemas(load(path)):
        required = schema.get("required")
        if isinstance(required, list):
            defined = set(schema.get("properties", {}))
            assert set(required) <= defined, f"{path.name} {where}: {set(required) - defined}"


def test_control_reply_schema_says_what_a_refusal_and_a_success_carry() -> None:
    validator = jsonschema.Draft202012Validator(
        load(ROOT / "protocols/schemas/katanad.ControlReply.json")
    )
    good = [
        {"ok": True, "campaign_id": "katana-emu-20260101-101500", "directory": "/var/lib/x"},
        {"ok": False, "error": "plan.yaml: robot: expected a robot id", "exit_code": 2},
        {"ok": False, "error": "a campaign is running", "exit_code": 1, "campaign_id": "c"},
    ]
    bad = [
        {"ok": False, "error": "", "exit_code": 1},  # a refusal says why
        {"ok": False, "error": "refused", "exit_code": 3},  # the CLI exits 1 or 2
        {"ok": False, "exit_code": 1},
        {"ok": True},
        {"ok": True, "campaign_id": ""},
    ]
    assert [validator.is_valid(reply) for reply in good] == [True] * len(good)
    assert [validator.is_valid(reply) for reply in bad] == [False] * len(bad)
