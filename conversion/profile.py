"""Conversion profiles: what a robot's bags hold and how to turn them into episodes.

A profile is a YAML file (the shipped ones live in ``conversion/profiles/``). A user with
another robot writes a profile, not code. Keys (all but ``topics.lidar`` optional; defaults
below in ``DEFAULTS``):

- ``topics``: role -> ``{topic: NAME or null, types: [msgtype, ...], required: bool,
  match_by_type: bool}``. Roles: ``lidar``, ``imu``, ``camera``, ``command``,
  ``wheel_odometry``, ``ground_truth``, ``terrain``, ``tf_static``. A role takes the topic of
  that name if the bag has it, else (with ``match_by_type``) the one topic of an accepted type
  not taken by another role.
- ``frames``: TF frame names ``base``, ``lidar``, ``imu``, ``camera`` (used with ``/tf_static``).
- ``extrinsics``: sensor -> pose of the sensor in ``base`` as ``[x, y, z, qw, qx, qy, qz]``
  (m, unit quaternion); a sensor left out is read from the bag's static transforms.
- ``lidar``: ``model`` (velodyne-decoder model name for packet bags), ``min_range``,
  ``max_range`` (m).
- ``odometry``: kiss-icp and failure-detection settings (see ``conversion.odometry``).
- ``refinement``: scan-to-local-map point-to-plane registration (see ``conversion.odometry``).
- ``heightmap``: ``cells``, ``size_m``, ``map_radius_m``, ``max_scans``, ``fine_m``,
  ``window_m`` (see ``conversion.heightmap``).
- ``camera``: ``image_size``; ``command_timeout`` (s); ``imu_timeout`` (s);
  ``gravity``: ``still_seconds``, ``gyro_still`` (rad/s).
- ``labels``: the label trajectory (``labels.label_trajectory``, ``conversion.fusion``).
- ``sites``: bag stem -> ``{site, trajectory}``; ``terrain_classes``: names in index order.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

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

DEFAULTS: dict[str, Any] = {
    "frames": {
        "base": "base_link",
        "lidar": "velodyne",
        "imu": "imu_link",
        "camera": "camera_link",
    },
    "extrinsics": {},
    "lidar": {"model": "HDL32E", "min_range": 1.0, "max_range": 60.0},
    "odometry": {
        "voxel_size": 1.0,  # kiss-icp only seeds the refinement: coarse and fast
        "max_range": 40.0,
        "min_range": 1.0,
        "deskew": True,
        "max_points_per_voxel": 20,
        "subsample": 3,  # kiss-icp gets every k-th point (it voxelizes anyway)
        "max_gap_s": 5.0,  # a larger forward jump of the lidar stamps is an error
        # failure detection
        "max_speed": 3.0,  # m/s: faster motion between scans is a jump
        "max_rate": 3.0,  # rad/s
        "max_gyro_disagreement": 0.35,  # rad/s between scan rotation and integrated gyro
        "max_wheel_disagreement": 1.5,  # m/s of scan speed above the wheel odometry
    },
    "refinement": {
        "enabled": True,
        "seed": "constant_velocity",  # or kiss_icp (kiss-icp first: about twice the time)
        "voxel_size": 0.3,  # m, scan voxel for the registration
        "map_voxel_size": 0.25,  # m, local map voxel
        "map_scans": 10,  # keyframes in the local map
        "keyframe_m": 0.5,  # m moved, or
        "keyframe_deg": 5.0,  # degrees turned since the last keyframe: a scan joins the map
        "rebuild_every": 1,  # keyframes between rebuilds of the map and its normals
        "max_iterations": 12,  # ICP iterations per scan
        "max_correspondence": 0.5,  # m, also the Tukey kernel width
        "max_range": 25.0,  # m, scan points used
        "imu_attitude_weight": 0.02,
    },
    "heightmap": {
        "cells": 64,
        "size_m": 2.0,  # m, side of the heightmap square
        "map_radius_m": 2.5,  # m, each scan cropped to this radius around the robot
        "max_scans": 60,  # scans in the rolling map
        "fine_m": 0.015,  # m, rolling-map grid (finer than a heightmap cell, 0.031 m)
        "window_m": 10.0,  # m, the rolling-map grid wraps around every window_m
    },
    "camera": {"image_size": 64},
    "command_timeout": 0.5,
    "imu_timeout": 0.05,
    "lidar_timeout": 0.25,
    # velocity labels: positions smoothed over this many scans (Savitzky-Golay, quadratic)
    # label trajectory: lidar-IMU smoother (conversion.fusion), or without IMU Savitzky-Golay
    "labels": {
        "fusion": True,
        "tau": 1.0,  # s, attitude: gyro over lidar time constant
        "sigma_lidar": 0.04,  # m per scan
        "sigma_acc": 0.1,  # m/s^2
        "sigma_bias": 0.02,  # m/s^2 / sqrt(s)
        "gate": 6.0,  # sigmas
        "smooth_scans": 7,
    },
    "gravity": {"still_seconds": 1.0, "gyro_still": 0.05},
    "sites": {},
    "terrain_classes": [],
}


class ProfileError(ValueError):
    """A profile file is malformed."""


@dataclass
class Profile:
    name: str
    topics: dict[str, dict]
    settings: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def __getitem__(self, key: str) -> Any:
        return self.settings[key]

    def to_dict(self) -> dict:
        return {"name": self.name, "topics": self.topics, **self.settings}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if (
            isinstance(v, dict)
            and isinstance(out.get(k), dict)
            and k not in ("sites", "extrinsics")
        ):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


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
        text, source = path.read_text(), str(path)
    else:
        res = resources.files("forestdata.conversion") / "profiles" / f"{name_or_path}.yaml"
        if not res.is_file():
            raise ProfileError(
                f"no shipped profile '{name_or_path}' (shipped: {', '.join(shipped_profiles())}); "
                "pass a YAML file path to use your own"
            )
        text, source = res.read_text(), f"shipped:{name_or_path}"
    try:
        raw = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise ProfileError(f"{source}: not valid YAML: {e}") from e
    if not isinstance(raw, dict) or "topics" not in raw:
        raise ProfileError(f"{source}: a profile needs a 'topics' mapping (roles: {ROLES})")
    topics = {}
    for role, spec in raw["topics"].items():
        if role not in ROLES:
            raise ProfileError(f"{source}: unknown topic role '{role}' (roles: {', '.join(ROLES)})")
        spec = dict(spec or {})
        if not spec.get("types"):
            raise ProfileError(f"{source}: topics.{role} needs a 'types' list")
        topics[role] = {
            "topic": spec.get("topic"),
            "types": list(spec["types"]),
            "required": bool(spec.get("required", role == "lidar")),
            "match_by_type": bool(
                spec.get("match_by_type", role not in ("ground_truth", "terrain"))
            ),
        }
    if "lidar" not in topics:
        raise ProfileError(f"{source}: topics.lidar is required")
    settings = _merge(DEFAULTS, {k: v for k, v in raw.items() if k not in ("name", "topics")})
    return Profile(
        name=str(raw.get("name", path.stem)), topics=topics, settings=settings, source=source
    )
