"""Faults the simulator injects on demand, to test the converter (``forestdata simulate``).

A fault is a small object: a subclass of ``Fault`` that overrides the hooks it needs (every
default leaves the trajectory as it is). ``simulate_trajectory`` calls the hooks of each fault
in ``SimSettings.faults``, in list order, at fixed points:

- ``plan(streams)``: once, before the first message; a fault that picks messages returns a copy
  that knows their indices (the settings' faults stay as they are, for the next trajectory).
- per message, in log-time order: ``drops`` (not written), ``dark`` (the camera renders a night
  scene), ``image`` (the rendered frame), ``jpeg`` (its encoded bytes), ``stamp`` (a header
  stamp; the shifts of several faults add up in list order), ``imu`` (rate and specific force),
  ``serialized`` (the message's bytes in the bag).
- ``finish(paths, rng)``: once, after the bag files are closed (disk faults).

Sensors: ``lidar``, ``camera``, ``imu``, ``odom``, ``cmd``. Times ``t`` are trajectory seconds
(a lidar scan's is the time of its start); ``i`` is the index of a message in its sensor's
stream (scan ``k``, camera frame ``i``, ...); stamps are unix seconds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forestdata.errors import InputError

ABSURD_OFFSET = 3e8  # s: the ``AbsurdStamp`` fault (about 9.5 years ahead; fits int32 seconds)
CORRUPT_BLOCK = 4096  # bytes of one ``CorruptBlocks`` block
#: Sensors whose header stamps a ``SensorClock`` fault moves.
CLOCK_SENSORS = ("lidar", "camera", "imu", "odom")
#: Sensor names usable in dropout windows, and the topics they silence.
MODALITY_TOPICS = {
    "lidar": ("/velodyne_packets", "/velodyne_points"),
    "camera": ("/camera/image_raw/compressed",),
    "imu": ("/imu/data",),
    "odom": ("/husky_velocity_controller/odom",),
    "cmd": ("/cmd_vel",),
}


@dataclass(frozen=True)
class Window:
    """A time window ``[start, end)`` in trajectory seconds."""

    start: float
    end: float

    def __contains__(self, t: float) -> bool:
        return self.start <= t < self.end


def _in_any(t: float, windows: tuple[Window, ...]) -> bool:
    return any(t in w for w in windows)


@dataclass(frozen=True)
class Streams:
    """The message times of one trajectory, for ``Fault.plan``: ``times`` maps a sensor to its
    messages' trajectory times (s; lidar: scan starts), ``dropped(sensor, t)`` says whether the
    trajectory's faults drop the message of ``sensor`` at ``t``."""

    times: dict[str, np.ndarray]
    dropped: Callable[[str, float], bool]

    def first_kept(self, sensor: str, skip: int = 0) -> int:
        """Index of the first message of ``sensor`` at or after the middle of its stream
        without its first ``skip`` messages that is not dropped; ``skip - 1`` if none."""
        times = self.times[sensor][skip:]
        for i in range(len(times) // 2, len(times)):
            if not self.dropped(sensor, float(times[i])):
                return i + skip
        return skip - 1


class Fault:
    """A fault: the hooks ``simulate_trajectory`` calls (see the module docstring); each
    default changes nothing."""

    def plan(self, streams: Streams) -> Fault:
        """This fault for one trajectory whose message times are ``streams``."""
        return self

    def drops(self, sensor: str, t: float) -> bool:
        """Whether the message of ``sensor`` at ``t`` is not written."""
        return False

    def dark(self, t: float) -> bool:
        """Whether the camera frame at ``t`` is rendered as a night scene."""
        return False

    def image(self, img: np.ndarray, t: float, rng: np.random.Generator) -> np.ndarray:
        """The camera frame at ``t`` (``(H, W)`` uint8) after the fault; ``rng``: the camera's."""
        return img

    def jpeg(self, data: bytes, i: int, rng: np.random.Generator) -> bytes:
        """The JPEG bytes of camera frame ``i`` after the fault; ``rng``: the camera's."""
        return data

    def stamp(self, sensor: str, i: int, t: float, stamp: float) -> float:
        """The header stamp (unix s) of message ``i`` of ``sensor`` at ``t`` after the fault
        (a lidar scan's clock: its stamps are this plus their offsets in the scan)."""
        return stamp

    def imu(self, rate: np.ndarray, force: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The IMU rate (rad/s, (3,)) and specific force (m/s^2, (3,)) at ``t`` after the fault."""
        return rate, force

    def serialized(self, sensor: str, i: int, data: bytes) -> bytes:
        """The bytes written to the bag for message ``i`` of ``sensor`` after the fault."""
        return data

    def finish(self, paths: list[Path], rng: np.random.Generator) -> None:
        """Change the closed bag files ``paths`` (files or ROS 2 folders) in place; ``rng``: the
        trajectory's lidar stream, after its last scan."""


@dataclass(frozen=True)
class Dropout(Fault):
    """No messages of ``sensor`` (a key of ``MODALITY_TOPICS``) in ``windows``."""

    sensor: str
    windows: tuple[Window, ...]

    def __post_init__(self) -> None:
        if self.sensor not in MODALITY_TOPICS:
            raise InputError(
                f"unknown dropout modality {self.sensor!r}; known: {list(MODALITY_TOPICS)}"
            )

    def drops(self, sensor: str, t: float) -> bool:
        return sensor == self.sensor and _in_any(t, self.windows)


@dataclass(frozen=True)
class Night(Fault):
    """In ``windows`` the camera sees a dark, noisy scene."""

    windows: tuple[Window, ...]

    def dark(self, t: float) -> bool:
        return _in_any(t, self.windows)


@dataclass(frozen=True)
class Blackout(Fault):
    """In ``windows`` the camera's frames are black with sparse dim noise (lens covered; the
    messages are still sent)."""

    windows: tuple[Window, ...]

    def image(self, img: np.ndarray, t: float, rng: np.random.Generator) -> np.ndarray:
        if not _in_any(t, self.windows):
            return img
        return (rng.random(img.shape) < 0.01).astype(np.uint8) * 40


@dataclass(frozen=True)
class NanImu(Fault):
    """In ``windows`` the IMU's messages carry NaN rate and acceleration (a driver fault; the
    messages are still sent, their orientation kept)."""

    windows: tuple[Window, ...]

    def imu(self, rate: np.ndarray, force: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not _in_any(t, self.windows):
            return rate, force
        return np.full(3, np.nan), np.full(3, np.nan)


@dataclass(frozen=True)
class Corrupt(Fault):
    """One lidar message whose serialized bytes are cut to half and one camera message whose
    JPEG bytes are garbage: the first kept ones at or after the middle of the trajectory
    (``scan``, ``frame``: their indices, set by ``plan``; -1 none)."""

    scan: int = -1
    frame: int = -1

    def plan(self, streams: Streams) -> Fault:
        return dataclasses.replace(
            self, scan=streams.first_kept("lidar"), frame=streams.first_kept("camera")
        )

    def jpeg(self, data: bytes, i: int, rng: np.random.Generator) -> bytes:
        if i != self.frame:
            return data
        return bytes(rng.integers(0, 256, len(data), dtype=np.uint8))

    def serialized(self, sensor: str, i: int, data: bytes) -> bytes:
        return data[: len(data) // 2] if sensor == "lidar" and i == self.scan else data


@dataclass(frozen=True)
class AbsurdStamp(Fault):
    """One lidar scan (header and packet stamps) and one IMU message stamped
    ``ABSURD_OFFSET`` s ahead, the messages before and after them on the clock: a few messages
    after the ``Corrupt`` ones (``scan``, ``imu_index``: their indices, set by ``plan``)."""

    scan: int = -1
    imu_index: int = -1

    def plan(self, streams: Streams) -> Fault:
        return dataclasses.replace(
            self, scan=streams.first_kept("lidar", skip=3), imu_index=streams.first_kept("imu", 7)
        )

    def stamp(self, sensor: str, i: int, t: float, stamp: float) -> float:
        hit = (sensor == "lidar" and i == self.scan) or (sensor == "imu" and i == self.imu_index)
        return stamp + ABSURD_OFFSET if hit else stamp


@dataclass(frozen=True)
class SensorClock(Fault):
    """``sensor`` (a name of ``CLOCK_SENSORS``) stamps its headers on its own clock:
    ``offset`` s plus ``drift`` s per s of trajectory time (0 at the start) added to them; the
    log times stay. A lidar scan's shift is the one at its start, for all its stamps."""

    sensor: str
    offset: float = 0.0
    drift: float = 0.0

    def __post_init__(self) -> None:
        if self.sensor not in CLOCK_SENSORS:
            raise InputError(f"unknown clock fault sensor {self.sensor!r}; known: {CLOCK_SENSORS}")

    def stamp(self, sensor: str, i: int, t: float, stamp: float) -> float:
        return stamp + (self.offset + self.drift * t) if sensor == self.sensor else stamp


@dataclass(frozen=True)
class CorruptBlocks(Fault):
    """``n`` blocks of ``CORRUPT_BLOCK`` bytes of the first bag file overwritten by random
    bytes, spread evenly over 35 % to 65 % of the file (a disk fault)."""

    n: int

    def finish(self, paths: list[Path], rng: np.random.Generator) -> None:
        if not paths:
            return
        path = _data_file(paths[0])
        size = path.stat().st_size
        with open(path, "r+b") as fh:
            for f in np.linspace(0.35, 0.65, self.n):
                fh.seek(int(f * size))
                fh.write(rng.integers(0, 256, CORRUPT_BLOCK, dtype=np.uint8).tobytes())


@dataclass(frozen=True)
class Truncate(Fault):
    """The last bag file cut short, as a power loss leaves it: a ROS 1 bag in the middle of the
    data of the chunk at 80 % of the file (its last chunk incomplete, its index lost), a ROS 2
    MCAP or sqlite3 file at 80 % (an MCAP file's summary and footer lost)."""

    def finish(self, paths: list[Path], rng: np.random.Generator) -> None:
        if not paths:
            return
        path = _data_file(paths[-1])
        size = path.stat().st_size
        cut = int(size * 0.8)
        if path.suffix == ".bag":
            from rosbags.rosbag1 import Reader

            with Reader(path) as reader:
                chunks = sorted(reader.chunks.values(), key=lambda c: c.datapos)
            before = [c for c in chunks if c.datapos <= cut] or chunks[:1]
            cut = before[-1].datapos + before[-1].datasize // 2
        with open(path, "r+b") as fh:
            fh.truncate(cut)


def _data_file(path: Path) -> Path:
    """The file holding a bag's messages: the ROS 1 bag, or a ROS 2 folder's last MCAP or
    sqlite3 file."""
    return path if path.is_file() else sorted([*path.glob("*.mcap"), *path.glob("*.db3")])[-1]


def fault_list(
    dropouts: dict[str, Sequence[Window]] | None = None,
    night: Sequence[Window] = (),
    blackout: Sequence[Window] = (),
    nan_imu: Sequence[Window] = (),
    corrupt: bool = False,
    absurd_stamp: bool = False,
    clock_offset: dict[str, float] | None = None,
    clock_drift: dict[str, float] | None = None,
    corrupt_blocks: int = 0,
    truncate: bool = False,
) -> list[Fault]:
    """The faults of the ``forestdata simulate`` options, in the order their hooks apply:
    ``dropouts`` sensor -> windows, ``clock_offset`` / ``clock_drift`` sensor -> s, s per s."""
    offsets, drifts = clock_offset or {}, clock_drift or {}
    faults: list[Fault] = [Dropout(s, tuple(w)) for s, w in (dropouts or {}).items()]
    faults += [Night(tuple(night))] if night else []
    faults += [Blackout(tuple(blackout))] if blackout else []
    faults += [NanImu(tuple(nan_imu))] if nan_imu else []
    faults += [Corrupt()] if corrupt else []
    faults += [AbsurdStamp()] if absurd_stamp else []  # before the clocks: see ``Fault.stamp``
    clocks = {**offsets, **drifts}  # offsets' sensors first
    faults += [SensorClock(s, offsets.get(s, 0.0), drifts.get(s, 0.0)) for s in clocks]
    faults += [CorruptBlocks(corrupt_blocks)] if corrupt_blocks else []
    faults += [Truncate()] if truncate else []  # after the blocks: it reads the bag's chunks
    return faults
