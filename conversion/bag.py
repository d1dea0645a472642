"""Reading bags with rosbags (no ROS install): ROS 1 (.bag, possibly split) and ROS 2 folders.

- ``find_trajectories(bag_dir)`` groups the bags of a folder into trajectories (one episode each).
- ``BagSet`` opens one trajectory's bags, summarises its topics, and resolves a profile's topic
  roles (``resolve_roles``) with errors that list what the bag has and what the profile expects.
- ``BagSet.messages(roles, corrupt)`` streams ``(role, stamp_s, msg)`` in log-time order, never
  loading a bag whole; a message that fails to deserialise is skipped and counted per role in
  ``corrupt``, a counter the caller owns (each pass counts its own).
- A damaged bag (cut short without its index or summary, or with damaged records that rosbags
  stops at) is read from a repaired temporary copy (``repair.recover``: what is still
  readable, up to the last complete record), with a warning naming the file;
  ``BagSet.damage()`` says what was recovered. A bag with nothing recoverable is an error.
- A ROS 2 folder without ``metadata.yaml`` (a recording stopped before ``ros2 bag`` wrote it)
  is read from a copy with the metadata rebuilt from its storage files
  (``repair.rebuild_metadata``), with a warning naming the folder.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from forestdata.conversion.profile import Profile
from forestdata.conversion.repair import (
    Recovered,
    RecoveryError,
    rebuild_metadata,
    recover,
    storage_files,
)

from forestdata.errors import UserError

VELODYNE_TYPES = {
    "velodyne_msgs/msg/VelodynePacket": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": (
        "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n"
    ),
    # ouster-ros' raw packets (lidar and IMU alike)
    "ouster_ros/msg/PacketMsg": "uint8[] buf\n",
}


#: Types rosbags' ROS 1 Noetic typestore lacks (tf2_msgs is not in it)
ROS1_EXTRA_TYPES = {"tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n"}


class BagError(UserError, RuntimeError):
    """A bag cannot be read, or does not hold what the profile needs; the message says why."""


class MissingTopicError(BagError):
    """A required role found no topic; ``roles`` / ``notes`` hold the roles that did match."""

    def __init__(self, message: str, roles: dict | None = None, notes: dict | None = None):
        super().__init__(message)
        self.roles, self.notes = roles or {}, notes or {}


def typestore(ros1: bool = False):
    """rosbags' latest ROS 2 typestore (``ros1``: ROS 1 Noetic's, whose ``std_msgs/Header``
    has ``seq``, as ROS 1 serialized data does) plus the velodyne_msgs and ouster_ros packet
    types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    extra = VELODYNE_TYPES | (ROS1_EXTRA_TYPES if ros1 else {})
    for name, text in extra.items():
        ts.register(get_types_from_msg(text, name))
    return ts


# --- finding trajectories ------------------------------------------------------------------------

_SPLIT = re.compile(r"^(?P<stem>.+)_(?P<k>\d+)$")


def is_ros2_folder(path: Path) -> bool:
    """Whether ``path`` is a ROS 2 bag folder: one with ``metadata.yaml``, or one holding
    ``.mcap`` / ``.db3`` files and no ROS 1 bag (its recording stopped before the metadata
    was written)."""
    path = Path(path)
    if not path.is_dir():
        return False
    if (path / "metadata.yaml").is_file():
        return True
    return bool(storage_files(path)) and not any(path.glob("*.bag"))


@dataclass
class Trajectory:
    name: str  # the bag stem without split suffix: the key into sites.yaml
    paths: list[Path]


def _bag_span(path: Path) -> tuple[float, float]:
    from rosbags.rosbag1 import Reader

    with Reader(path) as r:
        return r.start_time * 1e-9, r.end_time * 1e-9


