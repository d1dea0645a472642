"""Vectorised ray casting against the world: the heightfield (ground, rocks, branches) and the
trunks (vertical cylinders). Shared by the lidar and the camera.

Units and frames: metres, the world frame (x east, y north, z up; see ``world.py``). A ray is
``o + t d`` with ``d`` a unit vector, so ``t`` is a distance in metres; only ``t_min < t <
t_max`` counts.

:func:`cast` (the caster the sensors use) casts the rays through an Open3D ``RaycastingScene``
(Embree, ``THREADS`` thread), built once per world and cached per process (:func:`scene`):

- Ground: the heightfield as a triangle mesh. One vertex per grid cell centre ``((ix + 0.5)
  res, (iy + 0.5) res, height[iy, ix])``, two triangles per square of four neighbouring centres
  (split along its ``(ix, iy)``-``(ix + 1, iy + 1)`` diagonal), plus a skirt: one ring of vertices
  ``SKIRT`` m outside the grid carrying the border heights, so that outside the grid the mesh
  continues the border as ``World.height_at`` does (it clamps). The mesh and the bilinear
  surface of ``World.height_at`` share the vertices and the cell edges; inside a cell the
  triangles differ from the bilinear patch by at most ``|h00 - h01 - h10 + h11| / 4`` (at the
  middle of the diagonal): :func:`mesh_height_error` measures it (maple-grove: at most 6.7 cm,
  at the steep rim of a rock or branch; 99 % of cells under 2.1 mm, median 0.4 mm). Along a
  lidar ray that is a median range difference of 0.4 mm against a fine march on the bilinear
  heights; a grazing ray can move by decimetres (``benchmarks/bench_simulator.py
  --speed-only``).
- Trunks: each one a ``TRUNK_SIDES``-sided prism circumscribing its cylinder, from 0.3 m below
  to ``trunk_height`` above the ground at its centre. A ray whose first hit is a prism is given
  the closed-form ray / cylinder intersection of that trunk (float64, exact); one that passes
  through a prism's corners without touching the cylinder is cast again from just beyond.

Rays are cast from ``o + t_min d`` (float32 in Embree; distances back in float64). A ray whose
first hit is the underside of the ground started below it (it crossed the ground before
``t_min``): it has no hit, as with the former caster.

:func:`cast_analytic` is the former caster, kept as the reference for tests and
``benchmarks/bench_simulator.py``: the ground by sampling each ray at ``COARSE`` distances
(nearest-cell heights) and refining by regula falsi on the bilinear heights, the trunks in
closed form for the rays whose azimuth falls inside a trunk's angular extent.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from forestdata.simulator.world import World

NO_HIT, GROUND, TRUNK = 0, 1, 2
THREADS = 1  # Embree threads per process (the simulator runs trajectories in parallel processes)
SKIRT = 1000.0  # m: how far the ground mesh continues the border heights outside the grid
TRUNK_SIDES = 32  # sides of a trunk's prism (0.5 % wider than the cylinder at its corners)
TRUNK_DEPTH = 0.3  # m: trunks start this far below the ground at their centre
RECAST_STEP = 1e-4  # m: a ray that missed a trunk inside its prism goes on from this far beyond
MAX_CASTS = 8  # casts per ray at most (a ray passes a prism's corner in two)
COARSE = 10  # former caster: coarse samples per ray
REFINE = 3  # former caster: regula falsi iterations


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


# --- the Embree scene of a world ---


@dataclass
class Scene:
    """A world's ray-casting scene: ``raycasting`` (open3d RaycastingScene) holding the ground
    mesh (geometry ``ground_id``) and the trunk prisms (geometry ``trunk_id``, triangles
    ``2 * TRUNK_SIDES * k`` to ``2 * TRUNK_SIDES * (k + 1) - 1`` for trunk ``k``)."""

    raycasting: object
    ground_id: int
    trunk_id: int


_SCENES: dict[int, tuple[weakref.ref, Scene]] = {}


def ground_mesh(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The heightfield as a triangle mesh with its skirt: vertices (V, 3) float32 (world, m)
    and triangles (T, 3) uint32, counter-clockwise seen from above (normals up)."""
    n = world.height.shape[0]
    centres = (np.arange(n) + 0.5) * world.res
    xs = np.concatenate([[-SKIRT], centres, [world.size + SKIRT]])
    heights = np.pad(world.height, 1, mode="edge")  # [iy, ix], the skirt repeats the border
    xx, yy = np.meshgrid(xs, xs)
    vertices = np.stack([xx.ravel(), yy.ravel(), heights.ravel()], axis=1).astype(np.float32)
    m = n + 2
    idx = np.arange(m * m, dtype=np.uint32).reshape(m, m)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()  # (ix, iy), (ix + 1, iy)
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()  # (ix, iy + 1), (ix + 1, iy + 1)
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return vertices, triangles


