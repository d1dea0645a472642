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
"""

from __future__ import annotations

from dataclasses import dataclass, field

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


#: The heightmap geometry, in one place: 64 x 64 cells over 2 m (3.1 cm cells). The cell count
#: is a ``Schema`` setting (``heightmap_cells``, this by default); the side is fixed. The
#: converter's defaults (``conversion/profile.py``, ``conversion/heightmap.py``) are these.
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

    def lerobot(self) -> dict:
        """The entry of LeRobot's ``features`` dict."""
        return {"dtype": self.dtype, "shape": tuple(self.shape), "names": self.names}


@dataclass(frozen=True)
class Schema:
    """The features of one dataset (image size and truth features are settings)."""

    image_size: int = DEFAULT_IMAGE_SIZE
    heightmap_cells: int = HEIGHTMAP.cells
    with_truth: bool = False
    terrain_names: tuple[str, ...] = ()
    features: dict[str, Feature] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "features", {f.key: f for f in _features(self)})

    def lerobot_features(self) -> dict[str, dict]:
        return {k: f.lerobot() for k, f in self.features.items()}

    @property
    def keys(self) -> list[str]:
        return list(self.features)

    @property
    def heightmap(self) -> HeightmapGeometry:
        """The heightmap grid of this dataset (``heightmap_cells`` over ``HEIGHTMAP.size_m``)."""
        return HeightmapGeometry(cells=self.heightmap_cells, size_m=HEIGHTMAP.size_m)

    def modality_features(self, modality: str) -> list[Feature]:
        return [f for f in self.features.values() if f.modality == modality]

    def to_dict(self) -> dict:
        return {
            "image_size": self.image_size,
            "heightmap_cells": self.heightmap_cells,
            "with_truth": self.with_truth,
            "terrain_names": list(self.terrain_names),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Schema:
        return cls(
            image_size=int(d["image_size"]),
            heightmap_cells=int(d["heightmap_cells"]),
            with_truth=bool(d["with_truth"]),
            terrain_names=tuple(d.get("terrain_names", ())),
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
            "from lidar odometry",
            modality="velocity_linear",
        ),
        Feature(
            "observation.velocity.angular",
            "float32",
            (4,),
            wxyz,
            "unit quaternion",
            "relative rotation over (t-dt, t]: quaternion of R(t-dt)^T R(t)",
            modality="velocity_angular",
            quaternion=True,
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
        ),
        Feature(
            "observation.lidar.heightmap_mask",
            "bool",
            (n, n),
            ["row", "col"],
            "",
            "true where the heightmap cell holds at least one lidar point",
            modality="lidar",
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
    ]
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
