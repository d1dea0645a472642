"""The conversion pipeline: one trajectory's bags -> one episode, through a per-episode cache.

``process_trajectory`` reads a trajectory in three streaming passes (never loading a bag whole)
and then labels the grid, one call per stage (the table in ``conversion/README.md``):

1. small streams (``streams``): IMU, command, wheel odometry, ground truth, terrain, static
   transforms; the IMU rotated into base once;
2. lidar (``LidarPass``, here): decode (``lidar``) -> register (``odometry``) -> gravity (first
   scan) -> heightmaps of the rolling map (``heightmap``) at the grid times, appended to disk;
3. camera (``camera``): the latest image per grid frame, into a memory-mapped file;
4. labels (``labels``): failures, label trajectory, velocities, IMU and command on the grid,
   availability flags; ground truth compared (``truth``) when the bag has it.

Everything lands in ``WORK/<trajectory>/`` (``cache``), written in a temporary folder and
renamed when complete: a cache folder that exists is finished, which is what ``--resume``
relies on. ``convert`` then writes the dataset from the caches with the foundation's
``DatasetWriter``.

Handling of bad input (each is counted in the episode's ``quality.input``):
a damaged bag (cut short, damaged records) is read from a repaired copy of what it still
holds (``bag``, ``repair``: ``input.truncated``, ``input.recovered_s``,
``input.damaged_files``); out-of-order samples are sorted, duplicate stamps dropped,
non-finite stamps dropped; a message whose stamp jumps beyond ``odometry.max_gap_s`` while
the stream's next stamps stay on the clock is corrupt (``resample.drop_isolated_stamps``);
lidar scans stamped at or before their predecessor are dropped (more than 10 % of them: an
error, the clock went backward); a stream whose offset header stamp - log time differs
from the reference stream's by more than ``clock.max_offset_s`` (a sensor on its own clock)
is shifted onto the reference clock with a warning, one whose offset drifts or jumps is an
error (``clocks``: ``input.clock``); a persistent forward jump of the lidar stamps beyond
``odometry.max_gap_s`` while the IMU stops too is an error; a lidar gap (longer than
``lidar_timeout``) with the IMU going on is a dropout: the motion across it is predicted
(``gaps``), the first scan after it re-registered against the map or, failing that, the map
restarted (a new ``pose.segment``), its frames unavailable and ``pose.valid`` false; gaps in
the other streams leave their frames unavailable (staleness); corrupt messages are skipped
and counted per stream; empty / all-NaN scans are missing lidar frames; scans with all-equal
point times are registered without deskewing (kiss-icp would abort the process); odometry
failures leave velocity labels unavailable and ``pose.valid`` false (the failure detector's
limits from the profile, else the bag: ``limits``); a robot that never moves gets zero
velocities (valid labels).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, Trajectory, sha256, static_transforms
from forestdata.conversion.cache import CacheWriter
from forestdata.conversion.camera import camera_pass
from forestdata.conversion.clocks import StreamClock
from forestdata.conversion.decoders import make_decoder
from forestdata.conversion.gaps import MotionSources, gyro_rotation, predict_motion
from forestdata.conversion.heightmap import RollingMap
from forestdata.conversion.labels import label_frames, trajectory_limits
from forestdata.conversion.lidar import LidarError, Scan
from forestdata.conversion.odometry import (
    GapPrediction,
    LidarOdometry,
    OdometryError,
    gravity_rotation,
)
from forestdata.conversion.profile import SENSORS, Profile
from forestdata.conversion.resample import drop_isolated_stamps, grid_index, grid_length
from forestdata.conversion.streams import Imu, Streams, read_small_streams
from forestdata.conversion.truth import label_errors, truth_frames

from forestdata.errors import UserError
from forestdata.geometry import (
    interpolate_poses,
    invert_transform,
    make_transform,
    transform_from_quat,
    yaw_of,
)
from forestdata.motion import measured_motion
from forestdata.schema import DT

HEIGHTMAP = "observation.lidar.heightmap"
HEIGHTMAP_MASK = "observation.lidar.heightmap_mask"
IMAGES = "observation.images.front"


class ConversionError(UserError, RuntimeError):
    """A trajectory cannot be converted; the message names it and says why."""


@dataclass
class Options:
    """Conversion settings that are not part of the robot's profile."""

    refine: bool = True
    assume_serialization: str | None = None
    image_size: int | None = None  # default: the profile's camera.image_size
    max_seconds: float | None = None  # convert only the first seconds of each bag (debugging)
    progress: bool = True
    extra: dict = field(default_factory=dict)


