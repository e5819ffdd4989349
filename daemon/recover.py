"""Salvage an MCAP file cut off mid-write (power cut, ``kill -9``, disk full).

Such a file has no summary, index or footer, so the seeking reader refuses it. Its records are
still there up to the last complete chunk: scan them linearly, stop at the first damaged or
truncated record, and write every message, schema, channel, metadata record and attachment found
into a new, normal MCAP file with summary and index.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from daemon.mcap_log import RECORD_SIZE_LIMIT


class RecoverError(ValueError):
    """The file cannot be recovered at all (not an MCAP, empty); the message says why."""


@dataclass
class RecoveryReport:
    source: Path
    output: Path
    bytes_total: int
    messages: dict[str, int] = field(default_factory=dict)
    metadata_records: int = 0
    attachments: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    #: Why the scan stopped: "complete file" or the damage found (truncated chunk, bad record...).
    stopped_at: str = "complete file"

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    def text(self) -> str:
        span = ""
        if self.first_log_time_ns is not None:
            span = f", {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.3f} s of log time"
        lines = [f"recovered {self.total_messages} messages{span} from {self.source} "
                 f"({self.bytes_total} bytes) into {self.output}"]
        lines += [f"  {topic}: {n}" for topic, n in sorted(self.messages.items())]
        lines.append(f"  metadata records: {self.metadata_records}, attachments: {self.attachments}")
        lines.append(f"  scan ended: {self.stopped_at}"
                     + ("" if self.stopped_at == "complete file"
                        else " — what followed it (at most the last unflushed second) is lost"))
        return "\n".join(lines)


def recover(source: str | Path, output: str | Path | None = None) -> RecoveryReport:
    """Rewrite what is readable in ``source`` into ``output`` (default ``NAME.recovered.mcap``)."""
    source = Path(source)
    if not source.is_file():
        raise RecoverError(f"{source} does not exist or is not a file")
    output = Path(output) if output is not None else source.with_suffix(".recovered.mcap")
    if output.resolve() == source.resolve():
        raise RecoverError("the output must be a new file, not the damaged one; give -o OTHER.mcap")
    report = RecoveryReport(source=source, output=output, bytes_total=source.stat().st_size)
    with open(source, "rb") as f:
        magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise RecoverError(f"{source} is not an MCAP file (it does not start with the MCAP magic)")
        f.seek(0)
        tmp = output.with_name(output.name + ".part")
        with open(tmp, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile="", library="strainwatch recover")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            topics: dict[int, str] = {}
            try:
                for record in StreamReader(f, emit_chunks=False,
                                           record_size_limit=RECORD_SIZE_LIMIT).records:
                    if isinstance(record, Schema):
                        if record.id not in schema_ids:
                            schema_ids[record.id] = writer.register_schema(
                                record.name, record.encoding, record.data)
                    elif isinstance(record, Channel):
                        if record.id not in channel_ids:
                            channel_ids[record.id] = writer.register_channel(
                                record.topic, record.message_encoding,
                                schema_ids.get(record.schema_id, 0), record.metadata)
                            topics[record.id] = record.topic
                    elif isinstance(record, Message):
                        if record.channel_id not in channel_ids:
                            continue  # its channel record was lost: it cannot be decoded
                        writer.add_message(channel_ids[record.channel_id], record.log_time,
                                           record.data, record.publish_time, record.sequence)
                        topic = topics[record.channel_id]
                        report.messages[topic] = report.messages.get(topic, 0) + 1
                        if report.first_log_time_ns is None or record.log_time < report.first_log_time_ns:
                            report.first_log_time_ns = record.log_time
                        if report.last_log_time_ns is None or record.log_time > report.last_log_time_ns:
                            report.last_log_time_ns = record.log_time
                    elif isinstance(record, Metadata):
                        writer.add_metadata(record.name, record.metadata)
                        report.metadata_records += 1
                    elif isinstance(record, Attachment):
                        writer.add_attachment(record.create_time, record.log_time, record.name,
                                              record.media_type, record.data)
                        report.attachments += 1
            except Exception as err:  # any damage ends the scan; everything before it is kept
                report.stopped_at = f"{type(err).__name__}: {err}".strip().rstrip(":")
            writer.finish()
        os.replace(tmp, output)
    return report
