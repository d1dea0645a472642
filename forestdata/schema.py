"""The forestdata episode schema: the one definition of the dataset contract.

Everything that writes or reads episodes (the dataset writer, the loader, the dataset card,
the converter, the model zoo, the tests) reads the features from here. The prose version is
``shared/design/dataset.md``; ``tests/test_schema.py`` checks the two agree.

Conventions (written once, here):

- ``FPS`` = 10 frames per second, ``DT`` = 0.1 s, the model's time step.
- Frame ``t`` holds what was measured over ``(t - DT, t]`` and the command applied over
  ``[t, t + DT)``.
- SI units (m, s, rad, m/s, rad/s, m/s^2). Quaternions are ``(w, x, y, z)``, unit norm, ``w >= 0``.
- ``base``: the robot's base frame, x forward, y left, z up. ``map``: the episode's odometry
  frame, its z axis aligned with gravity.

LeRobot conventions (what a LeRobot user and a lerobot policy read):

- ``observation.state`` is the proprioceptive vector, the concatenation of ``STATE_KEYS``
  (a derived feature: the writer computes it from those keys, which stay in the dataset).
  A lerobot policy reads ``observation.state``, ``observation.images.front`` and ``action``.
- Features of more than one axis other than the camera (the heightmap and its mask) are stored
  flattened to one axis (``Feature.flat``; lerobot's dataset tools read the data files with
  pandas, which cannot filter datasets' ``Array2D``-``Array5D`` columns). Their LeRobot
  ``names`` hold the shape: ``{"axes": [...], "shape": [...]}`` (C order);
  ``LeRobotDataset`` items hold them flat, ``forestdata.loader`` gives them back shaped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FPS: int = 10
DT: float = 1.0 / FPS

#: Order of the entries of ``observation.available`` (one flag per modality).
MODALITIES: tuple[str, ...] = ("velocity_linear", "velocity_angular", "imu", "lidar", "camera")

#: Value written in place of a measurement that is not available (its flag is false).
#: Quaternion features use the identity rotation instead, so they stay unit-norm.
FILL_VALUE: float = 0.0

#: Heightmap channels, in order.
HEIGHTMAP_CHANNELS: tuple[str, ...] = ("mean_z", "std_z", "mean_intensity")


@dataclass(frozen=True)
class HeightmapGeometry:
    """The heightmap grid: ``cells x cells`` square cells over a square of side ``size_m``
    (metres) centred on the base origin, gravity-aligned, rotated with the heading (row 0 = the
    front edge, column 0 = the left edge)."""

    cells: int
    size_m: float

    @property
    def cell_m(self) -> float:
        """Side of one cell, metres."""
        return self.size_m / self.cells


#: The default heightmap geometry, in one place: 64 x 64 cells over 2 m (3.1 cm cells). A
#: dataset's own is a ``Schema`` setting (``heightmap_cells``, ``heightmap_size_m``: these by
#: default, the profile's when converted). The converter's defaults (``conversion/profile.py``,
#: ``conversion/heightmap.py``) are these.
HEIGHTMAP = HeightmapGeometry(cells=64, size_m=2.0)

DEFAULT_IMAGE_SIZE: int = 64

#: The LeRobot codebase version the datasets are written in.
CODEBASE_VERSION: str = "v3.0"
#: Name of the per-episode metadata file, under ``meta/``.
EPISODE_META_FILE: str = "forestdata_episodes.json"


@dataclass(frozen=True)
class Feature:
    """One per-frame feature of the dataset.

    ``modality`` names the availability flag (an entry of ``MODALITIES``) that says whether the
    feature holds a real measurement in a frame; ``None`` for features always present.
    """

    key: str
    dtype: str  # a numpy dtype name, or "image" (uint8 RGB, stored as PNG)
    shape: tuple[int, ...]
    names: list[str] | None
    unit: str
    description: str
    modality: str | None = None
    fill: float = FILL_VALUE
    quaternion: bool = False
    truth: bool = False
    #: Stored flattened to one axis in LeRobot (see the module notes); ``shape`` stays the
    #: array's shape everywhere else.
    flat: bool = False
    #: A derived feature: the concatenation of these features along the last axis, computed by
    #: the writer (not part of an input ``Episode``).
    components: tuple[str, ...] = ()
    #: A feature added to the format later: an input ``Episode`` may leave it out and a dataset
    #: written before it loads without it; both then hold this value in every frame.
    default: float | None = None
    #: A feature added to the format later whose values were, before it, those of the feature
    #: named here (``label.velocity.*``: before them ``observation.velocity.*`` held the
    #: smoothed labels): an input ``Episode`` without it and a dataset written before it hold
    #: that feature's values.
    stand_in: str | None = None

    @property
    def stored_shape(self) -> tuple[int, ...]:
        """The shape in LeRobot's ``features`` (and in ``LeRobotDataset`` items)."""
        return (math.prod(self.shape),) if self.flat else tuple(self.shape)

    def default_frames(self, n: int) -> np.ndarray:
        """``n`` frames holding ``default`` (a feature the input or an older dataset lacks)."""
        if self.default is None:
            raise ValueError(f"'{self.key}' has no default: every episode holds it")
        return np.full((n, *self.shape), self.default, dtype=self.dtype)

    def lerobot(self) -> dict:
        """The entry of LeRobot's ``features`` dict."""
        names = {"axes": self.names, "shape": list(self.shape)} if self.flat else self.names
        return {"dtype": self.dtype, "shape": self.stored_shape, "names": names}


