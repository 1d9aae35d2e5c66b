"""Every YAML document katanad reads from outside — plans (local or sent over Zenoh), the service
config, parameter files, emulator truth files — goes through ``load_yaml``: bounded in size,
without aliases or repeated keys, integers of a sane length, numbers read the way people write
them.

Why no aliases: a few hundred bytes of nested anchors expand to gigabytes (the "billion laughs"
document), and katanad's files have no use for them. Why no repeated keys: YAML keeps the last of
two equal keys without a word, so a plan saying ``write_back: {mode: dry-run}`` and, further down,
``write_back: {mode: apply}`` writes to the arm (issue 27); a key given twice is a mistake
whichever one was meant, and both lines are named. Why a cap on integers: Python refuses to read
one of more than 4300 digits (a ValueError, not a YAML error), YAML 1.1's base-60 form
(``1:2:3``) costs quadratic time in its length, and no setting katanad has needs more than 20
digits. Why the extra float form: YAML 1.1 (PyYAML) reads ``1e-3`` and ``-1.0e9`` as strings,
since its float needs a dot and a signed exponent; a lab engineer writes them as numbers, so they
are read as numbers.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from katanad.drivers.files import FileRefusedError, read_bounded
from katanad.errors import InputError, clip

#: Larger than any plan, config or parameter file katanad has a use for.
MAX_DOCUMENT_BYTES = 1 << 20

#: Longer than any integer a katanad setting takes (a seed, a stamp: 20 digits at most).
MAX_INTEGER_CHARACTERS = 100

#: YAML 1.2 core-schema floats with an exponent (``1e-3``, ``-1.0e9``, ``2E+5``).
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Refused(yaml.YAMLError):
    """A document katanad refuses for a reason of its own, stated in full (``load_yaml`` puts
    the file's name in front)."""


def _place(mark: yaml.Mark, same_line_as: yaml.Mark | None = None) -> str:
    """``line 3`` (1-based, as an editor counts), with the column where two places share a
    line (a flow mapping, ``{a: 1, a: 2}``)."""
    place = f"line {mark.line + 1}"
    if same_line_as is not None and same_line_as.line == mark.line:
        place += f", column {mark.column + 1}"
    return place


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing aliases, repeated keys and overlong integers, and reading
    exponent floats."""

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

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        self._refuse_repeated_keys(node)
        return super().construct_mapping(node, deep=deep)

    def _refuse_repeated_keys(self, node: yaml.MappingNode) -> None:
        """Refuse a mapping that gives a key twice, naming both places. The keys compared are
        the ones given, before any ``<<`` merge: a merged key the mapping overrides is YAML's
        way of overriding, not a repetition. Keys compare as Python's do (``1`` is ``1.0``),
        as the dict they go into would."""
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # unhashable: the base constructor refuses it, with its place
                continue
            if first is not None:
                mark = key_node.start_mark
                raise _Refused(
                    f"{_place(mark, first)}: {clip(str(key))}: given a second time (first at "
                    f"{_place(first, mark)}); YAML would silently keep the last, so katanad "
                    "refuses the document: give each key once"
                )
            seen[key] = key_node.start_mark


def _construct_int(loader: _Loader, node: yaml.ScalarNode) -> Any:
    text = loader.construct_scalar(node)
    if len(text) > MAX_INTEGER_CHARACTERS:
        raise _Refused(
            f"{_place(node.start_mark)}: an integer of {len(text)} characters "
            f"({clip(text, 24)}); no katanad setting takes one longer than "
            f"{MAX_INTEGER_CHARACTERS}"
        )
    return loader.construct_yaml_int(node)


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789."))
_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)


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
    except _Refused as exc:
        raise InputError(f"{where}: {exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{where}: not valid YAML: {clip(str(exc), 300)}") from None
    except RecursionError:
        raise InputError(f"{where}: nested too deep to be a katanad document") from None
    except (ValueError, OverflowError) as exc:  # a constructor's: 2024-13-45 is no date
        raise InputError(f"{where}: not valid YAML: {clip(str(exc), 300)}") from None


def read_yaml(path: Path) -> Any:
    """A YAML file's document (bounded: ``load_yaml``); unreadable, oversized or invalid files
    are an InputError naming them. Only a regular file is read, and no more of it than the
    limit: a FIFO or a device (``/dev/zero``) named as a plan is refused at once, not read for
    ever (``katanad.drivers.files``)."""
    try:
        data = read_bounded(path, MAX_DOCUMENT_BYTES, "a document katanad reads")
    except FileRefusedError as exc:
        raise InputError(f"{path}: {exc}") from None
    return load_yaml(data, str(path))
