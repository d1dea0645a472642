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
  ``labels`` (``LabelsConfig``), ``gravity`` (``GravityConfig``): the stages' settings.
- ``command_timeout``, ``imu_timeout``, ``lidar_timeout`` (s): see ``Profile``.
- ``sites``: bag stem -> ``{site, trajectory}`` (``SiteEntry``); ``terrain_classes``: names in
  index order.

Loading checks the file against the schema: each value is converted to its field's type (a
string ``"1e-3"``, as PyYAML reads that number, becomes a float; ``64.0`` an integer), and a
value that cannot be, an unknown key or an unknown role is a ``ProfileError`` naming the file
and the key path, with the closest known name (``robot.yaml: unknown key 'heightmap.cell'
(did you mean 'heightmap.cells'?)``). The stages read typed attributes
(``profile.heightmap.cells``); ``episode.json`` records the sections as plain dicts
(``dataclasses.asdict``).
"""

from __future__ import annotations

import difflib
import math
import types
import typing
from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml

from forestdata.schema import DEFAULT_IMAGE_SIZE, HEIGHTMAP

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


class ProfileError(ValueError):
    """A profile file is malformed."""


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
    min_range: float = 1.0  # m, nearer points are dropped when decoding
    max_range: float = 60.0  # m, farther points are dropped when decoding


@dataclass(frozen=True)
class OdometryConfig:
    """kiss-icp, the points registered, and failure detection (``conversion.odometry``).

    kiss-icp runs only with ``--no-refine`` (its poses are the odometry) or with
    ``refinement.seed: kiss_icp`` (it seeds each refinement); the default seed is constant
    velocity, without kiss-icp."""

    voxel_size: float = 1.0  # m, kiss-icp's map voxel
    max_range: float = 40.0  # m, farthest points kiss-icp gets (refinement: its own max_range)
    min_range: float = 1.0  # m, nearer points are not registered (kiss-icp and refinement)
    deskew: bool = True  # deskew scans by their per-point times
    max_points_per_voxel: int = 20  # kiss-icp
    subsample: int = 3  # the registration gets every k-th point in range (it voxelizes anyway)
    max_gap_s: float = 5.0  # s, a larger forward jump of the lidar stamps is an error
    # failure detection (``odometry.scan_failures``): a scan interval beyond these has failed
    max_speed: float = 3.0  # m/s: faster motion between scans is a jump
    max_rate: float = 3.0  # rad/s: so is faster rotation
    max_gyro_disagreement: float = 0.35  # rad/s between scan rotation and integrated gyro
    max_wheel_disagreement: float = 1.5  # m/s of scan speed above the wheel odometry


@dataclass(frozen=True)
class RefinementConfig:
    """Scan-to-local-map point-to-plane registration (``conversion.odometry``); off with
    ``--no-refine`` or ``enabled: false`` (the poses are then kiss-icp's)."""

    enabled: bool = True
    # how each scan is deskewed and predicted: constant_velocity (the last refined motion), or
    # kiss_icp (kiss-icp with the odometry settings registers it first: about twice the time)
    seed: Literal["constant_velocity", "kiss_icp"] = "constant_velocity"
    voxel_size: float = 0.3  # m, scan voxel for the registration
    map_voxel_size: float = 0.25  # m, local map voxel
    map_scans: int = 10  # keyframes in the local map
    keyframe_m: float = 0.5  # m moved, or
    keyframe_deg: float = 5.0  # degrees turned since the last keyframe: a scan joins the map
    rebuild_every: int = 1  # keyframes between rebuilds of the map and its normals
    max_iterations: int = 12  # ICP iterations per scan
    max_correspondence: float = 0.5  # m, also the Tukey kernel width
    max_range: float = 25.0  # m, scan points used
    imu_attitude_weight: float = 0.02  # not read by the converter (recorded in episode.json)


@dataclass(frozen=True)
class HeightmapConfig:
    """The heightmaps and the rolling map they are read from (``conversion.heightmap``)."""

    cells: int = HEIGHTMAP.cells  # cells x cells heightmap (the schema's heightmap geometry)
    size_m: float = HEIGHTMAP.size_m  # m, side of the heightmap square
    map_radius_m: float = 2.5  # m, each scan cropped to this radius around the robot
    max_scans: int = 60  # scans in the rolling map
    fine_m: float = 0.015  # m, rolling-map grid (finer than a heightmap cell, 0.031 m)
    window_m: float = 10.0  # m, the rolling-map grid wraps around every window_m


@dataclass(frozen=True)
class CameraConfig:
    """The images on the grid (``conversion.camera``)."""

    image_size: int = DEFAULT_IMAGE_SIZE  # px, side of the square images (--image-size wins)


@dataclass(frozen=True)
class LabelsConfig:
    """The label trajectory (``labels.label_trajectory``): the lidar-IMU smoother
    (``conversion.fusion``), or without IMU a Savitzky-Golay fit of the positions."""

    fusion: bool = True  # false: Savitzky-Golay even with an IMU
    tau: float = 1.0  # s, attitude: gyro over lidar time constant
    sigma_lidar: float = 0.04  # m per scan
    sigma_acc: float = 0.1  # m/s^2
    sigma_bias: float = 0.02  # m/s^2 / sqrt(s)
    gate: float = 6.0  # sigmas: scans with a larger innovation are rejected
    smooth_scans: int = 7  # Savitzky-Golay (quadratic) window, scans


@dataclass(frozen=True)
class GravityConfig:
    """Levelling the map frame at the first scan (``odometry.gravity_rotation``)."""

    still_seconds: float = 1.0  # s of the robot standing still near the first scan
    gyro_still: float = 0.05  # rad/s, below which the robot stands still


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
    command_timeout: float = 0.5  # s, an older command is stale: zero action
    imu_timeout: float = 0.05  # s, not read by the converter
    lidar_timeout: float = 0.25  # s, scans further apart: no heightmaps, no velocity labels
    labels: LabelsConfig = field(default_factory=LabelsConfig)
    gravity: GravityConfig = field(default_factory=GravityConfig)
    sites: dict[str, SiteEntry] = field(default_factory=dict)
    terrain_classes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        """The profile as plain data (what ``convert --resume`` compares), without ``source``."""
        return {k: v for k, v in asdict(self).items() if k != "source"}


# --- loading ------------------------------------------------------------------------------------


class _Invalid(Exception):
    """A value that does not fit the schema; ``path`` is its key path (``None``: in ``msg``)."""

    def __init__(self, path: str | None, msg: str) -> None:
        super().__init__(msg)
        self.path, self.msg = path, msg


_BOOLS = {"true": True, "false": False, "yes": True, "no": False, "on": True, "off": False}


def _key(path: str, key: Any) -> str:
    return f"{path}.{key}" if path else str(key)


def _hint(name: Any, known, prefix: str = "") -> str:
    """``did you mean 'X'?`` with the closest known name (difflib), else the known names."""
    close = difflib.get_close_matches(str(name), list(known), n=1)
    return f"did you mean '{_key(prefix, close[0])}'?" if close else f"known: {', '.join(known)}"


def _scalar(tp: type, value: Any, path: str) -> Any:
    """``value`` as a bool, int, float or str; ``_Invalid`` when it is not one."""
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _BOOLS:
            return _BOOLS[value.strip().lower()]
        raise _Invalid(path, f"expected true or false, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):
            return str(value)
        raise _Invalid(path, f"expected a string, got {value!r}")
    number = None if isinstance(value, bool) else value
    if isinstance(number, str):
        try:
            number = float(number)
        except ValueError:
            number = None
    if tp is int:
        if isinstance(number, int):
            return number
        if isinstance(number, float) and number.is_integer():
            return int(number)
        raise _Invalid(path, f"expected an integer, got {value!r}")
    if isinstance(number, int | float) and not math.isnan(number):
        return float(number)
    raise _Invalid(path, f"expected a number, got {value!r}")


def _convert(tp: Any, value: Any, path: str) -> Any:
    """``value`` (as YAML read it) converted to the type ``tp`` of the field at ``path``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if is_dataclass(tp):
        return _build(tp, value, path)
    if origin in (typing.Union, types.UnionType):  # X | None
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, path)
    if origin is Literal:
        if value in args:
            return value
        raise _Invalid(path, f"expected one of {', '.join(args)}, got {value!r}")
    if origin is list:
        if not isinstance(value, list | tuple):
            raise _Invalid(path, f"expected a list, got {value!r}")
        return [_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise _Invalid(path, f"expected a mapping, got {value!r}")
        return {str(k): _convert(args[1], v, _key(path, k)) for k, v in value.items()}
    return _scalar(tp, value, path)


def _build(cls: type, raw: Any, path: str = "", **given: Any) -> Any:
    """A ``cls`` dataclass from the mapping ``raw``: each key converted to its field's type,
    unknown keys rejected, missing ones at their defaults; ``given`` fields are set as is (not
    YAML keys). A null section is an empty one."""
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise _Invalid(path or None, f"expected a mapping, got {raw!r}")
    hints = typing.get_type_hints(cls)
    keys = [f.name for f in fields(cls) if f.metadata.get("yaml", True) and f.name not in given]
    values = dict(given)
    for key, value in raw.items():
        if key not in keys:
            raise _Invalid(None, f"unknown key '{_key(path, key)}' ({_hint(key, keys, path)})")
        values[key] = _convert(hints[key], value, _key(path, key))
    for f in fields(cls):
        if f.name not in values and f.default is MISSING and f.default_factory is MISSING:
            raise _Invalid(_key(path, f.name), "missing (required)")
    return cls(**values)


def _topics(raw: Any) -> dict[str, TopicSpec]:
    """The ``topics`` mapping: role -> ``TopicSpec``, with the role's defaults."""
    if not isinstance(raw, dict):
        raise _Invalid(None, f"a profile needs a 'topics' mapping (roles: {', '.join(ROLES)})")
    topics = {}
    for role, spec in raw.items():
        if role not in ROLES:
            raise _Invalid("topics", f"unknown topic role '{role}' ({_hint(role, ROLES)})")
        if not isinstance(spec, dict | None):
            raise _Invalid(f"topics.{role}", f"expected a mapping, got {spec!r}")
        defaults = {"required": role == "lidar", "match_by_type": role not in BY_NAME_ONLY}
        spec = _build(TopicSpec, defaults | (spec or {}), f"topics.{role}")
        if not spec.types:
            raise _Invalid(f"topics.{role}", "needs a 'types' list")
        topics[role] = spec
    if "lidar" not in topics:
        raise _Invalid(None, "topics.lidar is required")
    return topics


def _check_extrinsics(extrinsics: dict[str, list[float]]) -> None:
    for sensor, pose in extrinsics.items():
        if sensor not in SENSORS:
            raise _Invalid("extrinsics", f"unknown sensor '{sensor}' ({_hint(sensor, SENSORS)})")
        if len(pose) != 7:
            raise _Invalid(
                f"extrinsics.{sensor}", f"expected [x, y, z, qw, qx, qy, qz], got {pose!r}"
            )


def profile_from_dict(raw: Any, label: str, name: str, source: str = "") -> Profile:
    """A ``Profile`` from a profile file's content; ``label`` names the file in errors,
    ``name`` is the profile's name unless the file gives one."""
    raw = raw if isinstance(raw, dict) else {}
    body = {"name": name} | {k: v for k, v in raw.items() if k != "topics"}
    try:
        profile = _build(Profile, body, topics=_topics(raw.get("topics")), source=source)
        _check_extrinsics(profile.extrinsics)
    except _Invalid as e:
        where = f"{e.path}: " if e.path else ""
        raise ProfileError(f"{label}: {where}{e.msg}") from None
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
    try:
        raw = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise ProfileError(f"{label}: not valid YAML: {e}") from e
    return profile_from_dict(raw, label, path.stem, source)
