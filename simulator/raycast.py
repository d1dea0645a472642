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
REFINE = 3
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


def _illinois(g, a, b, ga, gb, iterations: int) -> np.ndarray:
    """Root of ``g`` in brackets ``[a, b]`` with ``g(a) > 0 >= g(b)``: regula falsi, Illinois
    variant (the retained end's value is halved, which makes it converge superlinearly)."""
    a, b, ga, gb = a.copy(), b.copy(), ga.copy(), gb.copy()
    side = np.zeros(len(a), dtype=np.int8)
    for _ in range(iterations):
        t = np.clip((a * gb - b * ga) / np.minimum(gb - ga, -1e-12), a, b)
        gt = g(t)
        up = gt > 0
        a = np.where(up, t, a)
        b = np.where(up, b, t)
        ga = np.where(up, gt, np.where(side == -1, 0.5 * ga, ga))
        gb = np.where(up, np.where(side == 1, 0.5 * gb, gb), gt)
        side = np.where(up, 1, -1).astype(np.int8)
    return np.clip((a * gb - b * ga) / np.minimum(gb - ga, -1e-12), a, b)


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

    def above(o_: np.ndarray, d_: np.ndarray):
        """Height (m) of the rays ``o_ + t d_`` above the ground, as a function of ``t``."""

        def g(t: np.ndarray) -> np.ndarray:
            p = o_ + t[:, None] * d_
            return p[:, 2] - world.height_at(p[:, 0], p[:, 1])

        return g

    g = above(o2, d2)

    ga, gb = g(a), g(b)  # wanted: ga > 0 (above the ground), gb <= 0
    # Nearest-cell and bilinear heights disagree for a few rays (about 3 %): re-bracket them
    # with a dense bilinear march over the neighbouring coarse interval.
    bad = np.flatnonzero((gb > 0) | (ga <= 0))
    lost = np.zeros(len(a), dtype=bool)
    if len(bad):
        lo = ts[sel[bad], np.maximum(k[bad] - 2, 0)].astype(np.float64)
        hi = ts[sel[bad], np.minimum(k[bad] + 1, COARSE - 1)].astype(np.float64)
        u = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 12)[None, :]
        pb = o2[bad, None, :] + u[..., None] * d2[bad, None, :]
        gu = pb[..., 2] - world.height_at(pb[..., 0], pb[..., 1])
        under = gu <= 0
        j = np.argmax(under, axis=1)
        found = under.any(axis=1) & (j > 0)
        rows = np.arange(len(bad))
        a[bad] = np.where(found, u[rows, j - 1], lo)
        b[bad] = np.where(found, u[rows, j], lo)
        ga[bad] = np.where(found, gu[rows, j - 1], 1.0)
        gb[bad] = np.where(found, gu[rows, j], 0.0)
        lost[bad] = ~under.any(axis=1)  # grazing a bump only the nearest-cell heights had
    t = _illinois(g, a, b, ga, gb, REFINE)
    # the few rays whose bracket holds a bump (several roots) need more iterations
    slow = np.flatnonzero(np.abs(g(t)) > 0.005)
    if len(slow):
        g_slow = above(o2[slow], d2[slow])
        t[slow] = _illinois(g_slow, a[slow], b[slow], ga[slow], gb[slow], 3 * REFINE)
    t[lost] = np.inf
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
    # angular extent of each nearby trunk seen from the rays' mean origin (widened by the
    # origins' spread), as up to three unwrapped intervals of sorted-azimuth indices
    tx, ty, tr = world.trunks[near, 0], world.trunks[near, 1], world.trunks[near, 2]
    dd = np.hypot(tx - cx, ty - cy)
    reach = tr + spread + 0.02
    centre = np.arctan2(ty - cy, tx - cx)
    half = np.where(dd > reach, np.arcsin(np.clip(reach / np.maximum(dd, 1e-9), 0, 1)), np.pi)
    idx_list, trunk_list = [], []
    for shift in (0.0, 2 * np.pi, -2 * np.pi):
        s0 = np.searchsorted(az_sorted, centre - half + shift)
        s1 = np.searchsorted(az_sorted, centre + half + shift)
        if shift != 0.0:  # a full circle is already covered by the unshifted interval
            s1 = np.where(half >= np.pi, s0, s1)
        count = s1 - s0
        keep = count > 0
        if not keep.any():
            continue
        s0, count = s0[keep], count[keep]
        # indices s0[i] .. s0[i] + count[i] - 1, concatenated
        starts = np.repeat(s0 - np.concatenate([[0], np.cumsum(count)[:-1]]), count)
        idx_list.append(order[starts + np.arange(count.sum())])
        trunk_list.append(np.repeat(near[keep], count).astype(np.int32))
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