class StageTimer:
    """Wall seconds per stage name, summed over the calls of ``with timer(name):``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0


# --- pass 1: static transforms and small streams -------------------------------------------------


def sensor_extrinsics(profile: Profile, tf: dict) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Pose of each sensor in base (4x4) from the profile, else the bag's static transforms."""
    base, out, how = profile.frames.base, {}, {}
    for sensor in SENSORS:
        given, frame = profile.extrinsics.get(sensor), getattr(profile.frames, sensor)
        if given is not None:
            x = np.asarray(given, dtype=np.float64)
            out[sensor] = transform_from_quat(x[3:7], x[:3])
            how[sensor] = "profile"
        elif (base, frame) in tf:
            out[sensor] = tf[(base, frame)]
            how[sensor] = "tf_static"
        elif (frame, base) in tf:
            out[sensor] = invert_transform(tf[(frame, base)])
            how[sensor] = "tf_static (inverted)"
        else:
            out[sensor] = np.eye(4)
            how[sensor] = "identity (not in profile nor tf_static)"
    return out, how


def _read_extrinsics_and_streams(bag: BagSet, roles: dict, profile: Profile, t_end, source):
    """Pass 1: ``(T_base_sensor per sensor, how each was found, Streams)``; the IMU is rotated
    into base with its extrinsics right after reading, and the streams put on the reference
    clock (``clocks``; ``source`` names the bag in messages)."""
    corrupt = Counter()  # undecodable messages of this pass, per role
    tf = static_transforms(bag, roles["tf_static"], corrupt) if "tf_static" in roles else {}
    extrinsics, how = sensor_extrinsics(profile, tf)
    max_jump = profile.odometry.max_gap_s  # s: a corrupt stamp jumps further than this
    streams = read_small_streams(
        bag,
        roles,
        t_end,
        extrinsics["imu"],
        corrupt,
        max_jump,
        profile.clock,
        source,
        profile.lidar.metadata,
    )
    if "tf_static" in roles:
        streams.counts["tf_static"] = {"transforms": len(tf), "corrupt": corrupt["tf_static"]}
    return extrinsics, how, streams


# --- pass 2: lidar -------------------------------------------------------------------------------


@dataclass
class LidarResult:
    """What the lidar pass hands on: the odometry at the scans and the grid it defines."""

    stamps: np.ndarray  # (K,) s, scan stamps (a scan's latest point time)
    poses: np.ndarray  # (K, 4, 4) T_map_base at the stamps; map: gravity-aligned, base at scan 0
    segments: np.ndarray  # (K,) int64, the odometry's map segment of each scan (+1: restarted)
    grid: np.ndarray  # (N,) s, grid times from the first scan's stamp to the last scan
    heightmap_ok: np.ndarray  # (N,) bool, the lidar availability flag
    gravity_method: str
    counts: dict  # scans used, empty, corrupt, out of order, failed, equal-time
    clock: StreamClock  # the scans' clock (their stamps already shifted by its ``shift``)
    # per lidar gap: start (s after the first scan), seconds, prediction sources, outcome
    # (``bridged``: re-registered in the same map; ``new_segment``: the map restarted) and how
    # the first scan after it was placed (``reacquisition``: ``registered`` from the
    # prediction, ``relocalized`` by the global registration, or ``new_segment``)
    gaps: list[dict]


