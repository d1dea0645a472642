"""A small generated dataset where the achieved velocity depends on a visible cue.

For the zoo's learning tests, benchmarks and demos: the robot drives over patches of two
terrains, ``grip`` (grey camera view, rough heightmap, traction 1.0) and ``ice`` (white view,
flat heightmap, low traction). The achieved velocity follows the command scaled by the
traction, with a first-order lag, so a model that reads the camera (or the heightmap, or the
recent velocities) predicts motion better than the ``control`` baseline.

Kinematics follow the dataset definitions: the velocity features of frame ``t`` are over
``(t-dt, t]`` in the base frame at ``t-dt``; ``p_t = p_{t-1} + R_{t-1} v_t dt``,
``R_t = R_{t-1} q_t``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forestdata.dataset import Episode, write_dataset
from forestdata.geometry import quat_from_yaw, quat_mul
from forestdata.schema import DT, MODALITIES, Schema

TRACTION = {"grip": 1.0, "ice": 0.35}
COLOUR = {"grip": (90, 90, 90), "ice": (235, 240, 250)}


def _segments(rng: np.random.Generator, n: int, low: int, high: int) -> np.ndarray:
    """Segment index per frame, segments of ``low..high`` frames."""
    ids, k, t = np.zeros(n, dtype=int), 0, 0
    while t < n:
        length = int(rng.integers(low, high))
        ids[t : t + length] = k
        t += length
        k += 1
    return ids


def make_traction_episode(
    schema: Schema, n: int, seed: int, trajectory: str, site: str = "toy-site"
) -> Episode:
    """One episode of ``n`` frames (see the module docstring). With ``schema.with_truth``
    it also holds the ground truth: the noiseless velocities, the poses and the terrain class
    (``schema.terrain_names`` must be ``("grip", "ice")``)."""
    rng = np.random.default_rng(seed)
    seg_cmd = _segments(rng, n, 15, 40)
    cmd_lin = rng.uniform(0.2, 1.5, seg_cmd.max() + 1)[seg_cmd]
    cmd_ang = rng.uniform(-0.8, 0.8, seg_cmd.max() + 1)[seg_cmd]
    action = np.stack([cmd_lin, cmd_ang], 1).astype(np.float32)
    seg_ter = _segments(rng, n, 25, 60)
    names = np.array(["grip", "ice"])[rng.integers(0, 2, seg_ter.max() + 1)][seg_ter]
    k = np.array([TRACTION[t] for t in names])

    v, w = np.zeros(n), np.zeros(n)
    for t in range(1, n):  # velocity over (t-dt, t] responds to a_{t-1} and terrain at t-1
        v[t] = v[t - 1] + 0.5 * (k[t - 1] * action[t - 1, 0] - v[t - 1])
        w[t] = w[t - 1] + 0.5 * (k[t - 1] * action[t - 1, 1] - w[t - 1])
    lin = np.stack([v + rng.normal(0, 0.01, n), np.zeros(n), np.zeros(n)], 1)
    rot = quat_from_yaw(w * DT)
    pos = np.zeros((n, 3))
    ori = np.zeros((n, 4))
    ori[0] = (1, 0, 0, 0)
    yaw = 0.0
    for t in range(1, n):
        pos[t] = pos[t - 1] + np.array([np.cos(yaw), np.sin(yaw), 0.0]) * v[t] * DT
        yaw += w[t] * DT
        ori[t] = quat_mul(ori[t - 1], rot[t])
        ori[t] /= np.linalg.norm(ori[t])
    acc = np.stack([np.gradient(v, DT) + rng.normal(0, 0.05, n), w * v, np.full(n, 9.81)], 1)

    img, c = schema.image_size, schema.heightmap_cells
    camera = np.zeros((n, 3, img, img), dtype=np.uint8)
    height = np.zeros((n, 3, c, c), dtype=np.float32)
    for t in range(n):
        colour = np.array(COLOUR[names[t]], dtype=float)
        noise = rng.normal(0, 8, (3, img, img))
        camera[t] = np.clip(colour[:, None, None] + noise, 0, 255).astype(np.uint8)
        camera[t, :, : img // 4] = np.array([120, 170, 230], dtype=np.uint8)[:, None, None]  # sky
        rough = 0.05 if names[t] == "grip" else 0.005
        height[t, 0] = rng.normal(0, rough, (c, c)) - 0.3
        height[t, 1] = rough
        height[t, 2] = 40.0 if names[t] == "grip" else 90.0
    frames = {
        "action": action,
        "observation.velocity.linear": lin.astype(np.float32),
        "observation.velocity.angular": rot.astype(np.float32),
        "observation.imu.linear_acceleration": acc.astype(np.float32),
        "observation.lidar.heightmap": height,
        "observation.lidar.heightmap_mask": np.ones((n, c, c), dtype=bool),
        "observation.images.front": camera,
        "observation.available": np.ones((n, len(MODALITIES)), dtype=bool),
        "pose.position": pos.astype(np.float32),
        "pose.orientation": ori.astype(np.float32),
    }
    if schema.with_truth:
        if tuple(schema.terrain_names) != tuple(TRACTION):
            raise ValueError(f"terrain_names must be {tuple(TRACTION)}, not {schema.terrain_names}")
        frames.update(
            {
                "truth.velocity.linear": np.stack([v, 0 * v, 0 * v], 1).astype(np.float32),
                "truth.velocity.angular": rot.astype(np.float32),
                "truth.pose.position": pos.astype(np.float32),
                "truth.pose.orientation": ori.astype(np.float32),
                "truth.terrain": (names == "ice").astype(np.int64)[:, None],
            }
        )
    meta = {
        "trajectory": trajectory,
        "site": site,
        "profile": "synthetic-traction",
        "quality": {"terrain_ice_fraction": float((names == "ice").mean())},
    }
    return Episode(frames=frames, meta=meta)


def write_traction_dataset(
    root: str | Path,
    episodes: int = 4,
    frames: int = 300,
    image_size: int = 32,
    heightmap_cells: int = 16,
    seed: int = 0,
    site: str = "toy-site",
    with_truth: bool = False,
) -> Path:
    """Write ``episodes`` traction episodes (trajectories ``toy-0``, ``toy-1``, ...) to ``root``;
    ``with_truth``: with the ``truth.*`` features (terrain classes ``grip``, ``ice``)."""
    schema = Schema(
        image_size=image_size,
        heightmap_cells=heightmap_cells,
        with_truth=with_truth,
        terrain_names=tuple(TRACTION) if with_truth else (),
    )
    eps = [
        make_traction_episode(schema, frames, seed + i, f"toy-{i}", site) for i in range(episodes)
    ]
    return write_dataset(root, eps, schema, repo_id="local/forestdata-toy")
