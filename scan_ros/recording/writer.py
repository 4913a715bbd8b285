"""Crash-safe MCAP recording of a run: one finished MCAP file per step, merged at the end.

Why segments: an MCAP file is only complete (summary, footer) once ``finish()`` ran, and a
``kill -9`` or power cut never runs it. So the recording rolls over to a new file at every
step boundary: each finished segment is a complete, indexed MCAP that ``ros2 bag``,
Foxglove and the ``mcap`` readers open on their own, and a crash loses only the segment
in progress. A segment is written as ``<name>.mcap.part`` and renamed to ``<name>.mcap``
after it is finished and fsync'ed, so no file with the final name is ever truncated.
On every orderly exit path (end of run, abort, Ctrl-C) :meth:`SegmentedMcapWriter.close`
also merges the segments into one ``run.mcap`` for convenience; :func:`merge_segments`
does the same after a crash.

The files follow rosbag2's MCAP conventions: profile ``ros2``, schemas named
``pkg/msg/Type`` with encoding ``ros2msg`` and the full definition text, channels with
message encoding ``cdr`` and the metadata key ``offered_qos_profiles``.
Nothing here imports rclpy.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from scan_ros.recording.msgdefs import full_type_name, message_definition

SEGMENT_DIR = 'segments'
MERGED_NAME = 'run.mcap'
PART_SUFFIX = '.part'
PROFILE = 'ros2'
METADATA_NAME = 'scan_ros'   # never 'rosbag2': rosbag2 reads that record as its own metadata


class RecordingError(RuntimeError):
    """The recording cannot be written (one line naming the file and the problem)."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@dataclass
class _Segment:
    name: str
    part_path: Path
    final_path: Path
    stream: object
    writer: Writer
    schemas: dict[str, int]
    channels: dict[tuple[str, str], int]
    messages: int = 0


class SegmentedMcapWriter:
    """Writes the messages of a run into ``<directory>/segments/NNNN_<name>.mcap`` files.

    Thread-safe: subscription callbacks of a multi-threaded executor may call :meth:`write`
    concurrently with the protocol thread calling :meth:`start_segment`.
    Messages written before the first segment open one named ``start``; messages after
    :meth:`close` are counted in :attr:`dropped` and discarded.
    """

    def __init__(self, directory: str | os.PathLike, *, compression: str = 'zstd',
                 chunk_size: int = 1 << 20, metadata: dict[str, str] | None = None) -> None:
        self.directory = Path(directory)
        self.segment_dir = self.directory / SEGMENT_DIR
        try:
            self.segment_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f'{self.segment_dir}: cannot create ({exc.strerror})') from None
        choices = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                   'none': CompressionType.NONE}
        if compression not in choices:
            raise RecordingError(f'compression {compression!r} is not one of zstd, lz4, none')
        self._compression = choices[compression]
        self._chunk_size = int(chunk_size)
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._lock = threading.Lock()
        self._segment: _Segment | None = None
        self._index = len(list(self.segment_dir.glob('*.mcap*')))
        self._definitions: dict[str, str] = {}
        self._sequences: dict[str, int] = {}
        self._closed = False
        self.dropped = 0
        self.messages = 0
        self.segments: list[Path] = []

    # -- segments ---------------------------------------------------------------------------
    def start_segment(self, name: str, metadata: dict[str, str] | None = None) -> Path:
        """Finish the segment in progress (if any) and open a new one; returns its path."""
        with self._lock:
            if self._closed:
                raise RecordingError(f'{self.directory}: recording already closed')
            self._finish_locked()
            return self._open_locked(name, metadata)

    def end_segment(self) -> Path | None:
        """Finish the segment in progress; the next :meth:`write` opens a new one."""
        with self._lock:
            return self._finish_locked()

    def _open_locked(self, name: str, metadata: dict[str, str] | None) -> Path:
        safe = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name) or 'segment'
        stem = f'{self._index:04d}_{safe}'
        self._index += 1
        final = self.segment_dir / f'{stem}.mcap'
        part = self.segment_dir / f'{stem}.mcap{PART_SUFFIX}'
        try:
            stream = open(part, 'wb')  # noqa: SIM115 - closed in _finish_locked
        except OSError as exc:
            raise RecordingError(f'{part}: cannot open for writing ({exc.strerror})') from None
        writer = Writer(stream, chunk_size=self._chunk_size, compression=self._compression)
        writer.start(profile=PROFILE, library='scan_ros')
        meta = dict(self._metadata)
        meta.update({'segment': safe, 'started_unix_ns': str(time.time_ns())})
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        writer.add_metadata(METADATA_NAME, meta)
        self._segment = _Segment(safe, part, final, stream, writer, {}, {})
        return final

    def _finish_locked(self) -> Path | None:
        seg = self._segment
        if seg is None:
            return None
        self._segment = None
        try:
            seg.writer.finish()
            seg.stream.flush()
            os.fsync(seg.stream.fileno())
            seg.stream.close()
            os.replace(seg.part_path, seg.final_path)
            _fsync_dir(self.segment_dir)
        except OSError as exc:
            raise RecordingError(f'{seg.part_path}: cannot finish ({exc.strerror})') from None
        self.segments.append(seg.final_path)
        return seg.final_path

    # -- messages ---------------------------------------------------------------------------
    def definition(self, type_name: str) -> str:
        """The cached ``ros2msg`` text of ``type_name`` (raises DefinitionError)."""
        full = full_type_name(type_name)
        if full not in self._definitions:
            self._definitions[full] = message_definition(full)
        return self._definitions[full]

    def write(self, topic: str, type_name: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None, qos_profiles: str = '') -> bool:
        """Write one CDR-serialized message; returns False if the recording is closed."""
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        publish_time = log_time if not publish_time_ns else int(publish_time_ns)
        full = full_type_name(type_name)
        definition = self.definition(full)
        with self._lock:
            if self._closed:
                self.dropped += 1
                return False
            if self._segment is None:
                self._open_locked('start', None)
            seg = self._segment
            schema_id = seg.schemas.get(full)
            if schema_id is None:
                schema_id = seg.writer.register_schema(
                    name=full, encoding='ros2msg', data=definition.encode('utf-8'))
                seg.schemas[full] = schema_id
            key = (topic, full)
            channel_id = seg.channels.get(key)
            if channel_id is None:
                meta = {'offered_qos_profiles': qos_profiles} if qos_profiles else {}
                channel_id = seg.writer.register_channel(
                    topic=topic, message_encoding='cdr', schema_id=schema_id, metadata=meta)
                seg.channels[key] = channel_id
            sequence = self._sequences.get(topic, 0)
            self._sequences[topic] = sequence + 1
            seg.writer.add_message(channel_id=channel_id, log_time=log_time, data=bytes(data),
                                   publish_time=publish_time, sequence=sequence)
            seg.messages += 1
            self.messages += 1
        return True

    # -- end --------------------------------------------------------------------------------
    def close(self, merge: bool = True) -> Path | None:
        """Finish the segment in progress and (by default) merge all into ``run.mcap``.

        Safe to call more than once; returns the merged file (or None without merging).
        """
        with self._lock:
            if self._closed:
                merged = self.directory / MERGED_NAME
                return merged if merged.exists() else None
            self._closed = True
            self._finish_locked()
        if merge:
            return merge_segments(self.directory)
        return None