class LidarPass:
    """Pass 2, one scan at a time: decode -> register -> gravity (at the first scan) ->
    heightmaps at the grid times the scan closes -> the scan into the rolling map.

    Frames: ``lidar0`` is the lidar at the first scan; the map frame is the base at the first
    scan, levelled by gravity (``odometry.gravity_rotation``). The grid starts at the first
    scan's stamp ``grid0``: frame ``k`` is at ``grid0 + k * DT`` (s). Scan stamps are put on
    the reference clock (``reference_offset`` s, ``clocks.StreamClock``) before they are used.
    """

    def __init__(
        self,
        profile: Profile,
        refine: bool,
        imu: Imu,
        T_base_lidar: np.ndarray,
        cache: CacheWriter,
        timer: StageTimer,
        source: Path,
        reference_offset: float = 0.0,
        motion: MotionSources | None = None,
    ) -> None:
        hm = profile.heightmap
        self.cells, self.size_m = hm.cells, hm.size_m
        # m^2: lidar points within the rolling map's radius (+ 1 m margin) go into the map
        self.near_r2 = (hm.map_radius_m + 1.0) ** 2
        self.rolling_map = RollingMap(hm.max_scans, hm.map_radius_m, hm.fine_m, hm.window_m)
        self.odometry = LidarOdometry(profile.odometry, profile.refinement if refine else None)
        self.lidar_settings = profile.lidar
        self.lidar_timeout = profile.lidar_timeout  # s: longer scan gaps are stale
        self.gyro_prior = profile.odometry.gyro_prior
        self.max_gap = profile.odometry.max_gap_s  # s: longer ones are an error
        self.gravity = profile.gravity
        self.max_clock_offset = profile.clock.max_offset_s  # s
        self.reference_offset = reference_offset  # s, the reference clock's stamp - log time
        self.imu, self.timer, self.source = imu, timer, source
        # what predicts the motion across lidar gaps (``gaps.predict_motion``)
        empty = np.zeros((0, 3))
        self.motion = motion or MotionSources(imu.t, imu.gyro, imu.acc, empty, empty, 0.5)
        self.heightmap_settings = hm
        self.T_base_lidar = T_base_lidar
        self.T_lidar_base = invert_transform(T_base_lidar)
        self.heightmaps = cache.appender(HEIGHTMAP, (3, self.cells, self.cells), np.float32)
        self.masks = cache.appender(HEIGHTMAP_MASK, (self.cells, self.cells), np.bool_)
        self.heightmap_ok: list[bool] = []  # per grid frame written so far
        self.stamps: list[float] = []  # s, per registered scan
        self.poses: list[np.ndarray] = []  # T_map_base per registered scan
        self.segments: list[int] = []  # the odometry's map segment per registered scan
        self.gaps: list[dict] = []  # per lidar gap: start (s into the bag), seconds, outcome
        self.T_map_lidar0: np.ndarray | None = None  # set at the first scan
        self.grid0 = 0.0
        self.gravity_method = ""
        self.counts = {"scans": 0, "empty": 0, "corrupt": 0, "out_of_order": 0, "failed": 0}

    def run(self, bag: BagSet, topic: str, t_end: float | None, bar) -> LidarResult:
        """Every scan of ``topic`` up to log time ``t_end`` (s); ``bar`` counts messages.
        A scan whose stamp jumps more than ``odometry.max_gap_s`` while the scans after it
        stay on the clock is corrupt (``resample.drop_isolated_stamps``): dropped, counted.
        Then the scans are put on the reference clock (``clocks.StreamClock.align``)."""
        decoder = make_decoder(bag, topic, self.lidar_settings)
        corrupt = Counter()  # undecodable messages of this pass
        clock = StreamClock(
            self.source, topic, "lidar", self.reference_offset, self.max_clock_offset
        )
        scans = self._scans(bag.messages({"lidar": topic}, corrupt), decoder, t_end, bar)
        scans = drop_isolated_stamps(scans, _scan_stamp, self.max_gap, self._corrupt_scan)
        for _, scan in clock.align(scans, _log_time, _scan_stamp, _shifted_scan):
            self.step(scan)
        bar.close()
        clock.check()
        self.counts["corrupt"] += corrupt["lidar"]
        return self._finish(topic, clock)

    def step(self, scan: Scan) -> bool:
        """One decoded scan (stamp on the reference clock): dropped if at or before the last
        one, else registered, the heightmaps it closes appended, the scan into the rolling
        map. Whether it was registered (``stamps``, ``poses`` grew by one)."""
        if not self._in_order(scan):
            return False
        T_lidar0_lidar = self._register(scan)
        if T_lidar0_lidar is None:
            return False
        self._add(scan, T_lidar0_lidar)
        return True

    def _scans(self, messages, decoder, t_end: float | None, bar) -> Iterator[tuple]:
        """``(log time s, scan)`` of the lidar messages up to log time ``t_end`` (s)."""
        for log_time, frame in decoder.frames(_counted(messages, bar)):
            if t_end is not None and log_time > t_end:
                break
            scan = self._decode(decoder, frame)
            if scan is not None:
                yield log_time, scan

    def _corrupt_scan(self, item: tuple) -> None:
        self.counts["corrupt"] += 1

    def _decode(self, decoder, frame) -> Scan | None:
        """The scan of a frame (``decoder.frames``; in the lidar frame); ``None`` (counted)
        if corrupt or empty."""
        try:
            with self.timer("decode"):
                scan = decoder.decode(frame)
        except LidarError:
            self.counts["corrupt"] += 1
            return None
        if scan is None:
            self.counts["empty"] += 1
        return scan

    def _in_order(self, scan: Scan) -> bool:
        """False (counted) for a scan at or before the last one; a clock jump (a gap over
        ``odometry.max_gap_s`` that the IMU's messages do not go on through) is an error."""
        if not self.stamps:
            return True
        last = self.stamps[-1]
        if scan.stamp <= last:
            self.counts["out_of_order"] += 1
            return False
        if scan.stamp - last > self.max_gap and not self.motion.covered(
            self.imu.t, last, scan.stamp
        ):  # the IMU stops too: no lidar dropout, the recording or the clock jumped
            raise ConversionError(
                f"{self.source}: the lidar stamps jump forward by {scan.stamp - last:.1f} s "
                f"after {last - self.stamps[0]:.1f} s (more than odometry.max_gap_s = "
                f"{self.max_gap:g} s): a clock jump or a long recording gap; split the bag "
                "there, or convert the part before it with --max-seconds"
            )
        return True

    def _register(self, scan: Scan) -> np.ndarray | None:
        """``T_lidar0_lidar`` at ``scan.stamp``; ``None`` (counted) if it cannot register.
        The first scan after a lidar gap (longer than ``lidar_timeout``) is registered from
        the motion predicted across the gap (``_gap_prediction``)."""
        gap, rotation = None, None
        if self.stamps and scan.stamp - self.stamps[-1] > self.lidar_timeout:
            gap = self._gap_prediction(scan.stamp)
        elif self.stamps and self.gyro_prior:  # the interval's rotation from the gyro
            R_base = gyro_rotation(self.motion, self.stamps[-1], scan.stamp)
            if R_base is not None:
                R_lidar_base = self.T_lidar_base[:3, :3]
                rotation = R_lidar_base @ R_base @ R_lidar_base.T
        segment = self.odometry.segment
        try:
            with self.timer("odometry"):
                T_lidar0_lidar = self.odometry.register(scan, gap, rotation)
        except OdometryError:  # too few points in range to register
            self.counts["failed"] += 1
            return None
        self.counts["scans"] += 1
        if gap is not None:
            new_segment = self.odometry.segment != segment
            if new_segment:  # the rolling map's scans are in the old segment's frame
                hm = self.heightmap_settings
                self.rolling_map = RollingMap(hm.max_scans, hm.map_radius_m, hm.fine_m, hm.window_m)
            fit = self.odometry.last_fit
            self.gaps[-1].update(
                outcome="new_segment" if new_segment else "bridged",
                reacquisition=self.odometry.last_reacquisition,
                fitness=None if fit is None else round(fit.fitness, 3),
                rmse_m=None if fit is None or not np.isfinite(fit.rmse) else round(fit.rmse, 3),
            )
        return T_lidar0_lidar

    def _gap_prediction(self, stamp: float) -> GapPrediction:
        """The lidar's motion from the last registered scan to ``stamp`` (s), predicted from
        the IMU, wheel odometry or command (``gaps.predict_motion``), in the lidar frame."""
        last, T_map_base = self.stamps[-1], self.poses[-1]
        v0 = np.zeros(3)  # m/s, base frame: the velocity over the last scan interval
        if len(self.stamps) > 1:
            rel = invert_transform(self.poses[-2]) @ T_map_base
            v0 = rel[:3, :3].T @ rel[:3, 3] / (last - self.stamps[-2])
        R0 = T_map_base[:3, :3]
        across, how = predict_motion(self.motion, last, stamp, R0, v0)
        # the sweep before the stamp, from the base's pose and velocity at its start
        T_start = T_map_base @ predict_motion(self.motion, last, stamp - DT, R0, v0)[0]
        sweep, _ = predict_motion(self.motion, stamp - DT, stamp, T_start[:3, :3], v0)
        to_lidar = self.T_lidar_base, self.T_base_lidar
        gap = {
            "start_s": last - self.stamps[0],
            "seconds": stamp - last,
            "prediction": how,
            "outcome": "unregistered",  # until a scan after it registers
        }
        if self.gaps and self.gaps[-1]["outcome"] == "unregistered":
            self.gaps[-1] = gap  # the scan after it failed to register: the same gap, longer
        else:
            self.gaps.append(gap)
        return GapPrediction(
            motion=to_lidar[0] @ across @ to_lidar[1],
            scan_motion=to_lidar[0] @ sweep @ to_lidar[1],
            seconds=stamp - last,
        )

    def _level(self, stamp: float) -> None:
        """At the first scan: the map frame (base levelled by gravity) and the grid start."""
        imu = self.imu
        R_map_base0, self.gravity_method = gravity_rotation(
            imu.t,
            imu.acc,
            imu.gyro,
            stamp,
            self.gravity.still_seconds,
            self.gravity.gyro_still,
            imu.orientation,
            imu.R_base_imu,
        )
        self.T_map_lidar0 = make_transform(R_map_base0, np.zeros(3)) @ self.T_base_lidar
        self.grid0 = stamp

    def _add(self, scan: Scan, T_lidar0_lidar: np.ndarray) -> None:
        """A registered scan: the heightmaps it closes, then the scan into the rolling map."""
        if self.T_map_lidar0 is None:
            self._level(scan.stamp)
        T_map_lidar = self.T_map_lidar0 @ T_lidar0_lidar
        T_map_base = T_map_lidar @ self.T_lidar_base
        with self.timer("heightmap"):
            if self.stamps:
                self._heightmaps_between(self.stamps[-1], self.poses[-1], scan.stamp, T_map_base)
            self._add_to_map(scan, T_map_lidar, T_map_base)
        self.stamps.append(scan.stamp)
        self.poses.append(T_map_base)
        self.segments.append(self.odometry.segment)

    def _heightmaps_between(self, s_prev, T_prev, s, T_map_base) -> None:
        """Heightmaps at the grid times in ``[s_prev, s)`` (s): the map holds the scans up to
        the previous one (this one is added after); the base pose is interpolated on SE(3)
        between the two scans. Scans further apart than ``lidar_timeout``: empty frames."""
        k_prev, k = grid_index(s_prev, self.grid0), grid_index(s, self.grid0)
        while len(self.heightmap_ok) < k_prev:  # frames skipped by a gap before s_prev (none)
            self._append_empty()
        if k <= k_prev:
            return
        grid_times = self.grid0 + DT * np.arange(k_prev, k)
        P = interpolate_poses(np.array([s_prev, s]), np.stack([T_prev, T_map_base]), grid_times)
        for T_map_base_k in P:
            if s - s_prev > self.lidar_timeout:
                self._append_empty()
            else:
                self._append_query(T_map_base_k)

    def _append_query(self, T_map_base: np.ndarray) -> None:
        """The next frame's heightmap: the rolling map around the base, heading-aligned."""
        h, m = self.rolling_map.query(
            T_map_base[:3, 3], float(yaw_of(T_map_base[:3, :3])), self.cells, self.size_m
        )
        self._append(h, m, bool(m.any()))

    def _append_empty(self) -> None:
        c = self.cells
        self._append(np.zeros((3, c, c)), np.zeros((c, c), bool), False)

    def _append(self, heightmap: np.ndarray, mask: np.ndarray, ok: bool) -> None:
        self.heightmaps.append(heightmap)
        self.masks.append(mask)
        self.heightmap_ok.append(ok)

    def _add_to_map(self, scan: Scan, T_map_lidar: np.ndarray, T_map_base: np.ndarray) -> None:
        """The scan's full-resolution points near the robot, deskewed to its stamp, into the
        rolling map (map frame), centred on the base."""
        xy = scan.points[:, :2]  # m, lidar frame
        near = np.einsum("ij,ij->i", xy, xy) <= self.near_r2
        points = self.odometry.deskew_points(scan.points[near], scan.times[near])
        points_map = points @ T_map_lidar[:3, :3].T + T_map_lidar[:3, 3]
        self.rolling_map.add(points_map, scan.intensity[near], T_map_base[:3, 3])

    def close_frames(self) -> int:
        """The heightmaps of the grid times up to the last scan that no later scan closed
        (the last grid time can coincide with the last scan: its heightmap is the full map);
        returns the number of grid frames up to the last scan."""
        n = grid_length(self.stamps[-1], self.grid0)
        while len(self.heightmap_ok) < n:
            self._append_query(self.poses[-1])
        return n

    def _finish(self, topic: str, clock: StreamClock) -> LidarResult:
        """Checks on the whole pass, and the heightmaps of the grid times up to the last scan."""
        total = sum(self.counts.values())
        if self.counts["out_of_order"] > 0.1 * max(total, 1):
            raise ConversionError(
                f"{self.source}: {self.counts['out_of_order']} of {total} lidar scans have "
                "stamps at or before their predecessor's (a clock that jumped backward?)"
            )
        self.counts["equal_time_scans"] = self.odometry.equal_time_scans
        self.counts["gaps"] = len(self.gaps)
        if len(self.stamps) < 2:
            raise ConversionError(
                f"{self.source}: fewer than 2 usable lidar scans on {topic} ({self.counts})"
            )
        n = self.close_frames()
        return LidarResult(
            np.asarray(self.stamps),
            np.stack(self.poses),
            np.asarray(self.segments, dtype=np.int64),
            self.grid0 + DT * np.arange(n),
            np.asarray(self.heightmap_ok[:n], dtype=bool),
            self.gravity_method,
            self.counts,
            clock,
            self.gaps,
        )


