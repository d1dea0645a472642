"""Terrain classes and obstacle materials of the simulated forest.

Each terrain class has its own traction (friction coefficient, slip stiffness, rolling
resistance, lateral skid resistance), its own camera look (base colour, texture contrast,
glossiness) and its own lidar reflectivity. The order of ``TERRAIN_CLASSES`` is the index order
written to ``TERRAIN_CLASSES.txt`` and used by the ``/ground_truth/terrain`` topic.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forestdata.errors import InputError


@dataclass(frozen=True)
class TerrainClass:
    """Physical and visual properties of one terrain class.

    - ``friction``: peak wheel-ground friction coefficient (longitudinal), unitless.
    - ``slip_velocity``: slip speed (m/s) at which the traction force reaches ~76 % of its peak
      (``F = friction * N * tanh(slip / slip_velocity)``); soft ground has a large value.
    - ``rolling_resistance``: rolling resistance coefficient (force / normal load).
    - ``lateral_ratio``: lateral (skid) friction relative to ``friction``; with the Husky's wheel
      geometry a skid-steer turns freely below ~1.08 and locks up above it.
    - ``color``: RGB in [0, 1] (as displayed); ``texture``: relative contrast of the ground texture;
      ``gloss``: specular highlight strength (wet or icy surfaces).
    - ``reflectivity``: lidar intensity (0-255) at normal incidence.
    """

    name: str
    friction: float
    slip_velocity: float
    rolling_resistance: float
    lateral_ratio: float
    color: tuple[float, float, float]
    texture: float
    gloss: float
    reflectivity: float


TERRAIN_CLASSES: tuple[TerrainClass, ...] = (
    TerrainClass("packed_soil", 0.80, 0.08, 0.035, 1.02, (0.42, 0.33, 0.22), 0.25, 0.0, 45.0),
    TerrainClass("rock", 0.90, 0.06, 0.030, 1.03, (0.52, 0.52, 0.50), 0.35, 0.1, 75.0),
    TerrainClass("moss", 0.50, 0.16, 0.085, 1.07, (0.22, 0.42, 0.12), 0.30, 0.0, 22.0),
    TerrainClass("mud", 0.40, 0.20, 0.120, 1.075, (0.24, 0.17, 0.10), 0.15, 0.5, 10.0),
    TerrainClass("ice", 0.12, 0.15, 0.012, 0.97, (0.84, 0.89, 0.95), 0.10, 0.8, 110.0),
    # deep snow: the wheels sink, so rolling resistance is high against little traction, and
    # steady driving needs a large slip (about a third of the speed, BENCHMARKS.md "The paper's
    # two studies"); bright and matte to the camera, strongly reflective to the lidar
    TerrainClass("snow", 0.30, 0.30, 0.200, 1.10, (0.95, 0.95, 0.97), 0.05, 0.0, 150.0),
)
TERRAIN_NAMES: tuple[str, ...] = tuple(c.name for c in TERRAIN_CLASSES)
TERRAIN_INDEX: dict[str, int] = {name: i for i, name in enumerate(TERRAIN_NAMES)}

#: Obstacle materials on top of the terrain (values of the world's obstacle map).
NO_OBSTACLE, ROCK, BRANCH = 0, 1, 2
#: Friction multiplier of a wheel standing on a rock or on a (rolling, bark-covered) branch.
OBSTACLE_FRICTION = np.array([1.0, 0.8, 0.45])
OBSTACLE_COLOR = np.array([[0, 0, 0], [0.45, 0.44, 0.42], [0.30, 0.22, 0.15]], dtype=np.float32)
OBSTACLE_REFLECTIVITY = np.array([0.0, 80.0, 30.0], dtype=np.float32)
TRUNK_COLOR = np.array([0.20, 0.15, 0.11], dtype=np.float32)
TRUNK_REFLECTIVITY = 35.0

# Per-class lookup arrays (index = terrain class index), used by the vectorised sensors.
FRICTION = np.array([c.friction for c in TERRAIN_CLASSES])
SLIP_VELOCITY = np.array([c.slip_velocity for c in TERRAIN_CLASSES])
ROLLING_RESISTANCE = np.array([c.rolling_resistance for c in TERRAIN_CLASSES])
LATERAL_RATIO = np.array([c.lateral_ratio for c in TERRAIN_CLASSES])
COLOR = np.array([c.color for c in TERRAIN_CLASSES], dtype=np.float32)
TEXTURE = np.array([c.texture for c in TERRAIN_CLASSES], dtype=np.float32)
GLOSS = np.array([c.gloss for c in TERRAIN_CLASSES], dtype=np.float32)
REFLECTIVITY = np.array([c.reflectivity for c in TERRAIN_CLASSES], dtype=np.float32)

CLASSES_FILE = Path(__file__).with_name("TERRAIN_CLASSES.txt")


def terrain_index(name: str) -> int:
    """Index of a terrain class by name; raises ``InputError`` (a ``ValueError``) naming
    the known classes."""
    if name not in TERRAIN_INDEX:
        raise InputError(f"unknown terrain class {name!r}; known: {', '.join(TERRAIN_NAMES)}")
    return TERRAIN_INDEX[name]
