"""Campaign recordings as the mcap library's own readers check them: the data section CRC in
DataEnd, chunk CRCs, the summary, and per-channel message sequence numbers."""

from __future__ import annotations

import zlib
from collections import defaultdict
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Footer, Message
from mcap.stream_reader import CRCValidationError, StreamReader

from katanad.payloads import campaign_event
from katanad.recording.pose_record import PoseRecord
from katanad.recording.writer import CampaignRecorder

POSES = 6
FRAMES = 5


def pose(i: int) -> dict[str, object]:
    return {
        "pose_index": i,
        "q_deg": [i, 10, 20, -30, 40],
        "encoder": [0] * 5,
        "position_mm": [300, -200, 100],
        "orientation_deg": None,
        "samples": FRAMES,
        "std_mm": [0.01, 0.01, 0.01],
    }


def record(path: Path, poses: int = POSES) -> None:
    """A campaign's shape: per pose, tracker frames, the joint state, then the pose (flushed)."""
    with CampaignRecorder(path, {"plan": {"robot": "katana-test"}}) as rec:
        rec.event(campaign_event("started", "acquisition"))
        for i in range(poses):
            for f in range(FRAMES):
                rec.write("/tracker/frames", {"frame": i * FRAMES + f, "valid": True})
            rec.write("/katana/joints", {"q_deg": [i] * 5, "encoder": [0] * 5, "moving": False})
            rec.pose(PoseRecord.from_json(pose(i)))
        rec.event(campaign_event("done", "acquisition complete"))


def test_data_section_crc_is_written_and_checked(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    record(path)
    blob = path.read_bytes()
    records = list(StreamReader(path.open("rb"), validate_crcs=True).records)
    (end,) = [r for r in records if isinstance(r, DataEnd)]
    (footer,) = [r for r in records if isinstance(r, Footer)]
    assert end.data_section_crc != 0  # 0 would mean "no CRC" to every reader
    # The data section: from the magic up to DataEnd (opcode, length, CRC: 13 bytes), which
    # ends right where the summary starts.
    assert end.data_section_crc == zlib.crc32(blob[: footer.summary_start - 13])
    # One byte changed outside any chunk (the header's library name): only that CRC covers it.
    damaged = tmp_path / "damaged.mcap"
    at = blob.index(b"katanad")
    damaged.write_bytes(blob[:at] + b"K" + blob[at + 1 :])
    with pytest.raises(CRCValidationError):
        list(StreamReader(damaged.open("rb"), validate_crcs=True).records)


def test_every_message_has_its_channels_next_sequence_number(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    record(path)
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        sequences: dict[str, list[int]] = defaultdict(list)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            sequences[channel.topic].append(message.sequence)
    assert summary.statistics.message_count == sum(len(s) for s in sequences.values())
    assert {topic: len(s) for topic, s in sequences.items()} == {
        "/campaign/events": 2,
        "/tracker/frames": POSES * FRAMES,
        "/katana/joints": POSES,
        "/campaign/poses": POSES,
    }
    for seq in sequences.values():
        assert seq == list(range(1, len(seq) + 1))


def test_a_cut_recording_keeps_contiguous_sequences(tmp_path: Path) -> None:
    """Crash safety is unchanged: a file cut mid-chunk (no DataEnd) still reads record by record,
    and the sequence numbers of what survives have no gap."""
    path = tmp_path / "c.mcap"
    record(path)
    blob = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[: len(blob) * 2 // 3])
    channels: dict[int, str] = {}
    sequences: dict[str, list[int]] = defaultdict(list)
    with pytest.raises(EndOfFile):
        for r in StreamReader(cut.open("rb"), validate_crcs=True).records:
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                sequences[channels[r.channel_id]].append(r.sequence)
    assert len(sequences["/campaign/poses"]) >= 2
    for seq in sequences.values():
        assert seq == list(range(1, len(seq) + 1))