def segment_files(directory: str | os.PathLike) -> list[Path]:
    """Finished segment files of a run, in recording order (``.part`` files excluded)."""
    seg_dir = Path(directory) / SEGMENT_DIR
    return sorted(p for p in seg_dir.glob('*.mcap') if p.is_file())


def merge_segments(directory: str | os.PathLike, output: str | os.PathLike | None = None,
                   compression: str = 'zstd') -> Path:
    """Merge the finished segments of a run into one MCAP (default ``<run>/run.mcap``).

    Schemas, channels (with their metadata) and messages are copied as they are; the
    per-segment ``scan_ros`` metadata records are kept. Written to a ``.part`` file and
    renamed, so an interrupted merge leaves no truncated ``run.mcap``.
    """
    directory = Path(directory)
    out = Path(output) if output is not None else directory / MERGED_NAME
    part = out.with_name(out.name + PART_SUFFIX)
    comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
            'none': CompressionType.NONE}[compression]
    with open(part, 'wb') as stream:
        writer = Writer(stream, compression=comp)
        writer.start(profile=PROFILE, library='scan_ros')
        schemas: dict[tuple[str, str, bytes], int] = {}
        channels: dict[tuple[str, int, tuple], int] = {}
        for path in segment_files(directory):
            with open(path, 'rb') as src:
                reader = make_reader(src)
                for record in reader.iter_metadata():
                    writer.add_metadata(record.name, dict(record.metadata))
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    skey = (schema.name, schema.encoding, bytes(schema.data))
                    if skey not in schemas:
                        schemas[skey] = writer.register_schema(
                            name=schema.name, encoding=schema.encoding, data=schema.data)
                    sid = schemas[skey]
                    ckey = (channel.topic, sid, tuple(sorted(channel.metadata.items())))
                    if ckey not in channels:
                        channels[ckey] = writer.register_channel(
                            topic=channel.topic, message_encoding=channel.message_encoding,
                            schema_id=sid, metadata=dict(channel.metadata))
                    writer.add_message(channel_id=channels[ckey], log_time=message.log_time,
                                       data=message.data, publish_time=message.publish_time,
                                       sequence=message.sequence)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(part, out)
    _fsync_dir(out.parent)
    return out
