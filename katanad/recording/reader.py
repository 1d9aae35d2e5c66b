"""Reading campaign recordings back, including ones cut short by a crash.

The file is read record by record from the start (no reliance on the summary at the end), and a
record cut off by the end of the file, or a chunk whose CRC does not match, ends the reading
there: everything before it is kept and ``truncated`` says so.

Only katanad's own channels (``writer.TOPICS``, what a campaign shows a viewer among them:
``/robot_description``, ``/campaign/residuals``, ``/campaign/residual_mm``) are decoded; another
program's channels in the same file are counted and skipped (``foreign``). A message on katanad's channels that is not JSON, or a pose
record that does not conform to its schema, is reported in ``bad`` by file, topic and sequence
and left out; every good record around it is kept.
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from katanad.errors import InputError
from katanad.recording.pose_record import PoseRecord
from katanad.recording.writer import TOPICS

POSES_TOPIC = "/campaign/poses"

_MAGIC = b"\x89MCAP0\r\n"  # the MCAP file magic (spec: 8 bytes)


@dataclass
class Recording:
    """The messages of one or more MCAP segments, by topic, in file order."""

    paths: list[Path]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: dict[str, list[Any]] = field(default_factory=dict)
    truncated: list[Path] = field(default_factory=list)
    #: Conforming ``/campaign/poses`` records, in file order.
    records: list[PoseRecord] = field(default_factory=list)
    #: What was left out, one line each: ``<file>: <topic> sequence <n>: <why>``.
    bad: list[str] = field(default_factory=list)
    #: Messages on channels that are not katanad's, by topic (skipped, not an error).
    foreign: dict[str, int] = field(default_factory=dict)

    def topic(self, name: str) -> list[Any]:
        return self.messages.get(name, [])

    def pose_records(self) -> list[PoseRecord]:
        """Completed poses, one per pose index (a re-measured pose keeps its last record), in
        index order."""
        by_index = {record.pose_index: record for record in self.records}
        return [by_index[i] for i in sorted(by_index)]

    @property
    def poses(self) -> list[dict[str, Any]]:
        """``pose_records()`` as their ``/campaign/poses`` messages."""
        return [record.to_json() for record in self.pose_records()]


def _keep(recording: Recording, path: Path, topic: str, message: Message) -> None:
    """Decode one message on a katanad channel; a bad one goes to ``recording.bad``."""
    where = f"{path}: {topic} sequence {message.sequence}"
    try:
        doc = json.loads(message.data)
    except (ValueError, UnicodeDecodeError):
        recording.bad.append(f"{where}: not a JSON message")
        return
    if topic == POSES_TOPIC:
        try:
            recording.records.append(PoseRecord.from_json(doc, where))
        except InputError as exc:
            recording.bad.append(str(exc))
            return
    recording.messages.setdefault(topic, []).append(doc)


def _read_segment(path: Path, recording: Recording) -> None:
    channels: dict[int, str] = {}
    complete = False
    try:
        with path.open("rb") as handle:
            head = handle.read(len(_MAGIC))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if head != _MAGIC:
        if _MAGIC.startswith(head):
            # Killed between creating the segment and its first flush: a recording of nothing.
            recording.truncated.append(path)
            return
        raise InputError(f"{path}: not an MCAP recording (no MCAP magic at the start)")
    try:
        # From memory: a corrupted length inside a record then reads what is there, where a
        # file's read(n) would first allocate n bytes (a MemoryError for a 2**63 length).
        data = io.BytesIO(path.read_bytes())
        # No record can be longer than the file: a corrupted length must not allocate more.
        limit = max(len(data.getbuffer()), 1)
        for record in StreamReader(data, validate_crcs=True, record_size_limit=limit).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in channels:
                topic = channels[record.channel_id]
                if topic in TOPICS:
                    _keep(recording, path, topic, record)
                else:
                    recording.foreign[topic] = recording.foreign.get(topic, 0) + 1
            elif isinstance(record, Metadata):
                recording.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                complete = True
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (McapError, EOFError, struct.error, ValueError):
        # An MCAP file cut or damaged part-way: keep what came before (reported as truncated).
        pass
    if not complete:
        recording.truncated.append(path)


def read_recording(*paths: Path) -> Recording:
    """Read one or more segments of a campaign (a resumed campaign has several)."""
    recording = Recording(list(paths))
    for path in paths:
        _read_segment(path, recording)
    return recording


def campaign_segments(path: Path) -> list[Path]:
    """The MCAP files of a campaign: the file itself, or every ``*.mcap`` of a directory."""
    if path.is_dir():
        segments = sorted(path.glob("*.mcap"))
        if not segments:
            raise InputError(f"{path}: no .mcap recording in this directory")
        return segments
    return [path]