def _log_time(item: tuple) -> float:
    return item[0]


def _counted(messages, bar) -> Iterator[tuple]:
    """``messages`` as they are, each counted on the progress ``bar``."""
    for item in messages:
        bar.update(1)
        yield item


def _scan_stamp(item: tuple) -> float:
    return item[1].stamp


def _shifted_scan(item: tuple, shift: float) -> tuple:
    """``(log time, scan)`` with the scan's stamp and point times moved by ``shift`` s."""
    log_time, scan = item
    return log_time, replace(scan, times=scan.times + shift, stamp=scan.stamp + shift)


# --- one trajectory ------------------------------------------------------------------------------


@dataclass
class BagPasses:
    """What the three passes over a trajectory's bags hand to the labelling (times in s)."""

    roles: dict  # role -> topic
    role_notes: dict  # how each role was matched (``BagSet.resolve_roles``)
    extrinsics: dict  # sensor -> (4, 4) T_base_sensor
    extrinsics_how: dict  # sensor -> where its extrinsics came from
    streams: Streams  # pass 1: the small streams, the IMU in base, on the reference clock
    lidar: LidarResult  # pass 2: scan poses, the grid, heightmap availability
    camera_ok: np.ndarray  # pass 3: (N,) bool, a grid frame holds an image
    camera_counts: dict  # pass 3: images used, corrupt, ...
    camera_clock: StreamClock | None  # the camera's clock (None: no camera)
    start_time: float  # s, the bag's first log time
    damage: dict  # truncated, recovered seconds, damaged files (``BagSet.damage``)