def trunk_mesh(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The trunks as open prisms circumscribing their cylinders: vertices (V, 3) float32
    (world, m) and triangles (T, 3) uint32, ``2 * TRUNK_SIDES`` per trunk, in trunk order."""
    k = len(world.trunks)
    tx, ty, tr = world.trunks[:, 0], world.trunks[:, 1], world.trunks[:, 2]
    base = world.height_at(tx, ty).astype(np.float64)
    ang = 2 * np.pi * np.arange(TRUNK_SIDES) / TRUNK_SIDES
    rc = tr / np.cos(np.pi / TRUNK_SIDES)  # circumscribed: the cylinder lies inside
    px = tx[:, None] + rc[:, None] * np.cos(ang)[None, :]  # (K, S)
    py = ty[:, None] + rc[:, None] * np.sin(ang)[None, :]
    z0 = np.broadcast_to((base - TRUNK_DEPTH)[:, None], px.shape)
    z1 = np.broadcast_to((base + world.trunk_height)[:, None], px.shape)
    bottom = np.stack([px, py, z0], -1)
    top = np.stack([px, py, z1], -1)
    vertices = np.concatenate([bottom, top], axis=1).reshape(-1, 3).astype(np.float32)
    s = np.arange(TRUNK_SIDES)
    s1 = (s + 1) % TRUNK_SIDES
    first = 2 * TRUNK_SIDES * np.arange(k)[:, None]  # first vertex of each trunk
    b0, b1 = first + s, first + s1  # bottom ring
    t0, t1 = b0 + TRUNK_SIDES, b1 + TRUNK_SIDES  # top ring
    tri = np.stack([np.stack([b0, b1, t1], -1), np.stack([b0, t1, t0], -1)], axis=2)
    return vertices, tri.reshape(-1, 3).astype(np.uint32)


def scene(world: World) -> Scene:
    """The world's ray-casting scene, built on first use and cached per process while the
    world lives (maple-grove's, 730k triangles: Embree builds its BVH at the first cast, about
    0.9 s on one core and 85 MiB; importing open3d takes another 1.6 s)."""
    import open3d as o3d

    key = id(world)
    cached = _SCENES.get(key)
    if cached is not None and cached[0]() is world:
        return cached[1]
    rs = o3d.t.geometry.RaycastingScene(nthreads=THREADS)
    v, t = ground_mesh(world)
    ground_id = rs.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
    trunk_id = -1
    if len(world.trunks):
        v, t = trunk_mesh(world)
        trunk_id = rs.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(t))
    built = Scene(raycasting=rs, ground_id=ground_id, trunk_id=trunk_id)
    _SCENES[key] = (weakref.ref(world, lambda _, key=key: _SCENES.pop(key, None)), built)
    return built


def mesh_height_error(world: World) -> np.ndarray:
    """(n - 1, n - 1) largest vertical distance (m) between the ground mesh and the bilinear
    heightfield over each square of four cell centres: ``|h00 - h01 - h10 + h11| / 4``."""
    h = world.height.astype(np.float64)
    return np.abs(h[:-1, :-1] - h[:-1, 1:] - h[1:, :-1] + h[1:, 1:]) / 4


def _embree(sc: Scene, o: np.ndarray, d: np.ndarray):
    """First hit of rays ``o + t d`` (t > 0, float32 in Embree): distance (m, float64, inf if
    none), geometry id, primitive id, and the hit surfaces' normals (float32, not unit)."""
    import open3d as o3d

    rays = np.empty((len(o), 6), dtype=np.float32)
    for k in range(3):  # column by column: faster than numpy's copy of rows of 3
        rays[:, k], rays[:, 3 + k] = o[:, k], d[:, k]
    ans = sc.raycasting.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=THREADS)
    t = ans["t_hit"].numpy().astype(np.float64)
    return (
        t,
        ans["geometry_ids"].numpy(),
        ans["primitive_ids"].numpy(),
        ans["primitive_normals"].numpy(),
    )


