"""The online front end: sensor messages, as they arrive, to the model's per-frame inputs on the
0.1 s grid, from the past only.

``OnlineFrontEnd`` is the converter's per-scan code driven one message at a time: the lidar
decoders (``decoders.message_decoder``), ``pipeline.LidarPass.step`` (registration by
``odometry.LidarOdometry.register`` with the gyro prior and the gap prediction, gravity at the
first scan, the rolling map and its heightmaps), the camera's ``camera.image_frame`` and the
label functions of ``labels`` and ``resample`` evaluated at each new grid time. Only the
velocity differs from the dataset's labels: the labels come from the forward-backward
lidar-IMU smoother over the whole bag; here the pose comes from its forward half
(``fusion.ForwardFusion``: the attitude filter with the gyro bias of the scans so far, and
the forward Kalman filter, without the Rauch-Tung-Striebel pass and without zero-velocity
updates), and ``observation.velocity.*`` are ``geometry.velocity_labels`` of those poses.

Frames and latency: the grid starts at the first registered scan's stamp ``grid_start``
(s); frame ``k`` is at ``t_k = grid_start + k * DT``. It is emitted when the first scan
stamped after ``t_k`` has been registered (the converter's rule: a frame's heightmap and
pose are interpolated between the scans either side of ``t_k``), so the latency is one scan
interval (<= 0.1 s at 10 Hz, plus the registration's time); the IMU mean over ``(t_k - DT,
t_k]``, the command held at ``t_k`` and the latest image in ``(t_k - DT, t_k]`` are read from
the messages that arrived by then. The map frame is levelled at the first scan from the IMU
samples up to that scan (the converter may look up to ``2 + gravity.still_seconds`` s ahead).

What the converter does over the whole bag that is not done here: sorting and cleaning the
streams (``resample.clean_stamps``, ``drop_isolated_stamps``: an out-of-order message is an
``InputError`` here), the clock alignment (``clocks``: every stream is taken to be on one
clock), the failure detector's limits measured over the whole bag (here: over the streams so
far, every ``LIMITS_EVERY_S``), bridging of failed scans (a failed interval's frames lose
their velocity flag), topic matching by type (roles by the profile's topic names only), Ouster
packets, ground truth and terrain.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, stamp_of, transforms_of, typestore
from forestdata.conversion.camera import image_frame
from forestdata.conversion.decoders import message_decoder
from forestdata.conversion.fusion import ForwardFusion, Noise
from forestdata.conversion.gaps import MotionSources, pose_validity
from forestdata.conversion.labels import grid_poses, velocity_available, velocity_lost
from forestdata.conversion.lidar import LidarError
from forestdata.conversion.limits import detector_limits
from forestdata.conversion.odometry import scan_failures
from forestdata.conversion.pipeline import LidarPass, StageTimer, sensor_extrinsics
from forestdata.conversion.profile import Profile, load_profile
from forestdata.conversion.resample import grid_index, hold_command, window_mean
from forestdata.conversion.streams import Imu, stream_row

from forestdata.errors import InputError
from forestdata.geometry import matrix_to_quat, velocity_labels
from forestdata.messages import RawMessage
from forestdata.schema import DT, MODALITIES

#: s: without a lidar scan this long after the first message, the input is wrong
FIRST_LIDAR_S = 1.0
#: registered scans kept for the frames (the scans either side of the frames being emitted)
SCAN_WINDOW = 8
#: s: the failure detector's limits are measured again over the streams so far this often
LIMITS_EVERY_S = 10.0
#: roles the front end reads (ground truth and terrain are not the robot's)
ONLINE_ROLES = ("lidar", "imu", "camera", "command", "wheel_odometry", "tf_static")


class _MemoryFrames:
    """Where ``LidarPass`` appends its heightmaps and masks: in-memory queues, one per key
    (the front end takes each frame out as it emits it)."""

    def __init__(self) -> None:
        self.queues: dict[str, deque] = {}

    def appender(self, key: str, shape: tuple, dtype) -> deque:
        self.queues[key] = deque()
        return self.queues[key]


@dataclass
class _ScanState:
    """A registered scan: stamp (s), registered and fused ``T_map_base``, segment, failed."""

    stamp: float
    registered: np.ndarray
    fused: np.ndarray
    segment: int
    failed: bool
    gyro_bias: np.ndarray  # rad/s, the forward filter's at this scan


class OnlineFrontEnd:
    """Sensor messages in arrival order (``push``) -> dataset frames on the 0.1 s grid
    (``frames``), causally (the module docstring says what each frame is built from).

    ``profile``: the conversion profile (a name, a YAML path or a ``Profile``): topics by
    name, rates, frames, every stage's settings. ``static_transforms``: ``(parent, child) ->
    4x4`` as ``bag.static_transforms`` reads them (``None``: from the ``tf_static`` topic's
    messages that arrive before the first IMU or lidar message; the profile's ``extrinsics``
    come first either way). ``image_size``: px (default the profile's). ``refine``: the
    refinement stage, as ``convert`` (``--no-refine``)."""

    def __init__(
        self,
        profile: str | Path | Profile = "simulator",
        static_transforms: dict[tuple[str, str], np.ndarray] | None = None,
        image_size: int | None = None,
        refine: bool = True,
    ) -> None:
        self.profile = profile if isinstance(profile, Profile) else load_profile(profile)
        topics = self.profile.topics
        self.roles = {topics[r].topic: r for r in ONLINE_ROLES if r in topics and topics[r].topic}
        self.lidar_topic = topics["lidar"].topic
        self.image_size = image_size or self.profile.camera.image_size
        self.refine = refine
        self.tf = dict(static_transforms or {})
        self.extrinsics: dict[str, np.ndarray] | None = None  # fixed at the first sensor message
        self.typestore = typestore(ros1=True)
        self.timer = StageTimer()  # s per stage: lidar (decode, odometry, heightmap), imu, ...
        self.imu_rows: deque = deque()  # [t, acc, gyro, orientation] rows, IMU frame, a window
        self.command: list[list[float]] = []  # t, linear x m/s, angular z rad/s
        self.wheel: list[list[float]] = []  # t, forward speed m/s
        self.gyro_norms: list[float] = []  # rad/s, for the failure detector's limits
        self.limits, self.limits_at = detector_limits(None, None), -np.inf
        self.lidar: LidarPass | None = None
        self.decoder = None
        self.memory = _MemoryFrames()
        labels = self.profile.labels
        self.fusion = ForwardFusion(Noise.of(labels), labels.tau)
        self.scans: deque[_ScanState] = deque(maxlen=SCAN_WINDOW)
        self.images: dict[int, np.ndarray] = {}  # frame -> its latest image so far
        self.early_images: deque = deque()  # (stamp s, image) before the first scan
        self.counts = {"messages": 0, "scans": 0, "empty_scans": 0, "corrupt": 0}
        self.emitted = 0  # frames emitted so far
        self._ready: list[dict[str, np.ndarray]] = []
        self._first_ns: int | None = None
        self._last: RawMessage | None = None

    # --- input ------------------------------------------------------------------------------

    def push(self, msg: RawMessage) -> None:
        """One message, in arrival order: an out-of-order one, one of a type its role does not
        accept or that cannot be deserialized, and a stream without a lidar scan in its first
        ``FIRST_LIDAR_S`` are an ``InputError`` naming the topic and time."""
        t = msg.stamp_ns * 1e-9
        if self._last is not None and msg.stamp_ns < self._last.stamp_ns:
            raise InputError(
                f"{msg.topic}: message at {t:.6f} s arrives after one at "
                f"{self._last.stamp_ns * 1e-9:.6f} s ({self._last.topic}): push messages in "
                "time order"
            )
        self._first_ns = msg.stamp_ns if self._first_ns is None else self._first_ns
        self._last = msg
        self.counts["messages"] += 1
        role = self.roles.get(msg.topic)
        if role is not None:
            with self.timer(role):
                self._handle(role, self._deserialize(msg, role), t)
        if self.lidar is None or not self.lidar.stamps:
            if (msg.stamp_ns - self._first_ns) * 1e-9 > FIRST_LIDAR_S:
                raise InputError(
                    f"{self.lidar_topic}: no lidar scan registered in the first "
                    f"{FIRST_LIDAR_S:g} s of the stream (from {self._first_ns * 1e-9:.3f} s to "
                    f"{t:.3f} s, message on {msg.topic}): check the lidar topic and its type"
                )

    def _deserialize(self, msg: RawMessage, role: str):
        """The message object of ``msg``; ``InputError`` for a type its role does not accept
        or data that is not a ROS 1 serialization of its type."""
        t = msg.stamp_ns * 1e-9
        accepted = self.profile.topics[role].types
        if msg.msgtype not in accepted:
            raise InputError(
                f"{msg.topic} at {t:.6f} s: message type {msg.msgtype} cannot be decoded for "
                f"role {role} (the profile accepts {accepted})"
            )
        try:
            return self.typestore.deserialize_ros1(msg.data, msg.msgtype)
        except Exception as e:  # rosbags raises several types for data that does not fit
            raise InputError(
                f"{msg.topic} at {t:.6f} s: cannot decode its {len(msg.data)} bytes as a ROS 1 "
                f"{msg.msgtype} ({type(e).__name__}: {e})"
            ) from e

    def _handle(self, role: str, decoded, t: float) -> None:
        """One decoded message of ``role`` arrived at ``t`` s."""
        if role == "tf_static":
            self.tf.update(transforms_of(decoded))
        elif role == "camera":
            self._add_image(stamp_of(decoded, t), image_frame(decoded, self.image_size))
        elif role == "lidar":
            self._add_scan(decoded)
        else:
            self._add_row(role, stream_row(role, decoded, stamp_of(decoded, t)))

    def _add_row(self, role: str, row: list[float]) -> None:
        """An IMU, command or wheel-odometry row (stamp s first); non-finite command and wheel
        rows are dropped, as the converter drops them."""
        if role == "imu":
            self.imu_rows.append(row)
            self.gyro_norms.append(float(np.linalg.norm(row[4:7])))
            # the IMU kept: what the gap prediction integrates over the longest re-acquired gap
            keep = self.profile.odometry.reacquire_max_gap_s + 2.0
            while self.imu_rows and self.imu_rows[0][0] < row[0] - keep:
                self.imu_rows.popleft()
        elif np.isfinite(row).all():
            (self.command if role == "command" else self.wheel).append(row)

    def _add_image(self, stamp: float, image: np.ndarray | None) -> None:
        """An image at ``stamp`` s: the latest of its frame's window so far (before the first
        scan: kept while it may still fall in frame 0's window). Undecodable: counted."""
        if image is None:
            self.counts["corrupt"] += 1
            return
        if self.lidar is None or not self.lidar.stamps:
            self.early_images.append((stamp, image))
            while self.early_images and self.early_images[0][0] < stamp - DT:
                self.early_images.popleft()
            return
        k = grid_index(stamp, self.lidar.grid0)
        if k >= self.emitted:
            self.images[k] = image

    # --- lidar --------------------------------------------------------------------------------

    def _sensors(self) -> dict[str, np.ndarray]:
        """``T_base_sensor`` per sensor: the profile's, else the static transforms so far
        (fixed from the first time they are needed: the first IMU window or scan)."""
        if self.extrinsics is None:
            self.extrinsics, _ = sensor_extrinsics(self.profile, self.tf)
        return self.extrinsics

    def _imu(self) -> Imu:
        """The IMU window so far, in base (non-finite samples kept)."""
        rows = np.asarray(self.imu_rows, dtype=np.float64).reshape(-1, 11)
        return Imu.in_base(rows, self._sensors()["imu"])

    def _lidar_pass(self, imu: Imu) -> LidarPass:
        """The converter's lidar pass, its heightmaps into memory (built at the first scan)."""
        if self.lidar is None:
            self.lidar = LidarPass(
                self.profile,
                self.refine,
                imu,
                self._sensors()["lidar"],
                self.memory,
                self.timer,
                Path(self.lidar_topic),
            )
        return self.lidar

    def _add_scan(self, decoded) -> None:
        """Decode, register (``LidarPass.step`` with the IMU, wheel odometry and commands so
        far), fuse (``ForwardFusion``), then the frames the scan closes."""
        if self.decoder is None:
            try:
                self.decoder = message_decoder(self._last.msgtype, self.profile.lidar)
            except LidarError as e:
                raise InputError(f"{self.lidar_topic}: {e} (online: one scan per message)") from e
        try:
            scan = self.decoder.decode(decoded)
        except LidarError:
            self.counts["corrupt"] += 1
            return
        if scan is None:
            self.counts["empty_scans"] += 1
            return
        imu = _held_to(self._imu().finite(), scan.stamp)
        lidar = self._lidar_pass(imu)
        wheel = np.asarray(self.wheel, dtype=np.float64).reshape(-1, 2)
        command = np.asarray(self.command, dtype=np.float64).reshape(-1, 3)
        lidar.imu = imu
        lidar.motion = MotionSources(
            imu.t, imu.gyro, imu.acc, wheel, command, self.profile.command_timeout
        )
        if not lidar.step(scan):
            return
        self.counts["scans"] += 1
        if len(lidar.stamps) == 1:
            self._place_early_images()
        self._fuse(imu, wheel, command)
        self._emit(len(lidar.heightmap_ok))

    def _place_early_images(self) -> None:
        for stamp, image in self.early_images:
            if grid_index(stamp, self.lidar.grid0) == 0:
                self.images[0] = image
        self.early_images.clear()

    def _fuse(self, imu: Imu, wheel: np.ndarray, command: np.ndarray) -> None:
        """The last registered scan through the failure detector (its interval) and the
        forward filter; a new run after a new pose segment or a lidar gap."""
        lidar, profile = self.lidar, self.profile
        stamp, T, segment = lidar.stamps[-1], lidar.poses[-1], lidar.segments[-1]
        prev = self.scans[-1] if self.scans else None
        if prev is None or segment != prev.segment or stamp - prev.stamp > profile.lidar_timeout:
            lever_arm = imu.p_base_imu if profile.labels.imu_lever_arm else None
            self.fusion.lever_arm = np.zeros(3) if lever_arm is None else lever_arm
            self.fusion.reset()
        failed = False
        if prev is not None:
            if stamp - self.limits_at >= LIMITS_EVERY_S:  # measured over the streams so far
                odometry = profile.odometry
                gyro = np.asarray(self.gyro_norms)[:, None] * np.array([[1.0, 0.0, 0.0]])
                self.limits = detector_limits(
                    odometry.max_speed, odometry.max_rate, command, wheel, gyro
                )
                self.limits_at = stamp
            reasons = scan_failures(
                np.array([prev.stamp, stamp]),
                np.stack([prev.registered, T]),
                imu.t,
                imu.gyro,
                wheel[:, 0],
                wheel[:, 1],
                profile.odometry,
                self.limits,
            )
            failed = any(bool(mask[1]) for mask in reasons.values())
        if profile.labels.fusion and len(imu.t) > 1:
            fused, rejected = self.fusion.update(stamp, T, imu.t, imu.gyro, imu.acc, failed)
        else:  # no IMU: the registered pose
            fused, rejected = np.array(T), False
        bias = self.fusion.bias.copy() if profile.labels.fusion else np.full(3, np.nan)
        self.scans.append(_ScanState(stamp, np.array(T), fused, segment, failed or rejected, bias))

    # --- frames -------------------------------------------------------------------------------

    def _emit(self, closed: int) -> None:
        """Build the frames up to ``closed`` (those whose heightmaps the lidar pass has)."""
        while self.emitted < closed:
            self._ready.append(self._frame(self.emitted))
            self.emitted += 1
        for k in [k for k in self.images if k < self.emitted]:
            del self.images[k]

    def _frame(self, k: int) -> dict[str, np.ndarray]:
        """Frame ``k``, at ``t = grid_start + k * DT``: the converter's features (``schema``)."""
        profile, t = self.profile, self.grid_start + k * DT
        grid = np.array([t - DT, t]) if k > 0 else np.array([t])
        stamps = np.array([s.stamp for s in self.scans])
        segments = np.array([s.segment for s in self.scans], dtype=np.int64)
        failed = np.array([s.failed for s in self.scans])
        imu = self._imu()
        P = grid_poses(
            stamps,
            np.stack([s.registered for s in self.scans]),
            np.stack([s.fused for s in self.scans]),
            np.stack([s.gyro_bias for s in self.scans]),
            grid,
            imu.finite(),
            profile,
        )
        linear, angular = velocity_labels(P, DT)
        timeout = profile.lidar_timeout
        pose_valid, pose_segment = pose_validity(stamps, segments, grid[-1:], timeout)
        velocity_ok = False
        if k > 0:
            velocity_ok = bool(velocity_available(stamps, failed, grid, timeout)[1])
            pose_valid[0, 0] &= not velocity_lost(stamps, {}, failed, grid, timeout)[1][1]
        imu_mean, imu_ok = window_mean(imu.t, imu.acc, grid[-1:], DT)
        command = np.asarray(self.command, dtype=np.float64).reshape(-1, 3)
        action = hold_command(command[:, 0], command[:, 1:3], grid[-1:], profile.command_timeout)
        queues = self.memory.queues
        heightmap = queues["observation.lidar.heightmap"].popleft()
        mask = queues["observation.lidar.heightmap_mask"].popleft()
        lidar_ok = self.lidar.heightmap_ok[k]
        image = self.images.get(k)
        flags = {
            "velocity_linear": velocity_ok,
            "velocity_angular": velocity_ok,
            "imu": bool(imu_ok[0] and np.isfinite(imu_mean).all()),
            "lidar": lidar_ok,
            "camera": image is not None,
        }
        size = self.image_size
        return {
            "action": action[0].astype(np.float32),
            "observation.velocity.linear": linear[-1].astype(np.float32),
            "observation.velocity.angular": angular[-1].astype(np.float32),
            "observation.imu.linear_acceleration": np.nan_to_num(imu_mean[0]).astype(np.float32),
            "observation.lidar.heightmap": np.asarray(heightmap, dtype=np.float32),
            "observation.lidar.heightmap_mask": np.asarray(mask, dtype=bool),
            "observation.images.front": (
                np.zeros((3, size, size), np.uint8) if image is None else image.astype(np.uint8)
            ),
            "observation.available": np.array([flags[m] for m in MODALITIES], dtype=bool),
            "pose.position": P[-1, :3, 3].astype(np.float32),
            "pose.orientation": matrix_to_quat(P[-1, :3, :3]).astype(np.float32),
            "pose.valid": pose_valid[0].astype(bool),
            "pose.segment": pose_segment[0].astype(np.int64),
        }

    # --- output -------------------------------------------------------------------------------

    def frames(self) -> list[dict[str, np.ndarray]]:
        """The frames completed since the last call, in grid order (frame ``k`` is the
        ``k``-th frame ever returned; at ``grid_start + k * DT`` s)."""
        out, self._ready = self._ready, []
        return out

    def finish(self) -> list[dict[str, np.ndarray]]:
        """At the end of the stream: the frames up to the last scan that no later scan closes
        (a grid time equal to the last scan's stamp, as the converter ends), then
        ``frames()``."""
        if self.lidar is not None and self.lidar.stamps:
            self._emit(self.lidar.close_frames())
        return self.frames()

    @property
    def grid_start(self) -> float:
        """s: the first registered scan's stamp, frame 0's time (``nan`` before it)."""
        return self.lidar.grid0 if self.lidar is not None and self.lidar.stamps else np.nan

    @property
    def pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The causal pose at the last registered scan: ``(position (3,) m, orientation (4,)
        w, x, y, z)`` of the base in the map frame of the odometry (levelled at the first
        scan), from the forward filter; ``None`` before the first scan."""
        if not self.scans:
            return None
        T = self.scans[-1].fused
        return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def _held_to(imu: Imu, stamp: float) -> Imu:
    """``imu`` with its last sample repeated at ``stamp`` (s) when that is later, by less than
    the 0.2 s hole ``gaps.gyro_rotation`` allows: the sample after a scan's stamp, which the
    converter's gyro prior interpolates to, has not arrived when the scan does."""
    if not len(imu.t) or imu.t[-1] >= stamp or stamp - imu.t[-1] > 0.2:
        return imu
    return replace(
        imu,
        t=np.append(imu.t, stamp),
        acc=np.vstack([imu.acc, imu.acc[-1:]]),
        gyro=np.vstack([imu.gyro, imu.gyro[-1:]]),
        orientation=np.vstack([imu.orientation, imu.orientation[-1:]]),
    )


# --- replaying a bag -----------------------------------------------------------------------------


def bag_messages(bag_paths: list[Path]) -> Iterator[RawMessage]:
    """Every message of a trajectory's ROS 1 bags in log-time order as ``RawMessage``, its
    data as recorded (a ROS 2 bag is an ``InputError``: its CDR data is not the front end's
    input)."""
    with BagSet([Path(p) for p in bag_paths]) as bag:
        reader = bag.reader
        if getattr(reader, "is2", False):
            raise InputError(f"{bag._names()}: a ROS 2 bag; the online replay reads ROS 1 bags")
        for conn, t, raw in reader.messages(connections=reader.connections):
            yield RawMessage(conn.topic, int(t), conn.msgtype, bytes(raw))


def replay(
    bag_paths: list[Path], profile: str | Path | Profile = "simulator", **options
) -> tuple[list[dict[str, np.ndarray]], OnlineFrontEnd]:
    """Every message of the bags through an ``OnlineFrontEnd`` (``options``: its keyword
    arguments) in log-time order: all its frames and the front end (timings, counts)."""
    front = OnlineFrontEnd(profile, **options)
    out = []
    for msg in bag_messages(bag_paths):
        front.push(msg)
        out += front.frames()
    return out + front.finish(), front


def causal_velocities(
    bag_paths: list[Path], profile: str | Path | Profile = "simulator"
) -> dict[str, np.ndarray]:
    """The causal velocities of a trajectory's bags, one row per dataset frame (the
    converter's grid): ``observation.velocity.linear`` (N, 3) m/s and
    ``observation.velocity.angular`` (N, 4) quaternion (``OnlineFrontEnd``'s forward filter
    instead of the smoother), and ``observation.available`` (N, 5), the front end's flags."""
    frames, _ = replay(bag_paths, profile)
    keys = ("observation.velocity.linear", "observation.velocity.angular", "observation.available")
    return {k: np.stack([f[k] for f in frames]) for k in keys}
