"""Recovering what a damaged bag still holds: a repaired copy that rosbags reads normally.

A recorder that loses power leaves its bag cut short: a ROS 1 bag without the index at its end
(rosbags refuses it: "Bag index looks damaged", or "not indexed"), a ROS 2 MCAP file without
its summary and footer ("File end magic is invalid"). A disk fault leaves blocks of random
bytes inside the data. ``recover(path, out_dir)`` reads such a bag record by record, up to the
last complete record, skipping the damaged ones, and writes what it could read into a new bag
in ``out_dir`` with rosbags' own writers, so the rest of the pipeline reads it as any bag.

- ROS 1 (bag format v2.0): records are ``header length, header fields (op=..., ...), data
  length, data``. Chunk records (``op=0x05``, compression ``none`` / ``bz2`` / ``lz4``) hold
  connection (``op=0x07``) and message-data (``op=0x02``) records. Every complete chunk is
  read (an uncompressed one cut short is read up to its last complete record), what
  ``rosbag reindex`` recovers. Past a damaged record the scan searches the next record header
  (the bytes ``op=\\x02``, ``op=\\x05``, ``op=\\x07``) and goes on from there; a compressed
  chunk that does not decompress is lost whole. A message whose record time lies more than
  ``MAX_CHUNK_SPAN_S`` from its chunk's median time has a damaged header and is dropped.
- ROS 2 MCAP: the records are streamed with the ``mcap`` library (no summary needed) up to the
  last complete one; a chunk that does not decompress is skipped.
- ROS 2 sqlite3 (``.db3``): the rows of the ``messages`` table are read in storage order until
  the first damaged page (a file cut short reads up to its last complete page).
- A ROS 2 folder without ``metadata.yaml`` (a recording stopped before ``ros2 bag`` wrote it):
  ``rebuild_metadata`` links its storage files into a copy with a ``metadata.yaml`` rebuilt
  from what they hold; when they cannot be read as they are, ``recover`` rewrites them.
"""

from __future__ import annotations

import bz2
import mmap
import re
import statistics
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

#: s: a message record time this far from its chunk's median time is a damaged header
MAX_CHUNK_SPAN_S = 3600.0
#: bytes: a record header longer than this is damaged (real ones are under a few hundred bytes)
MAX_HEADER_BYTES = 1 << 16

_OP_MSGDATA, _OP_BAGHEADER, _OP_CHUNK, _OP_CONNECTION = 0x02, 0x03, 0x05, 0x07
_U32 = struct.Struct("<I")


class RecoveryError(RuntimeError):
    """Nothing can be recovered from a bag (not a bag, or no complete message); the message
    says why, the caller names the file."""


@dataclass
class Recovered:
    """What ``recover`` read from one damaged bag."""

    source: Path  # the damaged bag (file or ROS 2 folder)
    path: Path  # the repaired copy
    messages: int  # messages written to the copy
    truncated: bool  # the bag ends before its index / summary: cut short
    damaged: int  # damaged records or chunks skipped inside the data
    start: float  # s, log time of the first message recovered
    end: float  # s, log time of the last one
    metadata_rebuilt: bool = False  # a ROS 2 folder whose metadata.yaml was missing
    rewritten: bool = True  # the messages were rewritten (else the storage files are linked)

    @property
    def seconds(self) -> float:
        return max(0.0, self.end - self.start)

    def describe(self) -> str:
        """One line for the warning: what was wrong and what was recovered."""
        what = []
        if self.metadata_rebuilt:
            what.append("metadata.yaml missing (rebuilt from its storage files)")
        if self.truncated:
            what.append("cut short (its index is missing)")
        if self.damaged:
            what.append(f"{self.damaged} damaged record(s) or chunk(s) skipped")
        return (
            f"{self.source}: damaged bag, {' and '.join(what) or 'unreadable as it is'}: "
            f"recovered {self.seconds:.1f} s ({self.messages} messages); the episode is "
            "written from what was recovered"
        )


