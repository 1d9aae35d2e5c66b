"""Reading campaign recordings back, including ones cut short by a crash.

The file is read record by record from the start (no reliance on the summary at the end), and a
record cut off by the end of the file, or a chunk whose CRC does not match, ends the reading
there: everything before it is kept and ``truncated`` says so.
"""

from __future__ import annotations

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

_MAGIC = b"\x89MCAP0\r\n"  # the MCAP file magic (spec: 8 bytes)


@dataclass
class Recording:
    """The messages of one or more MCAP segments, by topic, in file order."""

    paths: list[Path]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    truncated: list[Path] = field(default_factory=list)

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    def pose_records(self) -> list[PoseRecord]:
        """Completed poses, one per pose index (a re-measured pose keeps its last record), in
        index order; InputError naming the recording, the message and the field if one does
        not conform to ``katanad.CampaignPose``."""
        where = ", ".join(str(p) for p in self.paths)
        by_index: dict[int, PoseRecord] = {}
        for n, message in enumerate(self.topic("/campaign/poses"), start=1):
            record = PoseRecord.from_json(message, f"{where}: /campaign/poses: message {n}")
            by_index[record.pose_index] = record
        return [by_index[i] for i in sorted(by_index)]

    @property
    def poses(self) -> list[dict[str, Any]]:
        """``pose_records()`` as their ``/campaign/poses`` messages."""
        return [record.to_json() for record in self.pose_records()]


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
        with path.open("rb") as handle:
            # No record can be longer than the file: a corrupted length must not allocate more.
            limit = max(path.stat().st_size, 1)
            for record in StreamReader(handle, validate_crcs=True, record_size_limit=limit).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    message = json.loads(record.data)
                    recording.messages.setdefault(channels[record.channel_id], []).append(message)
                elif isinstance(record, Metadata):
                    recording.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    complete = True
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (McapError, EOFError, struct.error, ValueError, UnicodeDecodeError):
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