@dataclass(frozen=True)
class Schema:
    """The features of one dataset (image size and truth features are settings)."""

    image_size: int = DEFAULT_IMAGE_SIZE
    heightmap_cells: int = HEIGHTMAP.cells
    heightmap_size_m: float = HEIGHTMAP.size_m  # m, side of the square
    with_truth: bool = False
    terrain_names: tuple[str, ...] = ()
    features: dict[str, Feature] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", {f.key: f for f in _features(self)})

    def lerobot_features(self) -> dict[str, dict]:
        return {k: f.lerobot() for k, f in self.features.items()}

    @property
    def keys(self) -> list[str]:
        """The keys of an input ``Episode``: every feature but the derived ones."""
        return [k for k, f in self.features.items() if not f.components]

    @property
    def derived(self) -> list[Feature]:
        """The features the writer computes from others (``Feature.components``)."""
        return [f for f in self.features.values() if f.components]

    def modalities_of(self, key: str) -> tuple[str, ...]:
        """The availability flags a frame of ``key`` needs to hold real data (all of them):
        the feature's modality, or its components' for a derived feature; ``()``: always."""
        f = self.features[key]
        if f.components:
            return tuple(m for k in f.components for m in self.modalities_of(k))
        return (f.modality,) if f.modality else ()

    @property
    def heightmap(self) -> HeightmapGeometry:
        """The heightmap grid of this dataset (``heightmap_cells`` over ``heightmap_size_m``)."""
        return HeightmapGeometry(cells=self.heightmap_cells, size_m=self.heightmap_size_m)

    def fill_stand_ins(self, arrays: dict) -> None:
        """Give ``arrays`` (feature key -> per-frame values) each feature it lacks whose
        ``stand_in`` it holds: that feature's values (an older dataset, an online frame)."""
        for f in self.features.values():
            if f.stand_in and f.key not in arrays and f.stand_in in arrays:
                arrays[f.key] = arrays[f.stand_in]

    def modality_features(self, modality: str) -> list[Feature]:
        return [f for f in self.features.values() if f.modality == modality]

    def to_dict(self) -> dict:
        return {
            "image_size": self.image_size,
            "heightmap_cells": self.heightmap_cells,
            "heightmap_size_m": self.heightmap_size_m,
            "with_truth": self.with_truth,
            "terrain_names": list(self.terrain_names),
        }

    @classmethod
    def from_lerobot_features(cls, features: dict) -> Schema:
        """The schema of a dataset from its LeRobot ``features`` (``meta/info.json``), for a
        dataset whose forestdata metadata is gone (e.g. written anew by lerobot's tools)."""
        image = features["observation.images.front"]["shape"]  # (3, H, W) as written
        mask = features["observation.lidar.heightmap_mask"]
        names = mask.get("names")
        cells = (names["shape"] if isinstance(names, dict) else mask["shape"])[0]
        terrain = features.get("truth.terrain") or {}
        return cls(
            image_size=int(image[-1]),
            heightmap_cells=int(cells),
            with_truth="truth.velocity.linear" in features,
            terrain_names=tuple(terrain.get("names") or ()),
        )

    @classmethod
    def from_dict(cls, d: dict) -> Schema:
        return cls(
            image_size=int(d["image_size"]),
            heightmap_cells=int(d["heightmap_cells"]),
            heightmap_size_m=float(d.get("heightmap_size_m", HEIGHTMAP.size_m)),  # older datasets
            with_truth=bool(d["with_truth"]),
            terrain_names=tuple(d.get("terrain_names", ())),
        )