def process_trajectory(
    traj: Trajectory,
    profile: Profile,
    work_dir: Path,
    site: str,
    trajectory: str,
    options: Options | None = None,
    progress_position: int = 0,
) -> Path:
    """Convert one trajectory to its cache folder ``work_dir/<trajectory>`` and return it:
    three passes over its bags, the labels on the grid, the episode's record."""
    options = options or Options()
    cache, timer = CacheWriter(work_dir, trajectory), StageTimer()
    passes = _read_bags(traj, profile, options, cache, timer, trajectory, progress_position)
    lidar, streams = passes.lidar, passes.streams
    limits = trajectory_limits(profile, streams)  # the failure detector's, recorded in settings
    with timer("labels"):  # labels, IMU, command, availability on the grid
        frames, available, quality = label_frames(
            lidar.stamps,
            lidar.poses,
            lidar.segments,
            lidar.grid,
            streams,
            lidar.heightmap_ok,
            passes.camera_ok,
            profile,
            limits,
        )
    quality.update(_pass_quality(passes, profile))
    quality["motion"] = measured_motion(
        frames["observation.velocity.linear"], frames["observation.velocity.angular"], available, DT
    ).record()  # standstill and back-and-forth shares (forestdata.motion)
    if streams.has_truth:  # simulator bags: truth.* and the labels' error
        classes = profile.terrain_classes
        frames.update(truth_frames(streams.ground_truth, streams.terrain, lidar.grid, classes))
        quality["truth"] = label_errors(frames, available)
    timer.seconds["total"] = sum(timer.seconds.values())
    quality["timing_s"] = {k: round(v, 3) for k, v in timer.seconds.items()}
    quality["lidar_scans"] = int(len(lidar.stamps))
    meta = _episode_meta(traj, profile, options, site, trajectory, passes, quality, timer)
    meta["settings"]["failure_detector"] = limits.record()  # the limits used (odometry: given)
    return cache.commit(frames, len(lidar.grid), meta, lidar.stamps, lidar.poses)