def find_trajectories(bag_dir: Path, sites: dict | None = None) -> list[Trajectory]:
    """The trajectories in ``bag_dir``: ROS 2 folders (``is_ros2_folder``), single ROS 1
    bags, and split ROS 1 bags ``<stem>_0.bag, <stem>_1.bag, ...`` of one trajectory.

    Split bags are grouped when ``sites`` names ``<stem>`` (and not the file stems), or, without
    such a hint, when the indices run 0, 1, 2, ... and each bag starts within 1 s after the
    previous one ends. ``bag_dir`` may also be a single bag file or ROS 2 folder.
    """
    bag_dir = Path(bag_dir)
    sites = sites or {}
    if bag_dir.is_file() and bag_dir.suffix == ".bag":
        return [Trajectory(bag_dir.stem, [bag_dir])]
    if is_ros2_folder(bag_dir):
        return [Trajectory(bag_dir.name, [bag_dir])]
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: no such bag file or folder")
    out: list[Trajectory] = []
    for d in sorted(p for p in bag_dir.iterdir() if is_ros2_folder(p)):
        out.append(Trajectory(d.name, [d]))
    bags = sorted(bag_dir.glob("*.bag"))
    groups: dict[str, list[tuple[int, Path]]] = {}
    for b in bags:
        m = _SPLIT.match(b.stem)
        if m and b.stem not in sites:
            groups.setdefault(m["stem"], []).append((int(m["k"]), b))
    grouped: set[Path] = set()
    for stem, members in groups.items():
        members.sort()
        idx = [k for k, _ in members]
        if len(members) < 2 or idx != list(range(len(members))):
            continue
        paths = [p for _, p in members]
        if stem not in sites:
            try:
                spans = [_bag_span(p) for p in paths]
            except Exception:
                continue
            if not all(0 <= b[0] - a[1] <= 1.0 for a, b in zip(spans, spans[1:], strict=False)):
                continue
        out.append(Trajectory(stem, paths))
        grouped.update(paths)
    out += [Trajectory(b.stem, [b]) for b in bags if b not in grouped]
    if not out:
        raise BagError(f"{bag_dir}: holds no ROS 1 bag (*.bag) and no ROS 2 bag folder")
    return sorted(out, key=lambda t: t.name)


def read_sites_file(bag_dir: Path) -> dict:
    """``sites.yaml`` beside the bags: ``{stem: {site, trajectory}}`` (empty when absent)."""
    bag_dir = Path(bag_dir)
    path = (bag_dir if bag_dir.is_dir() else bag_dir.parent) / "sites.yaml"
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise BagError(f"{path}: expected a mapping bag stem -> {{site, trajectory}}")
    return data


# --- one trajectory ------------------------------------------------------------------------------


@dataclass
class TopicSummary:
    topic: str
    msgtype: str
    count: int
    start: float  # s, bag log time
    end: float

    @property
    def rate(self) -> float:
        span = self.end - self.start
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def _repaired_ros2(path: Path, fmt: str) -> Path:
    """A temp copy of a ROS 2 bag folder whose metadata names serialization format ``fmt``
    where the original leaves it empty (data files are linked, not copied)."""
    tmp = Path(tempfile.mkdtemp(prefix="forestdata-repaired-")) / path.name
    tmp.mkdir()
    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    for t in info.get("topics_with_message_count", []):
        if not t["topic_metadata"].get("serialization_format"):
            t["topic_metadata"]["serialization_format"] = fmt
    (tmp / "metadata.yaml").write_text(yaml.safe_dump(meta))
    for f in path.iterdir():
        if f.name != "metadata.yaml":
            target = tmp / f.name
            if f.suffix == ".db3":  # sqlite3 keeps the format per topic too: patch a copy
                shutil.copy(f, target)
                import sqlite3

                con = sqlite3.connect(target)
                con.execute(
                    "UPDATE topics SET serialization_format=? WHERE serialization_format=''",
                    (fmt,),
                )
                con.commit()
                con.close()
            else:
                target.symlink_to(f.absolute())
    return tmp


def _opens(path: Path) -> bool:
    """Whether rosbags opens one bag (ROS 1 file or ROS 2 folder) as it is."""
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    try:
        with (Reader2 if path.is_dir() else Reader1)(path):
            return True
    except Exception:  # noqa: BLE001 - rosbags raises several types for broken bags
        return False


class DamagedBagWarning(UserWarning):
    """A bag was damaged; the episode is written from what could be recovered."""