#: The components of ``observation.state``, in order (3 + 4 + 3 = 10 values).
STATE_KEYS: tuple[str, ...] = (
    "observation.velocity.linear",
    "observation.velocity.angular",
    "observation.imu.linear_acceleration",
)


def _state_feature(parts: list[Feature]) -> Feature:
    """``observation.state`` from its components: each value named ``<key>.<component>``
    without the ``observation.`` prefix (``velocity.linear.x`` ... ``velocity.angular.w`` ...)."""
    return Feature(
        "observation.state",
        "float32",
        (sum(f.shape[0] for f in parts),),
        [f"{f.key.removeprefix('observation.')}.{c}" for f in parts for c in f.names],
        ", ".join(f.unit for f in parts),
        "proprioceptive state, LeRobot's conventional key: the concatenation of "
        + ", ".join(f"`{f.key}`" for f in parts)
        + " (same values and fill values; a frame holds real data where all three are "
        "available)",
        components=tuple(f.key for f in parts),
    )


def _features(s: Schema) -> list[Feature]:
    n, img = s.heightmap_cells, s.image_size
    xyz, wxyz = ["x", "y", "z"], ["w", "x", "y", "z"]
    feats = [
        Feature(
            "action",
            "float32",
            (2,),
            ["linear_x", "angular_z"],
            "m/s, rad/s",
            "operator command in effect over [t, t+dt): zero-order hold of the latest command, "
            "zero once older than the command timeout",
        ),
        Feature(
            "observation.velocity.linear",
            "float32",
            (3,),
            xyz,
            "m/s",
            "base-frame linear velocity over (t-dt, t]: R(t-dt)^T (p(t) - p(t-dt)) / dt, "
            "from lidar odometry, causal: the poses of the forward lidar-IMU filter over the "
            "scans up to the first one after t (what the robot has online; the online front "
            "end computes the same)",
            modality="velocity_linear",
        ),
        Feature(
            "observation.velocity.angular",
            "float32",
            (4,),
            wxyz,
            "unit quaternion",
            "relative rotation over (t-dt, t]: quaternion of R(t-dt)^T R(t), causal as "
            "observation.velocity.linear",
            modality="velocity_angular",
            quaternion=True,
        ),
        Feature(
            "label.velocity.linear",
            "float32",
            (3,),
            xyz,
            "m/s",
            "the velocity label: observation.velocity.linear's definition on the label poses "
            "pose.* (the lidar-IMU smoother over the whole recording: it reads the scans after "
            "t); a training and scoring target, never a model input",
            modality="velocity_linear",
            stand_in="observation.velocity.linear",
        ),
        Feature(
            "label.velocity.angular",
            "float32",
            (4,),
            wxyz,
            "unit quaternion",
            "the rotation label: observation.velocity.angular's definition on the label poses "
            "pose.*; a training and scoring target, never a model input",
            modality="velocity_angular",
            quaternion=True,
            stand_in="observation.velocity.angular",
        ),
        Feature(
            "observation.imu.linear_acceleration",
            "float32",
            (3,),
            xyz,
            "m/s^2",
            "mean accelerometer specific force over (t-dt, t], rotated into base",
            modality="imu",
        ),
        Feature(
            "observation.lidar.heightmap",
            "float32",
            (3, n, n),
            ["channel", "row", "col"],
            "m, m, intensity",
            f"channels {', '.join(HEIGHTMAP_CHANNELS)} of the registered lidar points per cell "
            f"of a {s.heightmap.size_m:g} m square centred on the robot, gravity-aligned, rotated "
            "with the heading (row 0 = front, col 0 = left); mean_z relative to the base "
            f"origin; empty cells hold {FILL_VALUE} and are false in the mask",
            modality="lidar",
            flat=True,
        ),
        Feature(
            "observation.lidar.heightmap_mask",
            "bool",
            (n, n),
            ["row", "col"],
            "",
            "true where the heightmap cell holds at least one lidar point",
            modality="lidar",
            flat=True,
        ),
        Feature(
            "observation.images.front",
            "image",
            (3, img, img),
            ["channels", "height", "width"],
            "uint8 RGB",
            "front camera frame latest in (t-dt, t], resized",
            modality="camera",
        ),
        Feature(
            "observation.available",
            "bool",
            (len(MODALITIES),),
            list(MODALITIES),
            "",
            "per-frame availability: true only where the modality holds a real measurement",
        ),
        Feature(
            "pose.position",
            "float32",
            (3,),
            xyz,
            "m",
            "base position in the map frame at t (lidar odometry)",
        ),
        Feature(
            "pose.orientation",
            "float32",
            (4,),
            wxyz,
            "unit quaternion",
            "base orientation in the map frame at t",
            quaternion=True,
        ),
        Feature(
            "pose.valid",
            "bool",
            (1,),
            ["valid"],
            "",
            "true where pose.* at t is measured by the lidar odometry: t lies between two "
            "registered scans of one pose segment no further apart than the lidar timeout; "
            "false inside a lidar gap (pose.* there is interpolated across the gap)",
            default=True,
        ),
        Feature(
            "pose.segment",
            "int64",
            (1,),
            ["segment"],
            "index",
            "pose segment: 0 at the first frame, +1 at each break of the pose's continuity "
            "(a lidar gap the odometry did not bridge, a failed re-registration that restarted "
            "the map, a registration jump); pose.* of two segments are in frames that do not "
            "line up",
            default=0,
        ),
    ]
    by_key = {f.key: f for f in feats}
    feats.insert(1, _state_feature([by_key[k] for k in STATE_KEYS]))
    if s.with_truth:
        feats += [
            Feature(
                "truth.velocity.linear",
                "float32",
                (3,),
                xyz,
                "m/s",
                "true base-frame linear velocity over (t-dt, t]",
                truth=True,
            ),
            Feature(
                "truth.velocity.angular",
                "float32",
                (4,),
                wxyz,
                "unit quaternion",
                "true relative rotation over (t-dt, t]",
                quaternion=True,
                truth=True,
            ),
            Feature(
                "truth.pose.position",
                "float32",
                (3,),
                xyz,
                "m",
                "true base position in the map frame at t",
                truth=True,
            ),
            Feature(
                "truth.pose.orientation",
                "float32",
                (4,),
                wxyz,
                "unit quaternion",
                "true base orientation in the map frame at t",
                quaternion=True,
                truth=True,
            ),
            Feature(
                "truth.terrain",
                "int64",
                (1,),
                list(s.terrain_names) or None,
                "class index",
                "terrain class under the robot at t (index into the feature's names)",
                truth=True,
            ),
        ]
    return feats


