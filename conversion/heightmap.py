"""Heightmaps from a rolling map of registered full-resolution scans.

``RollingMap`` keeps the last ``max_scans`` registered scans (map frame: gravity-aligned), each
cropped to a horizontal radius around the robot position at that scan. ``heightmap`` bins the
map points into an ``n x n`` grid over a ``size_m`` square centred on the base origin, rotated
with the heading: row 0 is the front edge, column 0 the left edge (``schema``). Channels:
mean z (relative to the base origin's height), std z, mean intensity; ``mask`` marks cells
with at least one point; empty cells hold ``FILL_VALUE``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from forestdata.schema import FILL_VALUE


def heightmap(
    points: np.ndarray,
    intensity: np.ndarray,
    position: np.ndarray,
    yaw: float,
    cells: int = 64,
    size_m: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Heightmap ``(3, cells, cells)`` float32 and mask ``(cells, cells)`` bool.

    ``points`` (N, 3) in the gravity-aligned map frame (m), ``intensity`` (N,), ``position``
    the base origin in the map frame, ``yaw`` the base heading (rad).
    """
    d = points - position
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = c * d[:, 0] + s * d[:, 1]
    left = -s * d[:, 0] + c * d[:, 1]
    half, cell = size_m / 2.0, size_m / cells
    row = np.floor((half - fwd) / cell).astype(np.int64)
    col = np.floor((half - left) / cell).astype(np.int64)
    inside = (row >= 0) & (row < cells) & (col >= 0) & (col < cells)
    idx = row[inside] * cells + col[inside]
    z = d[inside, 2]
    n = np.bincount(idx, minlength=cells * cells).astype(np.float64)
    sz = np.bincount(idx, weights=z, minlength=cells * cells)
    szz = np.bincount(idx, weights=z * z, minlength=cells * cells)
    si = np.bincount(idx, weights=intensity[inside], minlength=cells * cells)
    mask = n > 0
    nn = np.maximum(n, 1.0)
    mean = sz / nn
    std = np.sqrt(np.maximum(szz / nn - mean**2, 0.0))
    out = np.full((3, cells * cells), FILL_VALUE, dtype=np.float32)
    out[0, mask], out[1, mask], out[2, mask] = mean[mask], std[mask], (si / nn)[mask]
    return out.reshape(3, cells, cells), mask.reshape(cells, cells)


class RollingMap:
    """The last ``max_scans`` registered scans, each cropped to ``radius`` m (horizontal) around
    the sensor position, in the map frame; memory stays bounded whatever the bag length."""

    def __init__(self, max_scans: int = 60, radius: float = 2.5) -> None:
        self.scans: deque = deque(maxlen=max_scans)
        self.radius = radius

    def add(self, points_map: np.ndarray, intensity: np.ndarray, centre: np.ndarray) -> None:
        d = points_map[:, :2] - centre[:2]
        near = np.einsum("ij,ij->i", d, d) <= self.radius**2
        self.scans.append((points_map[near].astype(np.float32), intensity[near].astype(np.float32)))

    def query(self, position: np.ndarray, yaw: float, cells: int, size_m: float):
        """``heightmap(...)`` of the map around ``position`` with heading ``yaw``."""
        if not self.scans:
            return (
                np.full((3, cells, cells), FILL_VALUE, np.float32),
                np.zeros((cells, cells), dtype=bool),
            )
        pts = np.concatenate([p for p, _ in self.scans]).astype(np.float64)
        inten = np.concatenate([i for _, i in self.scans])
        half_diag = size_m / np.sqrt(2.0) + 0.01
        d = pts[:, :2] - position[:2]
        near = np.einsum("ij,ij->i", d, d) <= half_diag**2
        return heightmap(pts[near], inten[near], position, yaw, cells, size_m)
