"""One MCAP file per campaign, written as it happens (docs/ARCHITECTURE.md §8).

Messages are JSON on channels whose JSON Schemas live in ``protocols/schemas``. The recorder
flushes the chunk in progress and fsyncs after every completed pose (and every event), so a
crash, even SIGKILL, loses at most the pose being measured; ``reader.read_recording`` recovers
every flushed message from a file that never got its footer.

A campaign's recorder also records what its messages show a viewer (``scene.CampaignScene``:
``/robot_description``, ``/campaign/residuals``, ``/campaign/residual_mm``), each just before the
message it follows from and in the same chunk, so the flush that keeps a pose keeps its marker.

Every message carries a per-channel sequence number (1, 2, ... in each file) and the file's
DataEnd the CRC of its data section. Chunks are not compressed, by measurement (issue 16): a
118-pose campaign at 50 tracker frames per pose (6303 messages) is 2.10 MB plain and 0.73 MB with
zstd, but writing costs the same (12.4 vs 12.7 ms per pose, the per-pose fsync dominates), and
with zstd a damaged chunk stops ``reader.read_recording`` with a decompression error (or a
MemoryError from a corrupted uncompressed size) instead of keeping the poses before it.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from mcap.writer import CompressionType, Writer

from katanad.errors import FaultError
from katanad.recording.pose_record import SCHEMA as POSE_SCHEMA
from katanad.recording.pose_record import PoseRecord

if TYPE_CHECKING:
    from katanad.recording.scene import CampaignScene

#: topic -> JSON Schema name (file ``protocols/schemas/<name>.json``).
TOPICS: Mapping[str, str] = {
    "/campaign/poses": POSE_SCHEMA,
    "/katana/joints": "katanad.JointState",
    "/tracker/frames": "katanad.TrackerFrame",
    "/campaign/events": "katanad.CampaignEvent",
    "/arm/parameters": "katanad.ArmParameters",
    "/calibration/result": "katanad.CalibrationResult",
    "/campaign/verification": "katanad.VerificationPose",
    "/iso9283/attained": "katanad.Iso9283Attained",
    "/tf": "foxglove.FrameTransform",
    # What the messages above show a viewer (scene.CampaignScene), as the live view has them.
    "/robot_description": "katanad.RobotDescription",
    "/campaign/residuals": "foxglove.SceneUpdate",
    "/campaign/residual_mm": "katanad.Residuals",
    "/arm/frames": "foxglove.FrameTransforms",
}


def schema_text(name: str) -> str:
    """The JSON Schema of a channel or payload, from ``protocols/schemas``."""
    return (
        resources.files("katanad.protocols.schemas")
        .joinpath(f"{name}.json")
        .read_text(encoding="utf-8")
    )


class CampaignRecorder:
    """Writes a campaign's MCAP file; a context manager that always finishes the file. With a
    ``scene``, each message is preceded by what it shows a viewer."""

    def __init__(
        self,
        path: Path,
        metadata: Mapping[str, Mapping[str, str]],
        tap: Callable[[str, Mapping[str, Any]], None] | None = None,
        scene: CampaignScene | None = None,
    ) -> None:
        self.path = path
        #: told every message once it is written (``CampaignTelemetry.tap``: the live view)
        self._tap = tap
        self._scene = scene
        try:
            # Never appended to: a resumed campaign writes its next segment to a new file.
            self._stream: IO[bytes] = path.open("xb")
        except OSError as exc:
            raise FaultError(f"{path}: cannot open the recording: {exc.strerror or exc}") from None
        # The data section CRC (in DataEnd) lets a reader check the file end to end. No chunk
        # compression: see the module docstring.
        self._writer = Writer(
            self._stream,
            compression=CompressionType.NONE,
            chunk_size=256 * 1024,
            enable_data_crcs=True,
        )
        self._writer.start(profile="", library="katanad")
        self._channels: dict[str, int] = {}
        # MCAP sequence numbers: per channel, from 1 (0 means "not set" to readers).
        self._sequence: dict[int, int] = {}
        for topic, schema in TOPICS.items():
            schema_id = self._writer.register_schema(
                schema, "jsonschema", schema_text(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        for name, data in metadata.items():
            self._writer.add_metadata(name, dict(data))
        self._closed = False
        self.flush()

    def write(self, topic: str, message: Mapping[str, Any], stamp: float | None = None) -> None:
        """Record one message on ``topic`` (a key of ``TOPICS``), after what it shows a viewer:
        told of a write, a listener (the live view) finds the URDF already the written one's."""
        ns = int((time.time() if stamp is None else stamp) * 1e9)
        if self._scene is not None:
            for shown_topic, shown in self._scene.shown(topic, message):
                self._add(shown_topic, shown, ns)
        self._add(topic, message, ns)

    def _add(self, topic: str, message: Mapping[str, Any], ns: int) -> None:
        data = json.dumps(message, separators=(",", ":")).encode()
        channel = self._channels[topic]
        sequence = self._sequence.get(channel, 0) + 1
        self._sequence[channel] = sequence
        self._writer.add_message(
            channel, log_time=ns, data=data, publish_time=ns, sequence=sequence
        )
        if self._tap is not None:
            self._tap(topic, message)

    def flush(self) -> None:
        """Everything so far to disk (chunk closed, stream flushed, fsync)."""
        self._writer.flush()
        os.fsync(self._stream.fileno())

    def pose(self, record: PoseRecord) -> None:
        """A completed pose: recorded and flushed at once."""
        self.write("/campaign/poses", record.to_json())
        self.flush()

    def event(self, event: Mapping[str, Any]) -> None:
        """A ``katanad.CampaignEvent`` (``payloads.campaign_event``): recorded and flushed at once."""
        self.write("/campaign/events", event)
        self.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()

    def __enter__(self) -> CampaignRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
