"""The emulated nodes' registers: typed access to a LocalNode's values, and the non-volatile
memory a 0x1010 store writes them to."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import ODVariable

from ..errors import DriverInputError
from ..katana import cia402 as co

#: Registers persisted by a 0x1010 store: the arm's kinematic model (each node stores those its
#: object dictionary has: the joint effects 0x2103 are on the joint nodes only). A memory stored
#: before the model convention 0x2104 brings it up at its default: the old convention.
PERSISTED = (
    [(co.LINK_PARAMETERS, s) for s in range(1, 6)]
    + [(co.JOINT_EFFECTS, s) for s in (1, 2)]
    + [(co.CALIBRATION_STAMP, 0), (co.CALIBRATION_ID, 0), (co.MODEL_CONVENTION, 0)]
)


def memory_key(index: int, sub: int) -> str:
    """How the non-volatile memory file names a register (``0x2100:3``)."""
    return f"0x{index:04X}:{sub}"


class NonVolatileMemory:
    """The nodes' stored registers: a JSON file under the state directory, or RAM only."""

    def __init__(self, state_dir: Path | None) -> None:
        self.path = None if state_dir is None else Path(state_dir) / "katana-nvm.json"
        self._data: dict[str, dict[str, float | int]] = {}
        if self.path is not None and self.path.exists():
            try:
                self._data = json.loads(self.path.read_text())
            except (OSError, ValueError) as exc:
                raise DriverInputError(
                    f"{self.path}: unreadable non-volatile memory: {exc}"
                ) from exc
            if not isinstance(self._data, dict):
                raise DriverInputError(f"{self.path}: non-volatile memory must be a JSON object")

    def load(self, node_id: int) -> dict[str, float | int]:
        return dict(self._data.get(str(node_id), {}))

    def save(self, node_id: int, values: Mapping[str, float | int]) -> None:
        self._data[str(node_id)] = dict(values)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self._data, indent=1, sort_keys=True))
            tmp.replace(self.path)


class Registers:
    """Typed access to a LocalNode's stored object values, bypassing the SDO write callbacks."""

    def __init__(self, node: canopen.LocalNode) -> None:
        self.node = node

    def _var(self, index: int, sub: int) -> ODVariable:
        obj = self.node.object_dictionary[index]
        var = obj if isinstance(obj, ODVariable) else obj[sub]
        assert isinstance(var, ODVariable)
        return var

    def get(self, index: int, sub: int = 0) -> Any:
        var = self._var(index, sub)
        return var.decode_raw(self.node.get_data(index, sub))

    def put(self, index: int, sub: int, value: float | int) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self._var(index, sub).encode_raw(value)

    def has(self, index: int) -> bool:
        """Whether the node's object dictionary has the object ``index``."""
        return index in self.node.object_dictionary

    def persisted(self) -> dict[str, float | int]:
        """What a 0x1010 store writes to the non-volatile memory, keyed as the file keys it."""
        return {memory_key(i, s): self.get(i, s) for i, s in PERSISTED if self.has(i)}
