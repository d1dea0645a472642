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
from forestdata.conversion.profile import ProfileError

from forestdata.schema import FILL_VALUE, HEIGHTMAP


def heightmap(
    points: np.ndarray,
    intensity: np.ndarray,
    position: np.ndarray,
    yaw: float,
    cells: int = HEIGHTMAP.cells,
    size_m: float = HEIGHTMAP.size_m,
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


def heightmap_from_stats(
    xy, n, sz, szz, si, position, yaw, cells=HEIGHTMAP.cells, size_m=HEIGHTMAP.size_m
):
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

    Each scan's points within ``radius`` m (horizontally) of the sensor are binned once into
    cells of ``fine`` m: per occupied cell the count, sum z, sum z^2 and sum intensity
    (sufficient statistics, so no point's contribution is lost). The map is the sum of these
    over the history, in a dense grid of ``window`` m that wraps around (cell ``(i, j)`` of the
    map frame is stored at ``(i mod n, j mod n)``): adding a scan adds its few thousand cells,
    a scan leaving the history subtracts its stored cells again, so the cost per scan follows
    its points, not the grid. ``query`` bins the fine cells (at their centres) into the
    heading-aligned heightmap: a few thousand cells instead of millions of points.

    Wrapping never mixes places: a scan whose centre is more than ``window / 2`` from the
    robot leaves the history early (its points are then beyond ``window / 2 - radius`` from
    the robot, outside any heightmap that satisfies ``size_m / sqrt(2) + radius < window / 2``
    with a margin, which ``query`` checks; the remaining scans are then too close to alias).
    Memory stays bounded whatever the bag length.
    """

    def __init__(
        self, max_scans: int = 60, radius: float = 2.5, fine: float = 0.015, window: float = 10.0
    ) -> None:
        self.max_scans, self.radius, self.fine = max_scans, radius, fine
        if window <= 2 * radius:  # a scan's cells would share grid cells
            raise ProfileError(
                f"heightmap.window_m: the rolling map window ({window} m) must exceed "
                f"2 * heightmap.map_radius_m ({radius} m)"
            )
        self.size = int(np.ceil(window / fine))
        self.window = self.size * fine
        # per scan: its centre (2,), flat grid index (K,) and statistics (K, 4) of its cells
        self.scans: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque()
        self.stats = np.zeros((self.size * self.size, 4))  # count, sum z, sum z^2, sum intensity

    def _bin(self, pts: np.ndarray, inten: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat grid index (K,) and statistics (K, 4) of the cells that ``pts`` occupy."""
        ij = np.floor(pts[:, :2] / self.fine).astype(np.int64) % self.size
        cells, inv = np.unique(ij[:, 0] * self.size + ij[:, 1], return_inverse=True)
        z, k = pts[:, 2].astype(np.float64), len(cells)
        stats = np.stack(
            [
                np.bincount(inv, minlength=k).astype(np.float64),
                np.bincount(inv, weights=z, minlength=k),
                np.bincount(inv, weights=z * z, minlength=k),
                np.bincount(inv, weights=inten, minlength=k),
            ],
            axis=1,
        )
        return cells, stats

    def add(self, points_map: np.ndarray, intensity: np.ndarray, centre: np.ndarray) -> None:
        d = points_map[:, :2] - centre[:2]
        near = np.einsum("ij,ij->i", d, d) <= self.radius**2
        cells, stats = self._bin(points_map[near], intensity[near])
        # the cells of one scan are distinct (a scan spans less than the window): a
        # fancy-indexed += adds each once
        self.stats[cells] += stats
        self.scans.append((np.array(centre[:2], dtype=np.float64), cells, stats))
        # the oldest scan beyond max_scans leaves; so does any scan whose centre is more than
        # half the window away (see the class docstring)
        far = [np.hypot(*(c - centre[:2])) > 0.5 * self.window for c, _, _ in self.scans]
        if any(far):
            for (_, cells, stats), f in zip(self.scans, far, strict=True):
                if f:
                    self.stats[cells] -= stats
            self.scans = deque(sc for sc, f in zip(self.scans, far, strict=True) if not f)
        while len(self.scans) > self.max_scans:
            _, cells, stats = self.scans.popleft()
            self.stats[cells] -= stats

    def query(self, position: np.ndarray, yaw: float, cells: int, size_m: float):
        """``heightmap(...)`` of the map around ``position`` with heading ``yaw``."""
        r = size_m / np.sqrt(2.0) + self.fine
        # 0.5 m: how far the robot may be from the last scan's centre at a heightmap time
        if r + self.radius + 0.5 >= 0.5 * self.window:
            raise ProfileError(
                f"heightmap.window_m: a {size_m} m heightmap needs a rolling map window above "
                f"{2 * (r + self.radius + 0.5):.1f} m (window {self.window:.1f} m)"
            )
        if not self.scans:
            return (
                np.full((3, cells, cells), FILL_VALUE, np.float32),
                np.zeros((cells, cells), dtype=bool),
            )
        lo = np.floor((position[:2] - r) / self.fine).astype(np.int64)
        hi = np.ceil((position[:2] + r) / self.fine).astype(np.int64)
        i, j = np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1])
        block = self.stats.reshape(self.size, self.size, 4)[np.ix_(i % self.size, j % self.size)]
        occ = block[..., 0] > 0.5  # subtraction leaves round-off, never half a point
        ii, jj = np.nonzero(occ)
        st = block[occ]
        xy = (np.stack([i[ii], j[jj]], axis=1) + 0.5) * self.fine
        return heightmap_from_stats(
            xy, st[:, 0], st[:, 1], st[:, 2], st[:, 3], position, yaw, cells, size_m
        )