def _read_bags(
    traj: Trajectory,
    profile: Profile,
    options: Options,
    cache: CacheWriter,
    timer: StageTimer,
    trajectory: str,
    progress_position: int,
) -> BagPasses:
    """The three streaming passes over the trajectory's bags: small streams (pass 1), lidar
    (pass 2, its heightmaps appended to ``cache``), camera (pass 3, into ``cache``)."""
    with BagSet(traj.paths, options.assume_serialization) as bag:
        roles, role_notes = bag.resolve_roles(profile)
        t_end = bag.start_time + options.max_seconds if options.max_seconds else None
        with timer("read_small"):  # pass 1: small streams, the IMU in base
            extrinsics, extrinsics_how, streams = _read_extrinsics_and_streams(
                bag, roles, profile, t_end, traj.paths[0]
            )
        # pass 2: lidar odometry, the grid, heightmaps (timed per step inside)
        bar = _progress(
            bag.count(roles["lidar"]), f"{trajectory} lidar", progress_position, options
        )
        lidar_pass = LidarPass(
            profile,
            options.refine,
            streams.imu.finite(),
            extrinsics["lidar"],
            cache,
            timer,
            traj.paths[0],
            streams.reference_offset,
            MotionSources.of(streams, profile.command_timeout),
        )
        lidar = lidar_pass.run(bag, roles["lidar"], t_end, bar)
        with timer("camera"):  # pass 3: images on the grid
            camera_ok, camera_counts, camera_clock = _camera_pass(
                bag, roles, profile, options, cache, lidar.grid, t_end, traj.paths[0], streams
            )
        return BagPasses(
            roles,
            role_notes,
            extrinsics,
            extrinsics_how,
            streams,
            lidar,
            camera_ok,
            camera_counts,
            camera_clock,
            bag.start_time,
            bag.damage(),
        )


