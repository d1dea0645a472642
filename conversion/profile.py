"""Conversion profiles: what a robot's bags hold and how to turn them into episodes.

A profile is a YAML file (the shipped ones live in ``conversion/profiles/``). A user with
another robot writes a profile, not code. The file holds only what differs from the defaults:
every key but ``topics.lidar`` is optional, and the dataclasses below are the schema, each
field with its default, unit and meaning. Sections and their keys (a YAML key is a field name):

- ``name``, ``robot``: free text (``name`` defaults to the file's stem).
- ``topics``: role -> ``TopicSpec`` (``topic``, ``types``, ``required``, ``match_by_type``).
  Roles: ``ROLES``.
- ``frames`` (``FramesConfig``): TF frame names, used with ``/tf_static``.
- ``extrinsics``: sensor (``lidar``, ``imu``, ``camera``) -> pose of the sensor in ``base`` as
  ``[x, y, z, qw, qx, qy, qz]`` (m, unit quaternion); a sensor left out is read from the bag's
  static transforms.
- ``lidar`` (``LidarConfig``), ``odometry`` (``OdometryConfig``), ``refinement``
  (``RefinementConfig``), ``heightmap`` (``HeightmapConfig``), ``camera`` (``CameraConfig``),
  ``labels`` (``LabelsConfig``), ``gravity`` (``GravityConfig``), ``clock``
  (``ClockConfig``): the stages' settings.
- ``command_timeout``, ``imu_timeout``, ``lidar_timeout`` (s): see ``Profile``.
- ``sites``: bag stem -> ``{site, trajectory}`` (``SiteEntry``); ``terrain_classes``: names in
  index order.

Loading checks the file against the schema (``forestdata.settings``, the loader of model configs
and sites too): each value is converted to its field's type (a
string ``"1e-3"``, as PyYAML reads that number, becomes a float; ``64.0`` an integer), and a
value that cannot be, an unknown key or an unknown role is a ``ProfileError`` naming the file
and the key path, with the closest known name (``robot.yaml: unknown key 'heightmap.cell'
(did you mean 'heightmap.cells'?)``). Then the values are checked: a field declared with
``bounded`` has its range next to its default (``voxel_size: float = bounded(1.0, gt=0)``;
a bound may name another key, ``max_range`` ``gt="lidar.min_range"``), and each extrinsic
quaternion must have norm 1 within 1e-3; a value outside is a ``ProfileError`` naming the file
and key path too (``robot.yaml: odometry.voxel_size: must be > 0, got -1.0``). The stages
read typed attributes (``profile.heightmap.cells``); ``episode.json`` records the sections as
plain dicts (``dataclasses.asdict``). What the defaults were chosen on: ``docs/presets.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from forestdata.schema import DEFAULT_IMAGE_SIZE, HEIGHTMAP
from forestdata.settings import (
    Invalid,
    SettingsError,
    bounded,
    check,
    hint,
    load_mapping,
    reported,
    to_dataclass,
)

ROLES: tuple[str, ...] = (
    "lidar",
    "imu",
    "camera",
    "command",
    "wheel_odometry",
    "ground_truth",
    "terrain",
    "tf_static",
)
#: Roles that take a topic by name only, unless the profile says ``match_by_type: true``.
BY_NAME_ONLY: tuple[str, ...] = ("ground_truth", "terrain")
#: Sensors with an extrinsic calibration (``extrinsics``) and a TF frame (``frames``).
SENSORS: tuple[str, ...] = ("lidar", "imu", "camera")


class ProfileError(SettingsError):
    """A profile file is malformed (a ``SettingsError``: a ``UserError`` and a ``ValueError``)."""


# --- the schema -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicSpec:
    """Which topic fills a role: the topic of that name if the bag has it, else (with
    ``match_by_type``) the one topic of an accepted type not taken by another role."""

    topic: str | None = None  # topic name; null: by type only
    types: list[str] = field(default_factory=list)  # accepted message types (required, non-empty)
    required: bool = False  # a bag without the role is an error (default: only for lidar)
    match_by_type: bool = True  # default: false for ground_truth and terrain


@dataclass(frozen=True)
class FramesConfig:
    """TF frame names, to find the extrinsics in ``/tf_static``."""

    base: str = "base_link"
    lidar: str = "velodyne"
    imu: str = "imu_link"
    camera: str = "camera_link"


@dataclass(frozen=True)
class LidarConfig:
    """Decoding the scans (``conversion.lidar``)."""

    model: str = "HDL32E"  # velodyne-decoder model name, for VelodyneScan packet bags
    min_range: float = bounded(1.0, ge=0)  # m, nearer points are dropped when decoding
    # m, farther points are dropped when decoding
    max_range: float = bounded(60.0, gt="lidar.min_range")
    # Ouster packet bags: the sensor's JSON metadata file ('': the bag's metadata topic)
    metadata: str = ""


@dataclass(frozen=True)
class OdometryConfig:
    """kiss-icp, the points registered, and failure detection (``conversion.odometry``).

    kiss-icp runs only with ``--no-refine`` (its poses are the odometry) or with
    ``refinement.seed: kiss_icp`` (it seeds each refinement); the default seed is constant
    velocity, without kiss-icp."""

    voxel_size: float = bounded(1.0, gt=0)  # m, kiss-icp's map voxel
    # m, farthest points kiss-icp gets (refinement: its own max_range)
    max_range: float = bounded(40.0, gt="odometry.min_range")
    # m, nearer points are not registered (kiss-icp and refinement)
    min_range: float = bounded(1.0, ge=0)
    deskew: bool = True  # deskew scans by their per-point times
    max_points_per_voxel: int = bounded(20, ge=1)  # kiss-icp
    # the registration gets every k-th point in range (it voxelizes anyway)
    subsample: int = bounded(3, ge=1)
    # s, a larger forward jump of the lidar stamps is an error, unless the IMU's messages go on
    # through it (a lidar dropout: ``conversion/gaps.py``)
    max_gap_s: float = bounded(5.0, ge="lidar_timeout")
    # re-acquisition after a lidar gap (over ``lidar_timeout``; ``conversion/gaps.py``): the
    # first scan after it registered against the local map from the motion predicted across it
    # (gyro, wheel odometry or command), accepted when its registration passes these checks;
    # else, or after a longer gap, the map restarts: a new pose segment
    reacquire_max_gap_s: float = bounded(10.0, ge=0)  # s
    reacquire_min_fitness: float = bounded(0.6, gt=0, le=1)  # fraction of points matched
    reacquire_max_rmse: float = bounded(0.25, gt=0)  # m, of the matched points
    # the registration may move the predicted pose by at most this much (m, degrees)
    reacquire_max_correction_m: float = bounded(1.0, gt=0)
    reacquire_max_correction_deg: float = bounded(10.0, gt=0)
    # where the predicted registration fails: a global one against the local map (Open3D
    # RANSAC on FPFH features; refinement only), held to the same fitness and RMSE checks
    relocalize: bool = True
    relocalize_attempts: int = bounded(3, ge=1)  # global registrations drawn; the best-fitting kept
    # each scan's rotation predicted by the gyro integrated over its interval (the translation
    # by constant velocity), instead of the last interval's rotation: the deskew and the
    # registration's initial guess. Without it a turn that starts or stops within a scan
    # starts the registration off by the turn rate's change times the scan interval, which in
    # a sparse scene can converge to a wrong heading that the local map then keeps
    gyro_prior: bool = True
    # failure detection (``odometry.scan_failures``): a scan interval beyond these has failed.
    # m/s: faster motion between scans is a jump; rad/s: so is faster rotation. null (the
    # default): from the bag, 1.5 x the fastest commanded or wheel-odometry speed (commanded
    # or gyro rate), at least 3 m/s (3 rad/s); without those streams 3 (``conversion/limits.py``)
    max_speed: float | None = bounded(None, gt=0)
    max_rate: float | None = bounded(None, gt=0)
    # rad/s between the scan's yaw rate (about base z) and the integrated gyro's
    max_gyro_disagreement: float = bounded(0.6, gt=0)
    max_wheel_disagreement: float = bounded(1.5, gt=0)  # m/s of scan speed above the wheel odometry


@dataclass(frozen=True)
class RefinementConfig:
    """Scan-to-local-map point-to-plane registration (``conversion.odometry``); off with
    ``--no-refine`` or ``enabled: false`` (the poses are then kiss-icp's)."""

    enabled: bool = True
    # how each scan is deskewed and predicted: constant_velocity (the last refined motion), or
    # kiss_icp (kiss-icp with the odometry settings registers it first: about twice the time)
    seed: Literal["constant_velocity", "kiss_icp"] = "constant_velocity"
    voxel_size: float = bounded(0.3, gt=0)  # m, scan voxel for the registration
    map_voxel_size: float = bounded(0.25, gt=0)  # m, local map voxel
    map_scans: int = bounded(10, ge=1)  # keyframes in the local map
    keyframe_m: float = bounded(0.5, ge=0)  # m moved, or
    # degrees turned since the last keyframe: a scan joins the map
    keyframe_deg: float = bounded(5.0, ge=0)
    rebuild_every: int = bounded(1, ge=1)  # keyframes between rebuilds of the map and its normals
    max_iterations: int = bounded(12, ge=1)  # ICP iterations per scan
    max_correspondence: float = bounded(0.5, gt=0)  # m, also the Tukey kernel width
    max_range: float = bounded(25.0, gt="odometry.min_range")  # m, scan points used
    # not read by the converter (recorded in episode.json)
    imu_attitude_weight: float = bounded(0.02, ge=0)


@dataclass(frozen=True)
class HeightmapConfig:
    """The heightmaps and the rolling map they are read from (``conversion.heightmap``)."""

    # cells x cells heightmap (the schema's heightmap geometry)
    cells: int = bounded(HEIGHTMAP.cells, ge=1)
    size_m: float = bounded(HEIGHTMAP.size_m, gt=0)  # m, side of the heightmap square
    # m, each scan cropped to this radius around the robot
    map_radius_m: float = bounded(2.5, ge="0.5 * heightmap.size_m")
    max_scans: int = bounded(60, ge=1)  # scans in the rolling map
    # m, rolling-map grid (finer than a heightmap cell, 0.031 m)
    fine_m: float = bounded(0.015, gt=0)
    # m, the rolling-map grid wraps around every window_m (more than the crop diameter)
    window_m: float = bounded(10.0, gt="2 * heightmap.map_radius_m")


@dataclass(frozen=True)
class CameraConfig:
    """The images on the grid (``conversion.camera``)."""

    # px, side of the square images (--image-size wins)
    image_size: int = bounded(DEFAULT_IMAGE_SIZE, ge=1)


@dataclass(frozen=True)
class LabelsConfig:
    """The label trajectory (``labels.label_trajectory``): the lidar-IMU smoother
    (``conversion.fusion``), or without IMU a Savitzky-Golay fit of the positions."""

    fusion: bool = True  # false: Savitzky-Golay even with an IMU
    tau: float = bounded(1.0, gt=0)  # s, attitude: gyro over lidar time constant
    sigma_lidar: float = bounded(0.04, gt=0)  # m per scan
    sigma_acc: float = bounded(0.1, gt=0)  # m/s^2
    sigma_bias: float = bounded(0.02, ge=0)  # m/s^2 / sqrt(s)
    gate: float = bounded(6.0, gt=0)  # sigmas: scans with a larger innovation are rejected
    smooth_scans: int = bounded(7, ge=0)  # Savitzky-Golay (quadratic) window, scans
    # Zero-velocity updates (``labels.stationary_scans``): where the wheel odometry and the gyro
    # say the robot stands still (and the scans do not see it slide on), the smoother is told
    # its velocity is 0. For scenes where the scan match wanders while the robot stands (a
    # feature-poor clearing). Needs wheel odometry (without it nothing is still).
    zero_velocity: bool = True
    # s: a run of failed scans (``odometry.scan_failures`` or the gate) is left out of the
    # smoother, and its labels are kept (the IMU carries the state across) when the scans used
    # either side are at most this far apart; longer runs lose their labels. 0: every failed
    # scan's interval loses its label.
    bridge_s: float = bounded(0.35, ge=0)
    still_wheel_speed: float = bounded(0.02, gt=0)  # m/s, |wheel forward speed| below it
    still_gyro: float = bounded(0.02, gt=0)  # rad/s, |mean gyro| (bias included) below it
    still_seconds: float = bounded(0.5, ge=0)  # s, shorter standstills get no update
    still_lidar_speed: float = bounded(0.02, gt=0)  # m/s, the scans' fitted speed below it
    sigma_still: float = bounded(0.005, gt=0)  # m/s, std of the zero-velocity measurement
    # The IMU's lever arm (``labels.label_trajectory``): smooth the positions of the IMU's
    # mounting point, whose acceleration the accelerometer measures, and move them back to the
    # base origin; off, the smoother takes that acceleration for the base origin's, wrong by
    # ``omega x r`` (m/s). The lever arm is the IMU's translation in /tf_static.
    imu_lever_arm: bool = True
    # The attitude at the grid times (``labels.gyro_grid_attitude``): the label attitude at the
    # last scan stamp carried on by the bias-corrected gyro to the grid time, instead of
    # interpolated between the scan stamps, which loses the rotation between them that the gyro
    # saw.
    gyro_grid_attitude: bool = True


@dataclass(frozen=True)
class GravityConfig:
    """Levelling the map frame at the first scan (``odometry.gravity_rotation``)."""

    still_seconds: float = bounded(1.0, gt=0)  # s of the robot standing still near the first scan
    gyro_still: float = bounded(0.05, gt=0)  # rad/s, below which the robot stands still


@dataclass(frozen=True)
class ClockConfig:
    """Header clocks (``conversion.clocks``): each stream's offset, header stamp - log time,
    against the reference stream's."""

    # the stream whose clock every stream is put on; log: the bag's log time (also when the
    # bag has no topic for the role)
    reference: Literal["imu", "wheel_odometry", "ground_truth", "log"] = "imu"
    # s: a stream whose offset differs from the reference's by more is shifted onto it (with
    # a warning); one whose offsets spread over more (a drifting clock) is an error
    max_offset_s: float = bounded(1.0, gt=0)


@dataclass(frozen=True)
class SiteEntry:
    """Where a bag was recorded (``sites``; a ``sites.yaml`` beside the bags comes first)."""

    site: str
    trajectory: str | None = None  # default: the bag stem


@dataclass(frozen=True)
class Profile:
    """A robot's profile: its topics and the settings of every conversion stage."""

    name: str
    topics: dict[str, TopicSpec]
    robot: str = ""
    source: str = field(default="", metadata={"yaml": False})  # the file, or shipped:NAME
    frames: FramesConfig = field(default_factory=FramesConfig)
    extrinsics: dict[str, list[float]] = field(default_factory=dict)  # sensor -> 7 numbers
    lidar: LidarConfig = field(default_factory=LidarConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    refinement: RefinementConfig = field(default_factory=RefinementConfig)
    heightmap: HeightmapConfig = field(default_factory=HeightmapConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    command_timeout: float = bounded(0.5, gt=0)  # s, an older command is stale: zero action
    imu_timeout: float = bounded(0.05, gt=0)  # s, not read by the converter
    # s, scans further apart: no heightmaps, no velocity labels
    lidar_timeout: float = bounded(0.25, gt=0)
    labels: LabelsConfig = field(default_factory=LabelsConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)
    clock: ClockConfig = field(default_factory=ClockConfig)
    sites: dict[str, SiteEntry] = field(default_factory=dict)
    terrain_classes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The profile as plain data (what ``convert --resume`` compares), without ``source``."""
        return {k: v for k, v in asdict(self).items() if k != "source"}


# --- loading ------------------------------------------------------------------------------------


def _topics(raw: Any) -> dict[str, TopicSpec]:
    """The ``topics`` mapping: role -> ``TopicSpec``, with the role's defaults."""
    if not isinstance(raw, dict):
        raise Invalid(None, f"a profile needs a 'topics' mapping (roles: {', '.join(ROLES)})")
    topics = {}
    for role, spec in raw.items():
        if role not in ROLES:
            raise Invalid("topics", f"unknown topic role '{role}' ({hint(role, ROLES)})")
        if not isinstance(spec, dict | None):
            raise Invalid(f"topics.{role}", f"expected a mapping, got {spec!r}")
        defaults = {"required": role == "lidar", "match_by_type": role not in BY_NAME_ONLY}
        spec = to_dataclass(TopicSpec, defaults | (spec or {}), f"topics.{role}")
        if not spec.types:
            raise Invalid(f"topics.{role}", "needs a 'types' list")
        topics[role] = spec
    if "lidar" not in topics:
        raise Invalid(None, "topics.lidar is required")
    return topics


#: How far an extrinsic quaternion's norm may be from 1.
QUATERNION_NORM_TOLERANCE = 1e-3


def _check_extrinsics(extrinsics: dict[str, list[float]]) -> None:
    """Known sensors, 7 finite numbers each, a unit quaternion (within 1e-3)."""
    for sensor, pose in extrinsics.items():
        path = f"extrinsics.{sensor}"
        if sensor not in SENSORS:
            raise Invalid("extrinsics", f"unknown sensor '{sensor}' ({hint(sensor, SENSORS)})")
        if len(pose) != 7:
            raise Invalid(path, f"expected [x, y, z, qw, qx, qy, qz], got {pose!r}")
        if not all(math.isfinite(v) for v in pose):
            raise Invalid(path, f"expected finite numbers, got {pose!r}")
        norm = math.sqrt(sum(v * v for v in pose[3:]))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise Invalid(
                path,
                f"the {sensor} rotation [qw, qx, qy, qz] = {pose[3:]} has norm {norm:.6g}; "
                f"expected a unit quaternion (norm 1 within {QUATERNION_NORM_TOLERANCE:g})",
            )


def profile_from_dict(raw: Any, label: str, name: str, source: str = "") -> Profile:
    """A ``Profile`` from a profile file's content; ``label`` names the file in errors,
    ``name`` is the profile's name unless the file gives one."""
    raw = raw if isinstance(raw, dict) else {}
    body = {"name": name} | {k: v for k, v in raw.items() if k != "topics"}
    with reported(label, ProfileError):
        given = {"topics": _topics(raw.get("topics")), "source": source}
        profile = to_dataclass(Profile, body, given=given)
        _check_extrinsics(profile.extrinsics)
        check(profile)
    return profile


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped with forestdata."""
    folder = resources.files("forestdata.conversion") / "profiles"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_profile(name_or_path: str | Path) -> Profile:
    """A shipped profile by name (``montmorency``, ``simulator``) or a YAML file by path."""
    path = Path(name_or_path)
    # a file, or a name with a YAML suffix; any other name is a shipped profile's (a folder of
    # that name in the working directory, such as the repository's ``simulator/``, is no file)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        if not path.is_file():
            raise ProfileError(f"profile file {path} does not exist")
        text, source, label = path.read_text(), str(path), str(path)
    else:
        res = resources.files("forestdata.conversion") / "profiles" / f"{name_or_path}.yaml"
        if not res.is_file():
            raise ProfileError(
                f"no shipped profile '{name_or_path}' (shipped: {', '.join(shipped_profiles())}); "
                "pass a YAML file path to use your own"
            )
        text, source, label = res.read_text(), f"shipped:{name_or_path}", f"{name_or_path}.yaml"
    raw = load_mapping(text, label, ProfileError)
    return profile_from_dict(raw, label, path.stem, source)