def _cylinder(
    world: World, o: np.ndarray, d: np.ndarray, j: np.ndarray, t_min: float, t_max: float
) -> np.ndarray:
    """Closed-form distance from ``o`` along ``d`` to where each ray enters the side of trunk
    ``j`` (an index, or one per ray; its cylinder of radius r about (x, y), from
    ``TRUNK_DEPTH`` below to ``trunk_height`` above the ground at its centre), inside
    ``(t_min, t_max)``; inf if not."""
    tx, ty, tr = world.trunks[j, 0], world.trunks[j, 1], world.trunks[j, 2]
    ox, oy = o[:, 0] - tx, o[:, 1] - ty
    dx, dy = d[:, 0], d[:, 1]
    a = dx * dx + dy * dy
    b = 2 * (ox * dx + oy * dy)
    c = ox * ox + oy * oy - tr * tr
    disc = b * b - 4 * a * c
    ok = (disc > 0) & (a > 1e-12)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    t = (-b - sq) / np.where(a > 1e-12, 2 * a, 1.0)
    ok &= (t > t_min) & (t < t_max)
    z = o[:, 2] + t * d[:, 2]
    base = world.height_at(tx, ty)
    ok &= (z > base - TRUNK_DEPTH) & (z < base + world.trunk_height[j])
    return np.where(ok, t, np.inf)