def _camera_pass(bag, roles, profile, options, cache, grid, t_end, source, streams):
    """Pass 3: ``(camera_ok (N,) bool, counts, the camera's StreamClock or None)``, each image
    on the grid frame whose window holds its stamp (s, put on the reference clock)."""
    camera_clock = None
    if "camera" in roles:
        camera_clock = StreamClock(
            source,
            roles["camera"],
            "camera",
            streams.reference_offset,
            profile.clock.max_offset_s,
        )
    camera_ok, camera_counts = camera_pass(
        bag,
        roles.get("camera"),
        cache.path(IMAGES),
        grid,
        options.image_size or profile.camera.image_size,
        t_end,
        profile.odometry.max_gap_s,
        camera_clock,
    )
    return camera_ok, camera_counts, camera_clock


def _pass_quality(passes: BagPasses, profile: Profile) -> dict:
    """The quality entries of the passes: gravity, lidar gaps, ``input`` (per-stream counts,
    damage, clocks)."""
    lidar, streams = passes.lidar, passes.streams
    clocks = [*streams.clocks.values(), lidar.clock, passes.camera_clock]
    return {
        "gravity_method": lidar.gravity_method,
        "lidar_gaps": lidar.gaps,
        "input": {
            "lidar": lidar.counts,
            "camera": passes.camera_counts,
            **streams.counts,
            **passes.damage,
            "clock": _clock_quality(profile, passes.roles, clocks),
        },
    }


