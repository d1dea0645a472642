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
    one = np.ones(len(points))
    z = points[:, 2]
    return heightmap_from_stats(
        points[:, :2], one, z, z * z, intensity, position, yaw, cells, size_m
    )


def heightmap_from_stats(xy, n, sz, szz, si, position, yaw, cells=64, size_m=2.0):
    """``heightmap`` from weighted samples: at horizontal positions ``xy`` (K, 2), ``n`` points
    with sums of z (``sz``), z^2 (``szz``) and intensity (``si``); z in the map frame."""
    d = xy - position[:2]
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = c * d[:, 0] + s * d[:, 1]
    left = -s * d[:, 0] + c * d[:, 1]
    half, cell = size_m / 2.0, size_m / cells
    row = np.floor((half - fwd) / cell).astype(np.int64)
    col = np.floor((half - left) / cell).astype(np.int64)
    inside = (row >= 0) & (row < cells) & (col >= 0) & (col < cells)
    idx = row[inside] * cells + col[inside]
    m = cells * cells
    cnt = np.bincount(idx, weights=n[inside], minlength=m)
    z0 = position[2]
    # sums relative to the base height: sum(z - z0) and sum((z - z0)^2)
    s1 = np.bincount(idx, weights=sz[inside] - n[inside] * z0, minlength=m)
    s2 = np.bincount(
        idx, weights=szz[inside] - 2 * z0 * sz[inside] + n[inside] * z0 * z0, minlength=m
    )
    s3 = np.bincount(idx, weights=si[inside], minlength=m)
    mask = cnt > 0
    nn = np.maximum(cnt, 1.0)
    mean = s1 / nn
    std = np.sqrt(np.maximum(s2 / nn - mean**2, 0.0))
    out = np.full((3, m), FILL_VALUE, dtype=np.float32)
    out[0, mask], out[1, mask], out[2, mask] = mean[mask], std[mask], (s3 / nn)[mask]
    return out.reshape(3, cells, cells), mask.reshape(cells, cells)


class RollingMap:
    """The last ``max_scans`` registered scans around the robot, in the map frame.

    Each scan's points within ``radius`` m (horizontally) of the sensor are accumulated into
    a dense grid of ``fine`` m cells (count, sum z, sum z^2, sum intensity: sufficient
    statistics, so no point's contribution is lost) over a window that follows the robot; a
    scan leaving the history is subtracted again. ``query`` bins the fine cells (at their
    centres) into the heading-aligned heightmap: a few thousand cells instead of millions of
    points. Memory stays bounded whatever the bag length.
    """

    def __init__(
        self, max_scans: int = 60, radius: float = 2.5, fine: float = 0.015, window: float = 10.0
    ) -> None:
        self.max_scans, self.radius, self.fine = max_scans, radius, fine
        self.size = int(np.ceil(window / fine))
        self.scans: deque = deque()
        self.origin = None  # map xy of cell (0, 0)
        self.stats = np.zeros((4, self.size * self.size))

    def _index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ij = np.floor((xy - self.origin) / self.fine).astype(np.int64)
        ok = (ij >= 0).all(axis=1) & (ij < self.size).all(axis=1)
        return ij[:, 0] * self.size + ij[:, 1], ok

    def _accumulate(self, pts: np.ndarray, inten: np.ndarray, sign: float) -> None:
        idx, ok = self._index(pts[:, :2])
        idx, z, i = idx[ok], pts[ok, 2].astype(np.float64), inten[ok].astype(np.float64)
        m = self.size * self.size
        for row, w in enumerate((np.ones_like(z), z, z * z, i)):
            self.stats[row] += sign * np.bincount(idx, weights=w, minlength=m)

    def _recentre(self, centre: np.ndarray) -> None:
        self.origin = centre[:2] - 0.5 * self.size * self.fine
        self.stats[:] = 0.0
        for pts, inten in self.scans:
            self._accumulate(pts, inten, 1.0)

    def add(self, points_map: np.ndarray, intensity: np.ndarray, centre: np.ndarray) -> None:
        d = points_map[:, :2] - centre[:2]
        near = np.einsum("ij,ij->i", d, d) <= self.radius**2
        pts, inten = points_map[near], intensity[near]
        margin = self.radius + 0.5
        if self.origin is None or np.any(
            np.abs(centre[:2] - self.origin - 0.5 * self.size * self.fine)
            > 0.5 * self.size * self.fine - margin
        ):
            self.scans.append((pts, inten))
            if len(self.scans) > self.max_scans:
                self.scans.popleft()
            self._recentre(centre)
            return
        self.scans.append((pts, inten))
        self._accumulate(pts, inten, 1.0)
        if len(self.scans) > self.max_scans:
            old = self.scans.popleft()
            self._accumulate(*old, -1.0)

    def query(self, position: np.ndarray, yaw: float, cells: int, size_m: float):
        """``heightmap(...)`` of the map around ``position`` with heading ``yaw``."""
        if not self.scans or self.origin is None:
            return (
                np.full((3, cells, cells), FILL_VALUE, np.float32),
                np.zeros((cells, cells), dtype=bool),
            )
        r = size_m / np.sqrt(2.0) + self.fine
        lo = np.floor((position[:2] - r - self.origin) / self.fine).astype(int)
        hi = np.ceil((position[:2] + r - self.origin) / self.fine).astype(int)
        lo, hi = np.clip(lo, 0, self.size), np.clip(hi, 0, self.size)
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), indexing="ij")
        flat = (ii * self.size + jj).ravel()
        st = self.stats[:, flat]
        occ = st[0] > 0.5  # subtraction leaves round-off, never half a point
        flat, st = flat[occ], st[:, occ]
        xy = self.origin + (np.stack([flat // self.size, flat % self.size], 1) + 0.5) * self.fine
        return heightmap_from_stats(xy, st[0], st[1], st[2], st[3], position, yaw, cells, size_m)