def cast(world: World, origins: np.ndarray, dirs: np.ndarray, t_min: float, t_max: float) -> Hits:
    """Cast rays ``origins + t * dirs`` (world frame, ``dirs`` unit, (N, 3)) for
    ``t_min < t < t_max`` (m) against the ground and the trunks (see the module docstring)."""
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    n = len(o)
    sc = scene(world)
    dist = np.full(n, np.inf)
    kind = np.full(n, NO_HIT, dtype=np.int8)
    trunk = np.full(n, -1, dtype=np.int32)
    rays = np.arange(n)  # the rays of this pass
    start: float | np.ndarray = float(t_min)  # m along each ray where this pass casts it from
    for _ in range(MAX_CASTS):
        ro, rd = (o, d) if len(rays) == n else (o[rays], d[rays])
        t, geom, prim, normal = _embree(sc, ro + np.reshape(start, (-1, 1)) * rd, rd)
        t += start
        inside = t < t_max
        # the ground seen from above (from below: the ray started under it)
        facing = normal[:, 0] * rd[:, 0] + normal[:, 1] * rd[:, 1] + normal[:, 2] * rd[:, 2] < 0
        g = np.flatnonzero(inside & (geom == sc.ground_id) & facing)
        dist[rays[g]] = t[g]
        kind[rays[g]] = GROUND
        at = np.flatnonzero(inside & (geom == sc.trunk_id))  # a trunk's prism
        j = (prim[at] // (2 * TRUNK_SIDES)).astype(np.int32)
        tc = _cylinder(world, ro[at], rd[at], j, t_min, t_max)
        hit = np.isfinite(tc)
        dist[rays[at[hit]]] = tc[hit]
        kind[rays[at[hit]]] = TRUNK
        trunk[rays[at[hit]]] = j[hit]
        # through a prism's corner, or above / below the cylinder: cast again from just beyond
        miss = at[~hit]
        if len(miss) == 0:
            break
        rays, start = rays[miss], t[miss] + RECAST_STEP
    along = np.repeat(np.where(np.isfinite(dist), dist, np.nan), 3).reshape(n, 3)
    with np.errstate(invalid="ignore"):
        points = o + along * d  # (same-shape operands: faster than broadcasting (N, 1))
    return Hits(distance=dist, kind=kind, trunk=trunk, points=points)


# --- the former caster (reference) ---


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
    """Distance (m) along each ray ``o + t d`` (world frame, (N, 3)) to the heightfield (inf if
    none within range): coarse samples bracket the first crossing, regula falsi on the bilinear
    heights refines it."""
    dist = np.full(len(o), np.inf)
    cap = _ground_reach(world, o, d, t_max)
    active = np.flatnonzero(cap > t_min)
    if len(active) == 0:
        return dist
    oa, da = o[active], d[active]
    ts, sel, k = _coarse_crossings(world, oa, da, cap[active], t_min)
    if len(sel) == 0:
        return dist
    a = ts[sel, k - 1].astype(np.float64)
    b = ts[sel, k].astype(np.float64)
    o2, d2 = oa[sel], da[sel]
    g = _above(world, o2, d2)
    ga, gb = g(a), g(b)  # wanted: ga > 0 (above the ground), gb <= 0
    lost = _rebracket(world, ts[sel], k, o2, d2, (a, b, ga, gb))
    t = _illinois(g, a, b, ga, gb, REFINE)
    # the few rays whose bracket holds a bump (several roots) need more iterations
    slow = np.flatnonzero(np.abs(g(t)) > 0.005)
    if len(slow):
        g_slow = _above(world, o2[slow], d2[slow])
        t[slow] = _illinois(g_slow, a[slow], b[slow], ga[slow], gb[slow], 3 * REFINE)
    t[lost] = np.inf
    dist[active[sel]] = t
    return dist


def _ground_reach(world: World, o: np.ndarray, d: np.ndarray, t_max: float) -> np.ndarray:
    """Per ray, the distance (m, at most ``t_max``; 0 if none) within which it can meet the
    ground: where it leaves the height range of the slab of ground around the rays' origins
    (the bounding box of their reach)."""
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
    return np.minimum(np.where(np.isnan(cap) | (cap < 0), 0.0, cap), t_max)


def _coarse_crossings(
    world: World, oa: np.ndarray, da: np.ndarray, ca: np.ndarray, t_min: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coarse samples ``ts`` (A, COARSE) m along each ray, ``t_k = t_min (cap / t_min) ** (k /
    (COARSE - 1))``, compared with the nearest-cell heights in float32 (this stage dominates
    the cost of a lidar turn); returns ``ts``, the rays ``sel`` that go below the ground after
    their first sample, and the index ``k`` of their first sample below."""
    n = world.height.shape[0]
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
    return ts, sel, first[sel]


def _above(world: World, o: np.ndarray, d: np.ndarray):
    """Height (m) of the rays ``o + t d`` above the (bilinear) ground, as a function of ``t``."""

    def g(t: np.ndarray) -> np.ndarray:
        p = o + t[:, None] * d
        return p[:, 2] - world.height_at(p[:, 0], p[:, 1])

    return g


def _rebracket(
    world: World, ts: np.ndarray, k: np.ndarray, o: np.ndarray, d: np.ndarray, bracket
) -> np.ndarray:
    """Nearest-cell and bilinear heights disagree for a few rays (about 3 %): re-bracket them
    with a dense bilinear march over the neighbouring coarse interval. ``ts``: the rays' coarse
    samples (m), ``k``: their first sample below; ``bracket = (a, b, ga, gb)`` is updated in
    place. Returns the rays lost (grazing a bump only the nearest-cell heights had)."""
    a, b, ga, gb = bracket
    bad = np.flatnonzero((gb > 0) | (ga <= 0))
    lost = np.zeros(len(a), dtype=bool)
    if len(bad) == 0:
        return lost
    lo = ts[bad, np.maximum(k[bad] - 2, 0)].astype(np.float64)
    hi = ts[bad, np.minimum(k[bad] + 1, COARSE - 1)].astype(np.float64)
    u = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 12)[None, :]
    pb = o[bad, None, :] + u[..., None] * d[bad, None, :]
    gu = pb[..., 2] - world.height_at(pb[..., 0], pb[..., 1])
    under = gu <= 0
    j = np.argmax(under, axis=1)
    found = under.any(axis=1) & (j > 0)
    rows = np.arange(len(bad))
    a[bad] = np.where(found, u[rows, j - 1], lo)
    b[bad] = np.where(found, u[rows, j], lo)
    ga[bad] = np.where(found, gu[rows, j - 1], 1.0)
    gb[bad] = np.where(found, gu[rows, j], 0.0)
    lost[bad] = ~under.any(axis=1)
    return lost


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
    t = _cylinder(world, o[ri], d[ri], tj, t_min, t_max)  # each candidate ray vs its trunk
    ok = np.isfinite(t)
    ri, tj, t = ri[ok], tj[ok], t[ok]
    if len(ri):
        # first hit per ray: sort by (ray, t) and keep the first of each ray
        srt = np.lexsort((t, ri))
        ri, tj, t = ri[srt], tj[srt], t[srt]
        keep = np.concatenate([[True], ri[1:] != ri[:-1]])
        dist[ri[keep]] = t[keep]
        which[ri[keep]] = tj[keep]
    return dist, which


def cast_analytic(
    world: World, origins: np.ndarray, dirs: np.ndarray, t_min: float, t_max: float
) -> Hits:
    """The former caster (see the module docstring), same interface as :func:`cast`."""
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