def _episode_meta(traj, profile, options, site, trajectory, passes, quality, timer) -> dict:
    """``episode.json``: where the episode came from, its grid, settings and quality."""
    lidar = passes.lidar
    image_size = options.image_size or profile.camera.image_size
    settings = _settings(
        traj,
        profile,
        options,
        passes.roles,
        passes.role_notes,
        passes.extrinsics,
        passes.extrinsics_how,
    )
    return {
        "trajectory": trajectory,
        "site": site,
        "sources": [{"file": p.name, "sha256": sha256(p)} for p in traj.paths],
        "start_time": float(passes.start_time),
        "grid_start": float(lidar.grid[0]),
        "num_frames": len(lidar.grid),
        "profile": profile.name,
        "settings": {"grid_start": float(lidar.grid[0]), **settings, "image_size": image_size},
        "quality": quality,
        "timing_s": timer.seconds,
        "lidar_scans": int(len(lidar.stamps)),
        "has_truth": passes.streams.has_truth,
        "terrain_classes": list(profile.terrain_classes),
    }


def _clock_quality(profile: Profile, roles: dict, clocks: list) -> dict:
    """``quality.input.clock``: the reference clock (a role, or ``log`` for the bag's log
    time), the threshold (s), and per topic its role, offset, spread and shift (s)."""
    reference = profile.clock.reference
    return {
        "reference": reference if reference in roles else "log",
        "max_offset_s": profile.clock.max_offset_s,
        "topics": {c.topic: c.summary() for c in clocks if c is not None},
    }


def _progress(total: int, desc: str, position: int, options: Options):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="scan",
        position=position,
        leave=False,
        disable=not options.progress,
    )


def _settings(traj, profile, options, roles, role_notes, extrinsics, extrinsics_how) -> dict:
    """The conversion settings recorded in ``episode.json`` (what ``map`` needs to read the
    bags again, and what the episode was made with)."""
    return {
        "source_paths": [p.name for p in traj.paths],  # relative to BAG_DIR: no machine path
        "assume_serialization": options.assume_serialization,
        "roles": roles,
        "role_matching": role_notes,
        "extrinsics": extrinsics_how,
        "T_base_lidar": extrinsics["lidar"].tolist(),
        "refine": options.refine,
        "odometry": asdict(profile.odometry),
        "refinement": asdict(profile.refinement) if options.refine else None,
        "heightmap": asdict(profile.heightmap),
        "command_timeout": profile.command_timeout,
    }