class BagSet:
    """One trajectory's bags, opened with rosbags' ``AnyReader``. Use as a context manager.

    ``assume_serialization``: for ROS 2 bags whose metadata leaves the serialization format empty
    (rosbags refuses them), read them as this format (``cdr``, the ROS 2 default) from a patched
    temporary copy of the metadata. Without it such a bag raises ``BagError`` saying so.

    A bag that rosbags cannot open, or whose reading stops at a damaged record, is replaced by
    a repaired temporary copy (``repair.recover``) and a ``DamagedBagWarning`` names it;
    ``recovered`` lists those copies. A ROS 2 folder without ``metadata.yaml`` is read from a
    copy with its metadata rebuilt (``repair.rebuild_metadata``; its storage files linked),
    or, when its storage files cannot be read as they are, from a repaired copy.
    """

    def __init__(self, paths: list[Path], assume_serialization: str | None = None) -> None:
        self.paths = [Path(p) for p in paths]
        self.assume_serialization = assume_serialization
        self._tmp: Path | None = None
        self._repair_dir: Path | None = None
        self.recovered: list[Recovered] = []
        self._read_paths: list[Path] = []

    def __enter__(self) -> BagSet:
        for p in self.paths:
            if not p.exists():
                raise BagError(f"{p}: no such bag")
        try:
            self._open_or_repair()
        except BaseException:  # __exit__ is not called when __enter__ raises
            self._remove_temporary()
            raise
        return self

    def _open_or_repair(self) -> None:
        paths = self.paths
        if self.assume_serialization and len(paths) == 1 and (paths[0] / "metadata.yaml").exists():
            self._tmp = _repaired_ros2(paths[0], self.assume_serialization)
            paths = [self._tmp]
        paths = [self._with_metadata(i, p) for i, p in enumerate(paths)]
        try:
            self._open(paths)
        except Exception as e:  # rosbags raises several types for broken bags
            hint = ""
            if "Serialization format" in str(e):
                hint = (
                    " (the bag's metadata leaves the serialization format empty; "
                    "pass --assume-serialization cdr to read it as CDR)"
                )
                raise BagError(f"{self._names()}: cannot open bag: {e}{hint}") from e
            repaired = self._repair(paths, only_unreadable=True, cause=e)
            if repaired == paths:  # each bag opens alone: not a damaged bag
                raise BagError(f"{self._names()}: cannot open bag: {e}") from e
            try:
                self._open(repaired)
            except Exception as e2:  # noqa: BLE001 - the repaired copies cannot be read either
                raise BagError(f"{self._names()}: cannot open bag: {e2}") from e2

    def _open(self, paths: list[Path]) -> None:
        from rosbags.highlevel import AnyReader

        self.reader = AnyReader(paths, default_typestore=typestore())
        self.reader.open()
        self._read_paths = paths

    def _temporary_folder(self, name: str) -> Path:
        """An empty folder ``name`` in this bag set's folder of repaired copies."""
        if self._repair_dir is None:
            self._repair_dir = Path(tempfile.mkdtemp(prefix="forestdata-recovered-"))
        folder = self._repair_dir / name
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        return folder

    def _with_metadata(self, i: int, path: Path) -> Path:
        """``path``, or for a ROS 2 folder without ``metadata.yaml`` (``is_ros2_folder``) a
        copy with its metadata rebuilt, warned about. When its storage files cannot be read
        as they are, ``path`` as it is: opening it fails and ``_repair`` recovers it."""
        import warnings

        if not path.is_dir() or (path / "metadata.yaml").exists():
            return path
        try:
            rec = rebuild_metadata(path, self._temporary_folder(f"{i}-metadata"))
        except RecoveryError:
            return path
        rec.source = self.paths[i]
        warnings.warn(rec.describe(), DamagedBagWarning, stacklevel=4)
        self.recovered.append(rec)
        return rec.path

    def _rewritten(self) -> set[Path]:
        """The repaired copies whose messages were rewritten (not to be repaired again)."""
        return {r.path for r in self.recovered if r.rewritten}

    def _repair(self, paths: list[Path], only_unreadable: bool, cause: Exception) -> list[Path]:
        """``paths`` with each damaged bag replaced by its repaired copy (every bag not yet
        repaired, unless ``only_unreadable``: those rosbags cannot open). Raises ``BagError``
        naming the file when a bag has nothing recoverable."""
        import warnings

        done = self._rewritten()
        out = []
        for i, p in enumerate(paths):
            if p in done or (only_unreadable and _opens(p)):
                out.append(p)
                continue
            try:
                rec = recover(p, self._temporary_folder(str(i)), typestore())
            except RecoveryError as e:
                raise BagError(
                    f"{self.paths[i]}: cannot open bag: {cause}; nothing to recover ({e})"
                ) from cause
            rec.source = self.paths[i]
            rebuilt = [r for r in self.recovered if r.path == p]  # its metadata rebuilt
            rec.metadata_rebuilt = rec.metadata_rebuilt or bool(rebuilt)
            self.recovered = [r for r in self.recovered if r.path != p]
            warnings.warn(rec.describe(), DamagedBagWarning, stacklevel=3)
            self.recovered.append(rec)
            out.append(rec.path)
        return out

    def damage(self) -> dict:
        """What ``quality.input`` records of the bags' state: ``truncated`` (a bag was cut
        short), ``recovered_s`` (s of log time the bags hold, as read) and one entry per
        damaged bag (file, truncated, recovered seconds and messages, damaged records, whether
        its ``metadata.yaml`` was missing and rebuilt)."""
        return {
            "truncated": any(r.truncated for r in self.recovered),
            "recovered_s": round(self.end_time - self.start_time, 3),
            "damaged_files": [
                {
                    "file": r.source.name,
                    "truncated": r.truncated,
                    "recovered_s": round(r.seconds, 3),
                    "messages": r.messages,
                    "damaged_records": r.damaged,
                    "metadata_rebuilt": r.metadata_rebuilt,
                }
                for r in self.recovered
            ],
        }

    def __exit__(self, *exc) -> None:
        self.reader.close()
        self._remove_temporary()

    def _remove_temporary(self) -> None:
        """Remove the patched metadata copy and the repaired bags, if any."""
        if self._tmp is not None:
            shutil.rmtree(self._tmp.parent, ignore_errors=True)
            self._tmp = None
        if self._repair_dir is not None:
            shutil.rmtree(self._repair_dir, ignore_errors=True)
            self._repair_dir = None

    @property
    def start_time(self) -> float:
        return self.reader.start_time * 1e-9

    @property
    def end_time(self) -> float:
        return self.reader.end_time * 1e-9

    def topic_spans(self, progress: bool = False) -> list[TopicSummary]:
        """One summary per topic: type, message count, first/last log time (s), rate (Hz).

        Reads every message's raw bytes once, in one pass (no deserialisation); ``progress``:
        a tqdm bar on stderr (shown after 2 s)."""
        from tqdm import tqdm

        conns = self.reader.connections
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        count: Counter = Counter()
        total = sum(c.msgcount for c in conns)
        bar = tqdm(
            total=total, desc="reading", unit="msg", leave=False, delay=2.0, disable=not progress
        )
        with bar:
            for conn, t, _ in self.reader.messages(connections=conns) if conns else ():
                first.setdefault(conn.topic, t)
                last[conn.topic] = t
                count[conn.topic] += 1
                bar.update(1)
        return [
            TopicSummary(
                topic,
                info.msgtype,
                count[topic],
                first.get(topic, 0) * 1e-9,
                last.get(topic, 0) * 1e-9,
            )
            for topic, info in sorted(self.reader.topics.items())
        ]

    def resolve_roles(self, profile: Profile) -> tuple[dict[str, str], dict[str, str]]:
        """Map the profile's topic roles to this bag's topics.

        Returns ``(roles, notes)``: role -> topic, and role -> how it was matched (or why not).
        Raises ``MissingTopicError`` when a required role finds no topic, listing the bag's
        topics and types and what the profile expects.
        """
        have = {t: i.msgtype for t, i in self.reader.topics.items()}
        roles: dict[str, str] = {}
        notes: dict[str, str] = {}
        for role, spec in profile.topics.items():
            name = spec.topic
            if name and name in have:
                if have[name] not in spec.types:
                    raise MissingTopicError(
                        f"{self._names()}: topic {name} (role {role}) has type {have[name]}, "
                        f"the profile accepts {spec.types}"
                    )
                roles[role] = name
                notes[role] = "by name"
        taken = set(roles.values())
        for role, spec in profile.topics.items():
            if role in roles:
                continue
            if not spec.match_by_type:
                notes[role] = f"not found (profile topic {spec.topic!r}, matched by name only)"
                continue
            cands = sorted(t for t, ty in have.items() if ty in spec.types and t not in taken)
            if len(cands) == 1:
                roles[role] = cands[0]
                taken.add(cands[0])
                notes[role] = (
                    f"by type {have[cands[0]]} (profile topic {spec.topic!r} not in bag; "
                    f"set topics.{role}.topic: {cands[0]})"
                )
            elif len(cands) > 1:
                notes[role] = (
                    f"ambiguous: {cands} all have an accepted type; set topics.{role}.topic"
                )
            else:
                notes[role] = f"not found (profile expects {spec.topic!r} of {spec.types})"
        missing = [r for r, s in profile.topics.items() if s.required and r not in roles]
        if missing:
            lines = [f"{self._names()}: required role(s) {missing} not found in the bag."]
            lines.append("The bag has:")
            lines += [f"  {t}  [{ty}]" for t, ty in sorted(have.items())]
            lines.append(f"The profile '{profile.name}' expects:")
            for r in missing:
                s = profile.topics[r]
                lines.append(f"  {r}: topic {s.topic!r} of type {s.types} ({notes[r]})")
            raise MissingTopicError("\n".join(lines), roles, notes)
        return roles, notes

    def _names(self) -> str:
        return ", ".join(str(p) for p in self.paths)

    def count(self, topic: str) -> int:
        return int(self.reader.topics[topic].msgcount) if topic in self.reader.topics else 0

    def messages(
        self, roles: dict[str, str], corrupt: Counter | None = None
    ) -> Iterator[tuple[str, float, object]]:
        """Stream ``(role, log_time_s, message)`` for the given role -> topic map, in log time.

        A message that cannot be deserialised is skipped and counted in ``corrupt[role]`` (when
        given). When rosbags stops at a damaged record, the bags are repaired (``_repair``) and
        the stream goes on after the last message it gave, from the repaired copies (which
        every later call reads); a bag that cannot be repaired raises ``BagError``.
        """
        by_topic = {t: r for r, t in roles.items()}
        last_t, n_last = -1, 0  # ns: the last message read, and how many were read at that time
        while True:
            conns = [c for c in self.reader.connections if c.topic in by_topic]
            if not conns:  # rosbags reads every connection when given none
                return
            skip_t, skip_n = last_t, n_last  # read before a repair: not given again
            try:
                for conn, t, raw in self.reader.messages(connections=conns):
                    if t < skip_t or (t == skip_t and skip_n > 0):
                        skip_n -= t == skip_t
                        continue
                    last_t, n_last = t, (n_last + 1 if t == last_t else 1)
                    try:
                        msg = self.reader.deserialize(raw, conn.msgtype)
                    except Exception:
                        if corrupt is not None:
                            corrupt[by_topic[conn.topic]] += 1
                        continue
                    yield by_topic[conn.topic], t * 1e-9, msg
                return
            except BagError:
                raise
            except Exception as e:
                if all(p in self._rewritten() for p in self._read_paths):
                    raise BagError(
                        f"{self._names()}: reading failed (truncated or corrupt bag?): {e}"
                    ) from e
                self.reader.close()
                self._open(self._repair(self._read_paths, only_unreadable=False, cause=e))


