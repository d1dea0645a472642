"""Small generated episodes with every schema feature, for the dataset tests."""

from __future__ import annotations

import numpy as np

from forestdata.dataset import Episode
from forestdata.schema import MODALITIES, Schema


def _unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.astype(np.float32)


def make_episode(
    schema: Schema,
    n: int,
    seed: int,
    trajectory: str,
    site: str = "test-site",
    available: np.ndarray | None = None,
) -> Episode:
    """An episode of ``n`` frames of random values in every feature of ``schema``.

    ``available``: the ``(n, 5)`` availability flags (default: all true). The values of
    unavailable fields are random too: the writer must replace them by fill values.
    """
    rng = np.random.default_rng(seed)
    c, img = schema.heightmap_cells, schema.image_size
    if available is None:
        available = np.ones((n, len(MODALITIES)), dtype=bool)
    mask = rng.random((n, c, c)) > 0.3
    frames = {
        "action": rng.normal(size=(n, 2)).astype(np.float32),
        "observation.velocity.linear": rng.normal(size=(n, 3)).astype(np.float32),
        "observation.velocity.angular": _unit_quaternions(rng, n),
        "observation.imu.linear_acceleration": rng.normal(size=(n, 3)).astype(np.float32),
        "observation.lidar.heightmap": (rng.normal(size=(n, 3, c, c)) * mask[:, None]).astype(
            np.float32
        ),
        "observation.lidar.heightmap_mask": mask,
        "observation.images.front": rng.integers(0, 256, size=(n, 3, img, img), dtype=np.uint8),
        "observation.available": available.astype(bool),
        "pose.position": np.cumsum(rng.normal(size=(n, 3)), axis=0).astype(np.float32),
        "pose.orientation": _unit_quaternions(rng, n),
    }
    if schema.with_truth:
        frames.update(
            {
                "truth.velocity.linear": rng.normal(size=(n, 3)).astype(np.float32),
                "truth.velocity.angular": _unit_quaternions(rng, n),
                "truth.pose.position": rng.normal(size=(n, 3)).astype(np.float32),
                "truth.pose.orientation": _unit_quaternions(rng, n),
                "truth.terrain": rng.integers(
                    0, max(1, len(schema.terrain_names)), size=(n, 1)
                ).astype(np.int64),
            }
        )
    meta = {
        "trajectory": trajectory,
        "site": site,
        "sources": [{"file": f"{trajectory}.bag", "sha256": "0" * 64}],
        "start_time": 1.7e9 + seed,
        "profile": "synthetic",
        "quality": {"odometry_failures": 0},
    }
    return Episode(frames=frames, meta=meta)
