"""Ground truth on the grid (simulator bags) and the labels' error against it.

``truth_frames``: the ``truth.*`` features (true velocity, pose and terrain class per frame);
``label_errors``: the label-quality figures of ``quality.truth`` in ``episode.json``.
"""

from __future__ import annotations

import numpy as np

from forestdata.geometry import (
    interpolate_poses,
    make_transform,
    matrix_to_quat,
    rot_z,
    transform_from_quat,
    velocity_labels,
    yaw_of,
    yaw_rate,
)
from forestdata.schema import DT, MODALITIES


def truth_frames(
    ground_truth: np.ndarray, terrain, grid: np.ndarray, classes: list[str]
) -> dict[str, np.ndarray]:
    """``truth.*`` at the grid times ``grid`` (s).

    ``ground_truth`` (K, 8): stamp, world position (m), orientation (w, x, y, z) of base;
    ``terrain``: ``(stamps, class names)``, the class from each stamp on; ``classes``: the
    names in index order (an unknown name or a frame before the first stamp: -1). The pose is
    in a map frame that shares the episode's origin (base at the first grid time) and heading
    and keeps the world's gravity-aligned z."""
    T_world_base = transform_from_quat(ground_truth[:, 4:8], ground_truth[:, 1:4])
    P = interpolate_poses(ground_truth[:, 0], T_world_base, grid)
    yaw0 = float(yaw_of(P[0, :3, :3]))
    T_map_world = make_transform(rot_z(-yaw0), -(rot_z(-yaw0) @ P[0, :3, 3]))
    P = T_map_world @ P
    lin, ang = velocity_labels(P, DT)
    return {
        "truth.velocity.linear": lin.astype(np.float32),
        "truth.velocity.angular": ang.astype(np.float32),
        "truth.pose.position": P[:, :3, 3].astype(np.float32),
        "truth.pose.orientation": matrix_to_quat(P[:, :3, :3]).astype(np.float32),
        "truth.terrain": _terrain_index(terrain, grid, classes)[:, None],
    }


def _terrain_index(terrain, grid: np.ndarray, classes: list[str]) -> np.ndarray:
    """Index of the terrain class in force at each grid time, -1 where none (N,) int64."""
    t_terrain, names = terrain
    idx = np.full(len(grid), -1, dtype=np.int64)
    if len(t_terrain):
        j = np.searchsorted(t_terrain, grid, side="right") - 1
        lut = {c: i for i, c in enumerate(classes)}
        for k in np.flatnonzero(j >= 0):
            idx[k] = lut.get(names[j[k]], -1)
    return idx


def label_errors(frames: dict, available: np.ndarray) -> dict:
    """Label error against truth over frames with available velocity labels: forward, lateral
    velocity RMSE (m/s), yaw-rate RMSE (rad/s), and end-point drift (% of true distance)."""
    ok = available[:, MODALITIES.index("velocity_linear")]
    v, vt = frames["label.velocity.linear"], frames["truth.velocity.linear"]
    q, qt = frames["label.velocity.angular"], frames["truth.velocity.angular"]

    def rmse(x):
        return float(np.sqrt(np.mean(x[ok] ** 2))) if ok.any() else float("nan")

    p, pt = frames["pose.position"], frames["truth.pose.position"]
    dist = float(np.linalg.norm(np.diff(pt, axis=0), axis=1).sum())
    drift = float(np.linalg.norm(p[-1] - pt[-1]))
    return {
        "forward_velocity_rmse": rmse(v[:, 0] - vt[:, 0]),
        "forward_velocity_bias": float(np.mean((v[:, 0] - vt[:, 0])[ok])) if ok.any() else None,
        "lateral_velocity_rmse": rmse(v[:, 1] - vt[:, 1]),
        "vertical_velocity_rmse": rmse(v[:, 2] - vt[:, 2]),
        "yaw_rate_rmse": rmse(yaw_rate(q, DT) - yaw_rate(qt, DT)),
        "endpoint_drift_m": drift,
        "endpoint_drift_pct": 100.0 * drift / dist if dist > 0 else None,
        "true_distance_m": dist,
        "frames_compared": int(ok.sum()),
    }