def stamp_of(msg: object, log_time: float) -> float:
    """The message's header stamp in seconds, or the log time for header-less messages."""
    h = getattr(msg, "header", None)
    if h is None:
        return log_time
    s = h.stamp.sec + 1e-9 * h.stamp.nanosec
    return s if s > 0 else log_time


def sha256(path: Path) -> str:
    """Checksum of a bag file, or of a ROS 2 folder's files in name order."""
    import hashlib

    h = hashlib.sha256()
    files = (
        sorted(p for p in Path(path).rglob("*") if p.is_file())
        if Path(path).is_dir()
        else [Path(path)]
    )
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def static_transforms(
    bag: BagSet, topic: str, corrupt: Counter | None = None
) -> dict[tuple[str, str], np.ndarray]:
    """``(parent, child) -> 4x4`` pose of child in parent, from a tf_static topic
    (undecodable messages counted in ``corrupt['tf_static']``)."""
    out: dict[tuple[str, str], np.ndarray] = {}
    for _, _, msg in bag.messages({"tf_static": topic}, corrupt):
        out.update(transforms_of(msg))
    return out


def transforms_of(msg) -> dict[tuple[str, str], np.ndarray]:
    """``(parent, child) -> 4x4`` pose of child in parent of one TFMessage."""
    from forestdata.geometry import transform_from_quat

    out = {}
    for tr in msg.transforms:
        r, p = tr.transform.rotation, tr.transform.translation
        out[(tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))] = transform_from_quat(
            np.array([r.w, r.x, r.y, r.z]), np.array([p.x, p.y, p.z])
        )
    return out