#: The model zoo's velocity targets: the window key, for a velocity modality, of its label
#: (``label.velocity.*``; the modality's own key is the causal input).
LABEL_KEYS: dict[str, tuple[str, str]] = {
    "linear_velocity": ("linear_velocity_label", "label.velocity.linear"),
    "angular_velocity": ("angular_velocity_label", "label.velocity.angular"),
}

#: The model zoo's names for the five modalities, their schema feature, and availability flag.
MODEL_MODALITIES: dict[str, tuple[str, str]] = {
    "linear_velocity": ("observation.velocity.linear", "velocity_linear"),
    "angular_velocity": ("observation.velocity.angular", "velocity_angular"),
    "accelerometer": ("observation.imu.linear_acceleration", "imu"),
    "lidar": ("observation.lidar.heightmap", "lidar"),
    "camera": ("observation.images.front", "camera"),
}


# --- episode metadata entries (``meta/EPISODE_META_FILE``, one per LeRobot episode) -----------


def part_label(entry: dict) -> str:
    """``k/n`` for a metadata entry that is part ``k`` (from 1) of ``n`` of its trajectory."""
    return f"{entry.get('part_index', 0) + 1}/{entry.get('part_count', 1)}"


def availability_fraction(episodes: list[dict]) -> dict[str, float]:
    """Fraction of frames holding each modality, pooled over episode metadata entries."""
    frames = sum(e["num_frames"] for e in episodes)
    return {
        m: sum(e["quality"]["modality_fraction"][m] * e["num_frames"] for e in episodes) / frames
        for m in MODALITIES
    }
