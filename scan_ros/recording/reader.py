"""Read a run's recording back: the merged ``run.mcap`` or, after a crash, its segments."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from scan_ros.recording.writer import MERGED_NAME, segment_files


@dataclass
class RecordedMessage:
    topic: str
    type_name: str          # pkg/msg/Type
    log_time_ns: int
    publish_time_ns: int
    data: bytes             # CDR
    qos_profiles: str       # channel metadata offered_qos_profiles ('' if none)


def recording_files(run_dir: str | os.PathLike) -> list[Path]:
    """``run.mcap`` if the run was closed in order, else its finished segments."""
    run_dir = Path(run_dir)
    merged = run_dir / MERGED_NAME
    if merged.is_file():
        return [merged]
    return segment_files(run_dir)


def iter_recording(run_dir: str | os.PathLike,
                   topics: list[str] | None = None) -> Iterator[RecordedMessage]:
    """Every recorded message (raw CDR) in recording order."""
    for path in recording_files(run_dir):
        with open(path, 'rb') as stream:
            reader = make_reader(stream)
            for schema, channel, message in reader.iter_messages(topics=topics):
                yield RecordedMessage(
                    topic=channel.topic, type_name=schema.name if schema else '',
                    log_time_ns=message.log_time, publish_time_ns=message.publish_time,
                    data=bytes(message.data),
                    qos_profiles=channel.metadata.get('offered_qos_profiles', ''))


def iter_decoded(run_dir: str | os.PathLike,
                 topics: list[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_time_ns, decoded message) using the embedded definitions only.

    Decoding goes through ``mcap_ros2``'s dynamic decoder, i.e. only the schema text in
    the file, as Foxglove and other ROS-free tools do.
    """
    from mcap_ros2.decoder import DecoderFactory

    for path in recording_files(run_dir):
        with open(path, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=topics):
                yield channel.topic, message.log_time, decoded
