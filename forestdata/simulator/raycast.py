"""Vectorised ray casting against the world: the heightfield (ground, rocks, branches) and the
trunks (vertical cylinders). Shared by the lidar and the camera.

Ground: each ray is clipped to the slab ``[h_min, h_max]`` of the local terrain, sampled at
``COARSE`` geometrically spaced distances (nearest-cell heights) to find the first sample below
the ground, then refined inside that bracket by regula falsi on the bilinear heightfield.
Trunks: closed-form ray / vertical-cylinder intersection, only for the rays whose world azimuth
falls inside a trunk's angular extent (found by sorting rays by azimuth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forestdata.simulator.world import World

COARSE = 10
REFINE = 4
NO_HIT, GROUND, TRUNK = 0, 1, 2


@dataclass
class Hits:
    """Result of :func:`cast`, one entry per ray.

    ``distance`` (m, ``inf`` where nothing was hit), ``kind`` (NO_HIT / GROUND / TRUNK),
    ``trunk`` (trunk index, -1 if none), ``points`` (N, 3) world hit points (NaN if none).
    """

    distance: np.ndarray
    kind: np.ndarray
    trunk: np.ndarray
    points: np.ndarray


def _ground(world: World, o: np.ndarray, d: np.ndarray, t_min: float, t_max: float) -> np.ndarray:
    """Distance along each ray to the heightfield (inf if none within range)."""
    n_rays = len(o)
    # Local height slab around the rays' origins (bounding box of the reach).
    cx, cy = float(o[:, 0].mean()), float(o[:, 1].mean())
    n = world.height.shape[0]
    r = t_max + 1.0
    i0, i1 = int(max(0, (cy - r) / world.res)), int(min(n, (cy + r) / world.res + 1))
    j0, j1 = int(max(0, (cx - r) / world.res)), int(min(n, (cx + r) / world.res + 1))
    window = world.height[i0:i1, j0:j1]
    h_min, h_max = float(window.min()), float(window.max())
    dz = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.where(
            dz < -1e-9,
            (h_min - o[:, 2]) / dz,
            np.where(dz > 1e-9, (h_max - o[:, 2]) / dz, np.inf),
        )
    cap = np.minimum(np.where(np.isnan(cap) | (cap < 0), 0.0, cap), t_max)
    active = np.flatnonzero(cap > t_min)
    dist = np.full(n_rays, np.inf)
    if len(active) == 0:
        return dist
    oa, da, ca = o[active], d[active], cap[active]
    # Coarse samples: t_k = t_min * (cap / t_min) ** (k / (COARSE - 1)), nearest-cell heights,
    # in float32 (this stage dominates the cost of a lidar turn).
    frac = np.linspace(0.0, 1.0, COARSE, dtype=np.float32)
    ts = t_min * np.exp(frac[None, :] * np.log(ca / t_min).astype(np.float32)[:, None])  # (A, K)
    inv = np.float32(1.0 / world.res)
    o32, d32 = (oa * inv).astype(np.float32), (da * inv).astype(np.float32)
    gx = o32[:, 0:1] + ts * d32[:, 0:1]
    gy = o32[:, 1:2] + ts * d32[:, 1:2]
    ix = np.clip(gx, 0, n - 1).astype(np.int32)
    iy = np.clip(gy, 0, n - 1).astype(np.int32)
    iy *= n
    iy += ix
    hz = world.height.ravel()[iy]
    pz = oa[:, 2:3].astype(np.float32) + ts * da[:, 2:3].astype(np.float32)
    below = pz < hz
    has = below.any(axis=1)
    first = np.argmax(below, axis=1)
    sel = np.flatnonzero(has & (first > 0))
    if len(sel) == 0:
        return dist
    k = first[sel]
    a = ts[sel, k - 1].astype(np.float64)
    b = ts[sel, k].astype(np.float64)
    o2, d2 = oa[sel], da[sel]

    def g(t: np.ndarray) -> np.ndarray:  # height of the ray above the ground
        p = o2 + t[:, None] * d2
        return p[:, 2] - world.height_at(p[:, 0], p[:, 1])

    ga, gb = g(a), g(b)
    for _ in range(REFINE):  # regula falsi (Illinois-free; brackets are short)
        denom = ga - gb
        t = np.where(np.abs(denom) > 1e-9, a + (b - a) * ga / np.where(denom == 0, 1, denom), b)
        t = np.clip(t, a, b)
        gt = g(t)
        up = gt > 0
        a = np.where(up, t, a)
        ga = np.where(up, gt, ga)
        b = np.where(up, b, t)
        gb = np.where(up, gb, gt)
    denom = ga - gb
    t = np.clip(
        np.where(np.abs(denom) > 1e-9, a + (b - a) * ga / np.where(denom == 0, 1, denom), b), a, b
    )
    dist[active[sel]] = t
    return dist


def _trunks(
    world: World, o: np.ndarray, d: np.ndarray, t_min: float, t_max: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the first trunk along each ray (inf if none) and the trunk index."""
    n_rays = len(o)
    dist = np.full(n_rays, np.inf)
    which = np.full(n_rays, -1, dtype=np.int32)
    if len(world.trunks) == 0:
        return dist, which
    cx, cy = float(o[:, 0].mean()), float(o[:, 1].mean())
    spread = float(np.max(np.hypot(o[:, 0] - cx, o[:, 1] - cy)))
    near = world.trunks_near(cx, cy, t_max + 1.0)
    if len(near) == 0:
        return dist, which
    az = np.arctan2(d[:, 1], d[:, 0])
    order = np.argsort(az)
    az_sorted = az[order]
    idx_list, trunk_list = [], []
    for j in near:
        tx, ty, tr = world.trunks[j]
        dd = np.hypot(tx - cx, ty - cy)
        reach = tr + spread + 0.02
        centre = np.arctan2(ty - cy, tx - cx)
        if dd <= reach:
            half = np.pi
        else:
            half = float(np.arcsin(min(1.0, reach / dd)))
        if half >= np.pi:
            rays = order
        else:
            lo, hi = centre - half, centre + half
            parts = []
            for a0, a1 in (
                (lo, hi),
                (lo + 2 * np.pi, hi + 2 * np.pi),
                (lo - 2 * np.pi, hi - 2 * np.pi),
            ):
                s0, s1 = np.searchsorted(az_sorted, [a0, a1])
                if s1 > s0:
                    parts.append(order[s0:s1])
            if not parts:
                continue
            rays = np.concatenate(parts)
        idx_list.append(rays)
        trunk_list.append(np.full(len(rays), j, dtype=np.int32))
    if not idx_list:
        return dist, which
    ri = np.concatenate(idx_list)
    tj = np.concatenate(trunk_list)
    tx, ty, tr = world.trunks[tj, 0], world.trunks[tj, 1], world.trunks[tj, 2]
    ox, oy = o[ri, 0] - tx, o[ri, 1] - ty
    dx, dy = d[ri, 0], d[ri, 1]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - tr * tr
    disc = b * b - 4 * a * c
    ok = (disc > 0) & (a > 1e-12)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    t = (-b - sq) / np.where(a > 1e-12, 2 * a, 1.0)
    ok &= (t > t_min) & (t < t_max)
    z = o[ri, 2] + t * d[ri, 2]
    base = world.height_at(tx, ty)
    ok &= (z > base - 0.3) & (z < base + world.trunk_height[tj])
    ri, tj, t = ri[ok], tj[ok], t[ok]
    if len(ri):
        # first hit per ray: sort by (ray, t) and keep the first of each ray
        srt = np.lexsort((t, ri))
        ri, tj, t = ri[srt], tj[srt], t[srt]
        keep = np.concatenate([[True], ri[1:] != ri[:-1]])
        dist[ri[keep]] = t[keep]
        which[ri[keep]] = tj[keep]
    return dist, which


def cast(world: World, origins: np.ndarray, dirs: np.ndarray, t_min: float, t_max: float) -> Hits:
    """Cast rays ``origins + t * dirs`` (world frame, ``dirs`` unit, (N, 3)) for
    ``t_min < t < t_max`` (m) against the ground and the trunks."""
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    tg = _ground(world, o, d, t_min, t_max)
    tt, which = _trunks(world, o, d, t_min, t_max)
    trunk_first = tt < tg
    dist = np.where(trunk_first, tt, tg)
    kind = np.where(np.isfinite(dist), np.where(trunk_first, TRUNK, GROUND), NO_HIT).astype(np.int8)
    trunk = np.where(kind == TRUNK, which, -1)
    with np.errstate(invalid="ignore"):
        points = o + np.where(np.isfinite(dist), dist, np.nan)[:, None] * d
    return Hits(distance=dist, kind=kind, trunk=trunk, points=points)
