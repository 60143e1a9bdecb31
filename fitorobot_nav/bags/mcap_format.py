"""The MCAP container of a bag, over the ``mcap`` library (no encodings here: see ``ros2``).

Writing: chunked, chunk CRCs, message indexes, the summary section (schemas, channels,
statistics, chunk indexes, summary offsets), metadata records. The file is written under
``NAME.part`` and renamed to ``NAME`` only by :meth:`BagWriter.close`, so an interrupted
recording never leaves a half-written bag under the final name.

Reading: :class:`BagReader` streams the records in file order (the order they were
recorded in), validating chunk CRCs with the mcap library's parser; a damaged record (a
chunk with a bad CRC, an undecodable record) is skipped and the scan goes on (a corrupt
record length is crossed through the summary's chunk index) until the footer or the end
of a truncated file; :class:`ReadReport` then says how much was read and what was lost,
per topic.
"""

from __future__ import annotations

import io
import json
import os
import zlib
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, Iterator, Mapping

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Message, MessageIndex, Metadata, Schema
from mcap.writer import MCAP0_MAGIC as MCAP_MAGIC
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

PART_SUFFIX = ".part"
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _version(pkg: str) -> str:
    try:
        return version(pkg)
    except PackageNotFoundError:
        return "unknown"


def part_path(path: Path | str) -> Path:
    p = Path(path)
    return p.with_name(p.name + PART_SUFFIX)