def recover(path: Path, out_dir: Path, store: object = None) -> Recovered:
    """A repaired copy of the damaged bag ``path`` (a ROS 1 ``.bag`` file or a ROS 2 folder)
    in ``out_dir``, under the same name. ``store``: the rosbags typestore that defines the
    messages of a ROS 2 bag (``bag.typestore()``; ROS 1 bags carry their definitions). Raises
    ``RecoveryError`` when nothing is recoverable."""
    path, out_dir = Path(path), Path(out_dir)
    if path.is_dir():
        if store is None:
            raise ValueError("recovering a ROS 2 bag needs the typestore of its messages")
        rec = _recover_ros2(path, out_dir / path.name, store)
        rec.metadata_rebuilt = not (path / "metadata.yaml").exists()
        return rec
    return _recover_ros1(path, out_dir / path.name)


# --- ROS 1 ---------------------------------------------------------------------------------------


@dataclass
class _Ros1Scan:
    """The state of one scan through a ROS 1 bag."""

    connections: dict[int, dict[str, bytes]] = field(default_factory=dict)  # id -> fields
    damaged: int = 0
    truncated: bool = False


def _fields(buf, pos: int, end: int) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header in ``buf[pos:end]``; ``ValueError`` if
    they do not parse."""
    out = {}
    while pos < end:
        if pos + 4 > end:
            raise ValueError("header field size cut off")
        (size,) = _U32.unpack_from(buf, pos)
        pos += 4
        if pos + size > end:
            raise ValueError("header field larger than its header")
        name, sep, value = bytes(buf[pos : pos + size]).partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        out[name.decode("ascii", "replace")] = value
        pos += size
    return out


def _record(buf, pos: int, end: int):
    """The record at ``buf[pos]``: ``(op, fields, data_start, data_end, next_pos)``.

    Raises ``EOFError`` when the record does not fit in ``buf[:end]`` (cut short) and
    ``ValueError`` when its header does not parse (damaged)."""
    if pos + 4 > end:
        raise EOFError
    (hlen,) = _U32.unpack_from(buf, pos)
    if hlen > MAX_HEADER_BYTES:
        raise ValueError(f"header of {hlen} bytes")
    if pos + 4 + hlen + 4 > end:
        raise EOFError
    fields = _fields(buf, pos + 4, pos + 4 + hlen)
    if len(fields.get("op", b"")) != 1:
        raise ValueError("no op field")
    (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
    data = pos + 8 + hlen
    return fields["op"][0], fields, data, data + dlen, data + dlen


def _next_record(buf, pos: int, end: int, ops: tuple[int, ...]) -> int:
    """The start of the first record after ``pos`` whose header parses and holds one of
    ``ops``, found by searching their ``op=`` fields; ``end`` if none."""
    best = end
    for op in ops:
        needle = b"\x04\x00\x00\x00op=" + bytes([op])
        at = buf.find(needle, pos + 1, end)
        while at != -1 and at < best:
            # the header starts before its op field: its length, then up to a few fields
            for start in range(max(pos + 1, at - 128), at):
                try:
                    found, *_ = _record(buf, start, end)
                except (EOFError, ValueError, struct.error):
                    continue
                if found == op:
                    best = min(best, start)
                    break
            else:
                at = buf.find(needle, at + 1, end)
                continue
            break
    return best


def _decompress(fields: dict[str, bytes], data) -> bytes:
    compression = fields.get("compression", b"none").decode("ascii", "replace")
    if compression == "none":
        return bytes(data)
    if compression == "bz2":
        return bz2.decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _records(buf, pos: int, end: int, scan: _Ros1Scan, ops: tuple[int, ...]):
    """``(op, fields, data_start, data_end)`` of the records in ``buf[pos:end]``, in order;
    a damaged record is skipped (counted) to the next header holding one of ``ops``. A last
    record cut short is given too (``data_end > end``); one whose header is cut ends the scan.
    """
    while pos < end:
        try:
            op, fields, d0, d1, nxt = _record(buf, pos, end)
        except EOFError:  # cut short inside a record header
            scan.truncated = True
            return
        except (ValueError, struct.error):
            scan.damaged += 1
            pos = _next_record(buf, pos, end, ops)
            continue
        yield op, fields, d0, d1
        pos = nxt


def _take(op: int, fields: dict, buf, d0: int, d1: int, scan: _Ros1Scan, out: list) -> None:
    """A connection record into ``scan.connections``, a message-data record into ``out`` as
    ``(connection id, time ns, data)``; other records are skipped, damaged ones counted."""
    try:
        if op == _OP_CONNECTION:
            conn = _U32.unpack_from(fields["conn"])[0]
            info = _fields(buf, d0, d1)
            scan.connections.setdefault(conn, {"topic": fields["topic"], **info})
        elif op == _OP_MSGDATA:
            conn = _U32.unpack_from(fields["conn"])[0]
            sec, nsec = struct.unpack("<II", fields["time"])
            out.append((conn, sec * 1_000_000_000 + nsec, bytes(buf[d0:d1])))
    except (ValueError, KeyError, struct.error):
        scan.damaged += 1


def _chunk_messages(buf, scan: _Ros1Scan) -> list[tuple[int, int, bytes]]:
    """``(connection id, time ns, data)`` of the message records of one chunk's data; the
    connection records go into ``scan.connections``."""
    out: list = []
    end = len(buf)
    for op, fields, d0, d1 in _records(buf, 0, end, scan, (_OP_MSGDATA, _OP_CONNECTION)):
        if d1 > end:  # a chunk cut short: what came before it is kept
            scan.truncated = True
            break
        _take(op, fields, buf, d0, d1, scan, out)
    return _plausible_times(out, scan)


def _plausible_times(messages: list, scan: _Ros1Scan) -> list:
    """The messages of a chunk without those whose record time is far from the others'
    (a damaged header's time field)."""
    if not messages:
        return messages
    median = statistics.median(t for _, t, _ in messages)
    span = MAX_CHUNK_SPAN_S * 1e9
    kept = [m for m in messages if abs(m[1] - median) <= span]
    scan.damaged += len(messages) - len(kept)
    return kept


def _ros1_chunks(buf, scan: _Ros1Scan) -> Iterator[list[tuple[int, int, bytes]]]:
    """The messages of each chunk of a ROS 1 bag held in ``buf``, in file order. Records
    found outside a chunk (their chunk's header was damaged; the index's connections) are
    read as well."""
    end = len(buf)
    stray: list = []  # message records outside a chunk
    ops = (_OP_CHUNK, _OP_MSGDATA, _OP_CONNECTION)
    for op, fields, d0, d1 in _records(buf, 13, end, scan, ops):  # after "#ROSBAG V2.0\n"
        if d1 > end:  # the last record, cut short
            scan.truncated = True
            if op == _OP_CHUNK and fields.get("compression", b"none") == b"none":
                stray += _chunk_messages(buf[d0:end], scan)
            break
        if op != _OP_CHUNK:
            _take(op, fields, buf, d0, d1, scan, stray)
            continue
        if stray:
            yield _plausible_times(stray, scan)
            stray = []
        try:
            data = _decompress(fields, buf[d0:d1])
        except (ValueError, OSError, RuntimeError):  # bz2 / lz4 errors: the chunk is lost
            scan.damaged += 1
            continue
        yield _chunk_messages(data, scan)
    if stray:
        yield _plausible_times(stray, scan)


def _recover_ros1(path: Path, out: Path) -> Recovered:
    from rosbags.rosbag1 import Writer

    scan = _Ros1Scan()
    with open(path, "rb") as fh:
        if fh.read(13) != b"#ROSBAG V2.0\n":
            raise RecoveryError("not a ROS 1 bag (v2.0): its first line is not the magic")
        buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        if _index_missing(buf):
            scan.truncated = True
        writer = Writer(out)
        writer.open()
        conns: dict[int, object] = {}
        count, t_min, t_max = 0, None, None
        for messages in _ros1_chunks(buf, scan):
            for conn_id, t, data in messages:
                conn = conns.get(conn_id) or _ros1_connection(writer, scan, conn_id, conns)
                if conn is None:  # its connection record was lost
                    scan.damaged += 1
                    continue
                writer.write(conn, t, data)
                count += 1
                t_min = t if t_min is None else min(t_min, t)
                t_max = t if t_max is None else max(t_max, t)
        writer.close()
    finally:
        buf.close()
    if not count:
        raise RecoveryError("no complete message in it")
    return Recovered(path, out, count, scan.truncated, scan.damaged, t_min * 1e-9, t_max * 1e-9)


def _index_missing(buf) -> bool:
    """Whether the bag header points at no index (a recorder that never closed the bag
    leaves ``index_pos`` 0) or past the end of the file (cut short)."""
    try:
        op, fields, *_ = _record(buf, 13, len(buf))
        index_pos = struct.unpack("<Q", fields["index_pos"])[0]
    except (EOFError, ValueError, KeyError, struct.error):
        return True
    return op != _OP_BAGHEADER or index_pos == 0 or index_pos >= len(buf)


def _ros1_connection(writer, scan: _Ros1Scan, conn_id: int, conns: dict):
    """The writer's connection for the bag's connection ``conn_id`` (added at first use);
    ``None`` when the bag's connection record was not recovered."""
    info = scan.connections.get(conn_id)
    if info is None:
        return None
    text = {k: v.decode("utf-8", "replace") for k, v in info.items()}
    same = [c for c in writer.connections if c.topic == text["topic"]]
    if same:  # a second connection of a topic (another publisher): written as the first
        conns[conn_id] = same[0]
        return same[0]
    latching = text.get("latching")
    conns[conn_id] = writer.add_connection(
        text["topic"],
        _ros2_name(text["type"]),
        msgdef=text.get("message_definition", ""),
        md5sum=text["md5sum"],
        callerid=text.get("callerid"),
        latching=int(latching) if latching else None,
    )
    return conns[conn_id]


def _ros2_name(ros1_type: str) -> str:
    """``pkg/Type`` -> ``pkg/msg/Type`` (rosbags' writer takes the ROS 2 form)."""
    pkg, _, name = ros1_type.rpartition("/")
    return ros1_type if "/msg/" in ros1_type else f"{pkg}/msg/{name}"


# --- ROS 2 ---------------------------------------------------------------------------------------


def storage_files(folder: Path) -> list[Path]:
    """The storage files of a ROS 2 bag folder: its ``.mcap`` files, else its ``.db3`` files,
    in split order (``bag_0``, ``bag_1``, ..., ``bag_10``)."""

    def split_order(f: Path) -> tuple[str, int]:
        m = re.match(r"^(.*?)(\d+)$", f.stem)
        return (m[1], int(m[2])) if m else (f.stem, -1)

    folder = Path(folder)
    return sorted(folder.glob("*.mcap"), key=split_order) or sorted(
        folder.glob("*.db3"), key=split_order
    )


def _no_storage_files(folder: Path) -> RecoveryError:
    if (folder / "metadata.yaml").exists():
        return RecoveryError("a ROS 2 bag folder without .mcap or .db3 file")
    return RecoveryError(
        "a folder without metadata.yaml and without a .mcap or .db3 file to rebuild it from"
    )


def rebuild_metadata(folder: Path, out_dir: Path) -> Recovered:
    """A copy of the ROS 2 bag folder ``folder`` whose ``metadata.yaml`` is missing, in
    ``out_dir`` under the same name: its storage files linked (not copied) and a
    ``metadata.yaml`` (version 9) rebuilt from what they hold: topics, types, serialization
    formats, QoS, message counts and times, from an MCAP file's summary or a ``.db3`` file's
    tables (rosbags' storage readers). Raises ``RecoveryError`` when the folder holds no
    storage file, or one that cannot be read as it is (cut short or damaged: ``recover``
    reads what it holds)."""
    import yaml

    folder = Path(folder)
    files = storage_files(folder)
    if not files:
        raise _no_storage_files(folder)
    topics, entries = _read_storage_summaries(files)
    if not entries:
        raise RecoveryError("no message in its storage files")
    info = _metadata_v9(files, topics, entries)
    out = Path(out_dir) / folder.name
    out.mkdir(parents=True)
    for f in files:
        (out / f.name).symlink_to(f.absolute())
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
    (out / "metadata.yaml").write_text(text)
    start = info["starting_time"]["nanoseconds_since_epoch"]  # ns since the epoch
    end = start + info["duration"]["nanoseconds"]  # ns, the last message
    return Recovered(
        folder,
        out,
        info["message_count"],
        False,
        0,
        start * 1e-9,
        end * 1e-9,
        metadata_rebuilt=True,
        rewritten=False,
    )


def _read_storage_summaries(files: list[Path]) -> tuple[dict, list[tuple]]:
    """What the storage files hold, by rosbags' storage readers: ``(topics, entries)``,
    ``topics`` (topic, type) -> the metadata's ``topic_with_message_count`` (counts summed
    over the files), ``entries`` per file with messages ``(name, first ns, last ns, count)``
    (ns since the epoch, log time)."""
    from rosbags.rosbag2.metadata import dump_qos_v9
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    topics: dict[tuple[str, str], dict] = {}
    entries = []  # the metadata's "files"
    for f in files:
        reader = McapReader(f) if f.suffix == ".mcap" else Sqlite3Reader(f)
        try:
            reader.open()
        except Exception as e:  # noqa: BLE001 - rosbags' errors for a file cut short
            raise RecoveryError(f"{f.name} cannot be read as it is: {e}") from e
        try:
            meta = reader.metadata
            for c in reader.connections:
                entry = topics.setdefault(
                    (c.topic, c.msgtype),
                    {
                        "topic_metadata": {
                            "name": c.topic,
                            "type": c.msgtype,
                            "serialization_format": c.ext.serialization_format,
                            "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                            "type_description_hash": c.digest,
                        },
                        "message_count": 0,
                    },
                )
                entry["message_count"] += c.msgcount
        finally:
            reader.close()
        if meta.message_count:  # end_time is one past the last message
            entries.append((f.name, meta.start_time, meta.end_time - 1, meta.message_count))
    return topics, entries


def _metadata_v9(files: list[Path], topics: dict, entries: list[tuple]) -> dict:
    """The ``rosbag2_bagfile_information`` (version 9) of the storage files, from
    ``_read_storage_summaries``'s topics and per-file entries."""
    start = min(e[1] for e in entries)
    end = max(e[2] for e in entries)
    return {
        "version": 9,
        "storage_identifier": "mcap" if files[0].suffix == ".mcap" else "sqlite3",
        "relative_file_paths": [f.name for f in files],
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(e[3] for e in entries),
        "topics_with_message_count": list(topics.values()),
        "compression_format": "",
        "compression_mode": "",
        "files": [
            {
                "path": name,
                "starting_time": {"nanoseconds_since_epoch": t0},
                "duration": {"nanoseconds": t1 - t0},
                "message_count": n,
            }
            for name, t0, t1, n in entries
        ],
        "custom_data": None,
        "ros_distro": None,
    }


def _recover_ros2(folder: Path, out: Path, store: object) -> Recovered:
    from rosbags.rosbag2 import StoragePlugin, Writer

    files = storage_files(folder)
    if not files:
        raise _no_storage_files(folder)
    plugin = StoragePlugin.MCAP if files[0].suffix == ".mcap" else StoragePlugin.SQLITE3
    writer = Writer(out, version=9, storage_plugin=plugin)
    writer.open()
    state = {"truncated": False, "damaged": 0}
    conns: dict[str, object] = {}
    count, t_min, t_max = 0, None, None
    for f in files:
        messages = _mcap_messages(f, state) if f.suffix == ".mcap" else _db3_messages(f, state)
        for topic, msgtype, encoding, t, data in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=store, serialization_format=encoding or "cdr"
                )
            writer.write(conns[topic], t, data)
            count += 1
            t_min = t if t_min is None else min(t_min, t)
            t_max = t if t_max is None else max(t_max, t)
    writer.close()
    if not count:
        raise RecoveryError("no complete message in it")
    return Recovered(
        folder, out, count, state["truncated"], state["damaged"], t_min * 1e-9, t_max * 1e-9
    )


