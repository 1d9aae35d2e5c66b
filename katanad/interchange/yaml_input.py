"""Every YAML document katanad reads from outside — plans (local or sent over Zenoh), the service
config, parameter files — goes through ``load_yaml``: bounded in size, without aliases, numbers
read the way people write them.

Why no aliases: a few hundred bytes of nested anchors expand to gigabytes (the "billion laughs"
document), and katanad's files have no use for them. Why the extra float form: YAML 1.1 (PyYAML)
reads ``1e-3`` and ``-1.0e9`` as strings, since its float needs a dot and a signed exponent; a lab
engineer writes them as numbers, so they are read as numbers.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from katanad.errors import InputError, clip

#: Larger than any plan, config or parameter file katanad has a use for.
MAX_DOCUMENT_BYTES = 1 << 20

#: YAML 1.2 core-schema floats with an exponent (``1e-3``, ``-1.0e9``, ``2E+5``).
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing aliases and reading exponent floats."""

    def compose_node(self, parent: yaml.Node | None, index: int) -> yaml.Node | None:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()  # type: ignore[no-untyped-call]
            raise yaml.constructor.ConstructorError(
                None,
                None,
                "aliases (*name) are not accepted: write the value out",
                event.start_mark,
            )
        return super().compose_node(parent, index)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789."))


def check_size(size: int, where: str) -> None:
    """Refuse a document larger than MAX_DOCUMENT_BYTES, before it is read, decoded or parsed."""
    if size > MAX_DOCUMENT_BYTES:
        raise InputError(
            f"{where}: {size} bytes; a document katanad reads is at most {MAX_DOCUMENT_BYTES} bytes"
        )


def load_yaml(text: str | bytes, where: str) -> Any:
    """The document in ``text``; InputError naming ``where`` if it is too large, not UTF-8, not
    YAML, uses aliases or nests too deep."""
    check_size(len(text.encode("utf-8") if isinstance(text, str) else text), where)
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError(f"{where}: not UTF-8 text") from None
    try:
        return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: safe
    except yaml.YAMLError as exc:
        raise InputError(f"{where}: not valid YAML: {clip(str(exc), 300)}") from None
    except RecursionError:
        raise InputError(f"{where}: nested too deep to be a katanad document") from None


def read_yaml(path: Path) -> Any:
    """A YAML file's document (bounded: ``load_yaml``); unreadable, oversized or invalid files
    are an InputError naming them."""
    try:
        check_size(path.stat().st_size, str(path))  # before it is read into memory
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return load_yaml(data, str(path))