class BagWriter:
    """One MCAP file: schemas and channels registered once, messages appended in order.

    Chunks of 768 KiB (the C++ McapWriter default that rosbag2 uses), compressed (zstd by
    default; rosbag2 writes uncompressed chunks unless configured, every reader handles both).
    """

    def __init__(self, path: Path | str, *, profile: str, compression: str = "zstd",
                 chunk_size: int = 768 * 1024, metadata: Mapping[str, Mapping[str, str]] | None = None) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r} not one of {', '.join(COMPRESSIONS)}")
        self.path = Path(path)
        self.tmp_path = part_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[bytes] = open(self.tmp_path, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=COMPRESSIONS[compression], enable_crcs=True)
        self._w.start(profile=profile, library=f"fitorobot-nav {_version('fitorobot-nav')}, mcap-python {_version('mcap')}")
        for name, data in (metadata or {}).items():
            self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._schemas: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.payload_bytes = 0
        self.last_log_time_ns: int | None = None
        self.closed = False

    def add_channel(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                    message_encoding: str, metadata: Mapping[str, str]) -> int:
        sid = self._schemas.get(schema_name)
        if sid is None:
            sid = self._schemas[schema_name] = self._w.register_schema(schema_name, schema_encoding, schema_data)
        cid = self._w.register_channel(topic, message_encoding, sid, dict(metadata))
        self._seq[cid] = 0
        return cid

    def write(self, channel_id: int, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        """Append one message; ``sequence`` counts the channel's messages from 1 (gaps show loss)."""
        self._seq[channel_id] += 1
        self._w.add_message(channel_id, log_time=log_time_ns, data=data, publish_time=publish_time_ns,
                            sequence=self._seq[channel_id])
        self.messages += 1
        self.payload_bytes += len(data)
        self.last_log_time_ns = log_time_ns

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Append a metadata record (between chunks; indexed in the summary)."""
        self._w.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def file_bytes(self) -> int:
        """Bytes on disk so far (the chunk being filled is not counted until it is written)."""
        return self._f.tell()

    def _finish(self) -> None:
        if not self.closed:
            self._w.finish()
            self._f.close()
            self.closed = True

    def close(self) -> Path:
        """Write the summary section and move the file to its final name."""
        self._finish()
        os.replace(self.tmp_path, self.path)
        return self.path

    def abort(self) -> Path:
        """Complete the file (summary included) but keep it under the temporary name."""
        try:
            self._finish()
        except Exception:  # a broken writer: what is on disk stays for reading up to the damage
            self._f.close()
            self.closed = True
        return self.tmp_path


@dataclass
class RawMessage:
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    schema_encoding: str = ""
    schema_data: bytes = b""  # the schema's text (ros2msg): checked against the type, not only the name


class NotABag(ValueError):
    """The path is no MCAP file (a directory, an empty file, another format)."""


@dataclass
class ReadReport:
    """How much of a bag was read, and what was lost."""

    path: str
    file_bytes: int
    good_bytes: int = 0  # the file up to the end of the last intact chunk read
    messages_read: int = 0
    last_log_time_ns: int | None = None
    first_log_time_ns: int | None = None
    complete: bool = False  # every record up to the footer read with valid CRCs
    error: str | None = None  # what stopped the reading
    summary_message_count: int | None = None  # from the Statistics record, if it is readable
    summary_end_time_ns: int | None = None
    per_topic_read: dict[str, int] = field(default_factory=dict)
    per_topic_expected: dict[str, int] | None = None
    damaged_chunks: list[str] = field(default_factory=list)  # what was skipped, and where
    per_topic_lost: dict[str, int] = field(default_factory=dict)  # from the message indexes of skipped chunks

    @property
    def damaged(self) -> bool:
        return not self.complete or bool(self.damaged_chunks) or (self.summary_message_count is not None
                                     and self.summary_message_count != self.messages_read)

    @property
    def messages_lost(self) -> int | None:
        if self.summary_message_count is None:
            return None
        return max(0, self.summary_message_count - self.messages_read)

    def lost_per_topic(self) -> dict[str, int]:
        """Messages lost per topic: expected (summary statistics) minus read, else what the
        message indexes of the skipped chunks list."""
        if self.per_topic_expected is not None:
            lost = {t: n - self.per_topic_read.get(t, 0) for t, n in self.per_topic_expected.items()}
            return {t: n for t, n in sorted(lost.items()) if n > 0}
        return dict(sorted(self.per_topic_lost.items()))

    def describe(self) -> str:
        t = "-" if self.last_log_time_ns is None else f"{self.last_log_time_ns / 1e9:.3f} s"
        if not self.damaged:
            return f"{self.path}: complete, {self.messages_read} messages up to t = {t}"
        lost = (f"{self.messages_lost} of {self.summary_message_count} messages lost (summary statistics)"
                if self.summary_message_count is not None else
                "the summary is missing, so the number of lost messages is unknown")
        per = self.lost_per_topic()
        if per:
            lost += " (" + ", ".join(f"{t} {n}" for t, n in per.items()) + ")"
        end = "" if self.summary_end_time_ns is None else f" of {self.summary_end_time_ns / 1e9:.3f} s"
        return (f"{self.path}: damaged ({self.error or 'summary disagrees with the data'}); read "
                f"{self.messages_read} messages up to t = {t}{end}, {self.good_bytes} of {self.file_bytes} bytes "
                f"({100.0 * self.good_bytes / max(1, self.file_bytes):.1f} %); {lost}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "complete": not self.damaged, "error": self.error,
            "file_bytes": self.file_bytes, "good_bytes": self.good_bytes,
            "messages_read": self.messages_read, "messages_expected": self.summary_message_count,
            "messages_lost": self.messages_lost,
            "first_log_time_s": None if self.first_log_time_ns is None else self.first_log_time_ns / 1e9,
            "last_log_time_s": None if self.last_log_time_ns is None else self.last_log_time_ns / 1e9,
            "per_topic_read": dict(sorted(self.per_topic_read.items())),
            "per_topic_expected": None if self.per_topic_expected is None else dict(sorted(self.per_topic_expected.items())),
            "per_topic_lost": self.lost_per_topic(),
            "damaged_chunks": list(self.damaged_chunks),
            "message": self.describe(),
        }


class _Counting:
    """File wrapper that knows how many bytes the stream reader consumed."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f, self.pos = f, 0

    def read(self, n: int = -1) -> bytes:
        b = self._f.read(n)
        self.pos += len(b)
        return b


class BagReader:
    """Sequential reader of one MCAP file that survives damage.

    ``header``/``metadata`` are available after :meth:`scan_head`; :meth:`messages`
    yields every message in file order and fills :attr:`report` as it goes.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            inside = sorted(p.name for p in self.path.glob("*.mcap"))
            hint = (f": give the file, e.g. {self.path / inside[0]}" if inside else
                    " (no .mcap file in it)")
            raise NotABag(f"bag {self.path} is a directory, not an MCAP file{hint}")
        if not self.path.is_file():
            raise FileNotFoundError(f"bag {self.path} does not exist")
        _check_magic(self.path)
        self.profile: str | None = None
        self.library: str | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        size = self.path.stat().st_size
        self.report = ReadReport(path=str(self.path), file_bytes=size)
        self._summary_channels: dict[int, Channel] = {}
        self._chunk_index: list[Any] = []
        self._read_summary_stats()

    def _read_summary_stats(self) -> None:
        """Statistics from the summary section, if the footer and summary are intact."""
        from mcap.reader import make_reader

        try:
            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception:
            return
        if summary is None:
            return
        self._summary_channels = dict(summary.channels)
        self._chunk_index = list(summary.chunk_indexes)
        if summary.statistics is None:
            return
        st = summary.statistics
        self.report.summary_message_count = int(st.message_count)
        self.report.summary_end_time_ns = int(st.message_end_time)
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        self.report.per_topic_expected = {topics.get(cid, str(cid)): int(n) for cid, n in st.channel_message_counts.items()}

    def _records(self, f: _Counting) -> Iterator[Any]:
        return StreamReader(f, validate_crcs=True, record_size_limit=self.report.file_bytes).records  # type: ignore[arg-type]

    def scan_head(self) -> "BagReader":
        """Read the header and the metadata records written before the first chunk."""
        with open(self.path, "rb") as raw:
            f = _Counting(raw)
            try:
                for rec in StreamReader(f, emit_chunks=True, record_size_limit=self.report.file_bytes).records:  # type: ignore[arg-type]
                    if isinstance(rec, Header):
                        self.profile, self.library = rec.profile, rec.library
                    elif isinstance(rec, Metadata):
                        self.metadata[rec.name] = dict(rec.metadata)
                    elif not isinstance(rec, (Schema, Channel)):
                        break
            except Exception as exc:  # damaged head: messages() reports it
                self.report.error = self.report.error or f"{type(exc).__name__}: {exc}"
        return self

    def channel_topics(self) -> set[str] | None:
        """The topics of the summary's channels (None without a readable summary)."""
        return {c.topic for c in self._summary_channels.values()} if self._summary_channels else None

    def metadata_json(self, name: str, key: str) -> Any:
        value = self.metadata.get(name, {}).get(key)
        return None if value is None else json.loads(value)

    def messages(self) -> Iterator[RawMessage]:
        """Every readable message in file order. A record that fails (a chunk whose CRC does
        not match, an undecodable record) is skipped and the scan goes on with the next
        record; a corrupt record length is crossed through the summary's chunk index (the
        next chunk start). The message indexes after a lost chunk count its messages per topic."""
        rep = self.report
        rep.messages_read, rep.per_topic_read, rep.complete, rep.error = 0, {}, False, None
        rep.damaged_chunks, rep.per_topic_lost = [], {}
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                rep.error = "not an MCAP file (bad magic)"
                return
            yield from self._scan(f, len(MCAP_MAGIC))
        if rep.damaged_chunks and rep.error is None:
            rep.error = (f"{len(rep.damaged_chunks)} damaged chunk(s) skipped "
                         f"({'; '.join(rep.damaged_chunks[:3])}{'...' if len(rep.damaged_chunks) > 3 else ''})")

    def _scan(self, f: IO[bytes], pos: int) -> Iterator[RawMessage]:
        rep = self.report
        lost_chunk = False  # the message indexes that follow a skipped chunk count its loss
        while True:
            head = f.read(9)
            if len(head) < 9:
                rep.error = rep.error or "file truncated"
                return
            op, n = head[0], int.from_bytes(head[1:], "little")
            if op == Opcode.FOOTER:
                end = pos + 9 + n + len(MCAP_MAGIC)  # the footer, then the closing magic
                f.seek(pos + 9 + n)
                if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    rep.error = rep.error or f"no closing MCAP magic after the footer at byte {pos}"
                    rep.good_bytes = pos
                    return
                if end != rep.file_bytes:  # something was appended to a finished bag
                    rep.error = rep.error or (f"{rep.file_bytes - end} bytes of trailing data after the end "
                                              f"of the MCAP file (byte {end} of {rep.file_bytes})")
                    rep.good_bytes = end
                    return
                rep.good_bytes = rep.file_bytes
                rep.complete = not rep.damaged_chunks
                return
            if n > rep.file_bytes - pos - 9:  # a corrupt length, or the file ends inside the record
                nxt = self._next_chunk(pos)
                if nxt is None:
                    rep.error = rep.error or ("file truncated" if op in _OPCODES else
                                              f"corrupt record at byte {pos} (opcode {op}, length {n})")
                    return
                rep.damaged_chunks.append(f"record at byte {pos}: corrupt length, resumed at byte {nxt}")
                f.seek(nxt)
                pos, lost_chunk = nxt, False
                continue
            body = f.read(n)
            try:
                records = _parse_record(head + body)
            except Exception as exc:  # one damaged record: note it, go on with the next
                if op == Opcode.CHUNK:
                    rep.damaged_chunks.append(f"chunk at byte {pos}: {_damage_text(exc, at_end=False)}")
                    lost_chunk = True
                else:
                    rep.damaged_chunks.append(f"record at byte {pos}: {_damage_text(exc, at_end=False)}")
                pos += 9 + n
                continue
            pos += 9 + n
            rep.good_bytes = pos
            if op != Opcode.MESSAGE_INDEX:
                lost_chunk = False  # an intact record: what follows belongs to it
            for rec in records:
                if isinstance(rec, MessageIndex):
                    if lost_chunk:
                        self._count_lost(rec)
                    continue
                msg = self._handle(rec)
                if msg is not None:
                    yield msg

    def _handle(self, rec: Any) -> RawMessage | None:
        rep = self.report
        if isinstance(rec, Message):
            ch = self.channels.get(rec.channel_id)
            if ch is None:
                rep.per_topic_lost[f"channel {rec.channel_id}"] = rep.per_topic_lost.get(f"channel {rec.channel_id}", 0) + 1
                return None
            sc = self.schemas.get(ch.schema_id)
            rep.messages_read += 1
            rep.per_topic_read[ch.topic] = rep.per_topic_read.get(ch.topic, 0) + 1
            rep.last_log_time_ns = rec.log_time
            if rep.first_log_time_ns is None:
                rep.first_log_time_ns = rec.log_time
            return RawMessage(ch.topic, sc.name if sc else "", rec.log_time, rec.publish_time, rec.sequence, rec.data,
                              sc.encoding if sc else "", bytes(sc.data) if sc else b"")
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Header):
            self.profile, self.library = rec.profile, rec.library
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)
        return None

    def _count_lost(self, index: MessageIndex) -> None:
        ch = self.channels.get(index.channel_id) or self._summary_channels.get(index.channel_id)
        topic = ch.topic if ch is not None else f"channel {index.channel_id}"
        self.report.per_topic_lost[topic] = self.report.per_topic_lost.get(topic, 0) + len(index.records)

    def _next_chunk(self, pos: int) -> int | None:
        """The first chunk after byte ``pos`` in the summary's chunk index (None without one)."""
        starts = sorted(c.chunk_start_offset for c in self._chunk_index)
        return next((s for s in starts if s > pos), None)