def _mcap_messages(path: Path, state: dict) -> Iterator[tuple[str, str, str, int, bytes]]:
    """``(topic, msgtype, encoding, log time ns, data)`` of an MCAP file, streamed without its
    summary up to the last complete record; chunks that do not decompress are skipped."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}

    def handle(record) -> Iterator[tuple[str, str, str, int, bytes]]:
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            msgtype = schemas.get(record.schema_id, "")
            channels[record.id] = (record.topic, msgtype, record.message_encoding)
        elif isinstance(record, Message) and record.channel_id in channels:
            topic, msgtype, encoding = channels[record.channel_id]
            yield topic, msgtype, encoding, record.log_time, bytes(record.data)

    with open(path, "rb") as fh:
        records = StreamReader(fh, emit_chunks=True).records
        try:
            for record in records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception:  # noqa: BLE001 - zstd / lz4 / CRC errors: a lost chunk
                        state["damaged"] += 1
                        continue
                    for r in inner:
                        yield from handle(r)
                else:
                    yield from handle(record)
        except Exception:  # noqa: BLE001 - the mcap library's errors for a cut record
            state["truncated"] = True


def _db3_messages(path: Path, state: dict) -> Iterator[tuple[str, str, str, int, bytes]]:
    """``(topic, msgtype, encoding, log time ns, data)`` of a ROS 2 sqlite3 file, in storage
    order, until the first damaged page: a file cut short is read up to its last whole page
    (``_Db3WholePages``)."""
    import apsw

    with open(path, "rb") as fh:
        header = fh.read(100)
        size = fh.seek(0, 2)
    page_size, pages = _db3_page_size(header), 0
    if len(header) == 100:
        (pages,) = struct.unpack_from(">I", header, 28)
    if size < pages * page_size:  # the header counts more pages than the file holds
        state["truncated"] = True
    vfs = _Db3WholePages(page_size)
    con = None
    try:
        con = apsw.Connection(
            f"file:{path}?mode=ro",
            flags=apsw.SQLITE_OPEN_READONLY | apsw.SQLITE_OPEN_URI,
            vfs=vfs.vfsname,
        )
        # a file shorter than its header's page count is refused whole ("malformed") unless
        # the schema is writable: then SQLite reads the pages the file holds (read-only here)
        con.execute("PRAGMA writable_schema = ON")
        topics = {
            tid: (name, msgtype, fmt)
            for tid, name, msgtype, fmt in con.execute(
                "SELECT id, name, type, serialization_format FROM topics"
            )
        }
        for tid, t, data in con.execute("SELECT topic_id, timestamp, data FROM messages"):
            if tid in topics and t is not None and data is not None:
                yield (*topics[tid], int(t), bytes(data))
    except apsw.Error:  # CorruptError "database disk image is malformed": the damaged tail
        state["truncated"] = True
    finally:
        if con is not None:
            con.close()
        vfs.unregister()


def _db3_page_size(header: bytes) -> int:
    """The page size (bytes) in a sqlite3 file's header (4096, SQLite's default, when the
    header is cut)."""
    if len(header) < 18:
        return 4096
    (size,) = struct.unpack_from(">H", header, 16)
    return 65536 if size == 1 else size or 4096


class _Db3WholePages:
    """A SQLite VFS (apsw) that shows a file up to its last whole page. SQLite reads the page
    a cut went through with zeros past the cut, which can end a message's data unnoticed;
    the pages past the file's end it finds missing and reports damaged. Registered under
    ``vfsname`` until ``unregister``."""

    def __init__(self, page_size: int) -> None:
        import apsw

        class File(apsw.VFSFile):
            def xFileSize(self) -> int:
                size = super().xFileSize()
                return size - size % page_size

        class Vfs(apsw.VFS):
            def xOpen(self, name, flags):
                return File("", name, flags)

        self.vfsname = f"forestdata-whole-pages-{id(self)}"
        self._vfs = Vfs(self.vfsname, "")

    def unregister(self) -> None:
        self._vfs.unregister()