_OPCODES = {int(o) for o in Opcode}


def _check_magic(path: Path) -> None:
    """NotABag unless the file begins with the MCAP magic (the mcap library's own check)."""
    from mcap.exceptions import InvalidMagic

    size = path.stat().st_size
    if size == 0:
        raise NotABag(f"bag {path} is empty (0 bytes): not an MCAP file")
    with open(path, "rb") as f:
        try:
            next(iter(StreamReader(f, record_size_limit=size).records), None)  # type: ignore[arg-type]
        except InvalidMagic:
            raise NotABag(f"bag {path} is not an MCAP file (it does not begin with the MCAP magic bytes; "
                          f"{size} bytes)") from None
        except Exception:  # an MCAP file damaged after its magic: the reader reports the damage
            return


def _parse_record(raw: bytes) -> list[Any]:
    """One record (opcode, length, body) through the mcap library's parser; a chunk is
    decompressed and its CRC checked (``breakup_chunk``)."""
    rec = next(iter(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True).records), None)
    if isinstance(rec, Chunk):
        return list(breakup_chunk(rec, validate_crc=True))
    return [] if rec is None else [rec]


def _damage_text(exc: BaseException, at_end: bool) -> str:
    """What stopped the reading. A record that runs past the end of the file is truncation
    (the usual crash: the summary and the chunk being written are missing)."""
    from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded

    if isinstance(exc, EndOfFile) or (at_end and not _is_crc(exc)):
        return "file truncated"
    if isinstance(exc, RecordLengthLimitExceeded):
        return f"file truncated or record length corrupted ({exc})"
    if _is_crc(exc):
        return f"bad CRC ({exc})"
    return f"corrupt record ({type(exc).__name__}: {exc})"


def _is_crc(exc: BaseException) -> bool:
    return isinstance(exc, zlib.error) or "CRC" in type(exc).__name__


__all__ = ["BagReader", "BagWriter", "Chunk", "NotABag", "RawMessage", "ReadReport", "part_path"]
