"""The simulated forest of one site: heightfield, terrain patches, trunks, rocks and branches.

World frame ``world``: x east, y north, z up (gravity along -z), origin at the site's south-west
corner at height 0. The world is a pure function of the site preset (its ``world_seed``), so every
trajectory of a site drives through the same forest.

Grids are indexed ``[row, col] = [iy, ix]`` with cell centres at ``(ix + 0.5) * res``,
``(iy + 0.5) * res``; height is interpolated bilinearly between cell centres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from forestdata.simulator import terrain as T
from scipy import ndimage

from forestdata.errors import InputError
from forestdata.settings import Invalid, bounded, build, check_names, load_mapping, reported

SITES_PACKAGE = "forestdata.simulator"


# The driver's behaviours (``driver.TeleopDriver``), which a site may weight
BEHAVIOURS = ("cruise", "curve", "turn_in_place", "stop", "reverse")
BEHAVIOUR_P = (0.45, 0.25, 0.12, 0.12, 0.06)  # default probabilities of drawing each


def behaviour_probabilities(weights: dict[str, float]) -> tuple[float, ...]:
    """Probabilities of drawing each of ``BEHAVIOURS``: ``BEHAVIOUR_P`` with the weights a
    site names (its ``behaviour_weights``) in place of the defaults, normalised to sum 1.
    No weights: ``BEHAVIOUR_P`` itself (so a site without them drives exactly as before)."""
    if not weights:
        return BEHAVIOUR_P
    raw = [float(weights.get(b, p)) for b, p in zip(BEHAVIOURS, BEHAVIOUR_P, strict=True)]
    total = sum(raw)
    if total <= 0:
        raise ValueError(f"behaviour weights sum to {total}, need > 0")
    return tuple(w / total for w in raw)


@dataclass(frozen=True)
class SiteConfig:
    """A site preset (one YAML file under ``simulator/sites/``), loaded by
    ``forestdata.settings`` (the loader of profiles and model configs too): each value converted
    to its field's type and checked against the range next to its default.

    Lengths in metres, angles in degrees, densities per hectare. A ``[min, max]`` pair is a
    range that values are drawn from uniformly.
    """

    name: str
    description: str = ""
    world_seed: int = 0
    size_m: float = bounded(60.0, gt=0)  # the site is a square of this side
    resolution_m: float = bounded(0.1, gt=0)  # heightfield cell size
    # Terrain shape: a tilted plane (the site's overall incline) plus hills plus fine roughness.
    incline_deg: float = bounded(0.0, ge=0, lt=90)
    incline_direction_deg: float = 0.0  # direction of steepest ascent, counter-clockwise from +x
    hill_amplitude_m: float = bounded(0.5, ge=0)
    hill_wavelength_m: float = bounded(20.0, gt=0)
    roughness_m: float = bounded(0.01, ge=0)  # std of the fine (0.3 m scale) ground roughness
    # Terrain classes: patches from a noisy Voronoi tessellation, or parallel stripes.
    layout: Literal["patches", "stripes"] = "patches"
    patch_size_m: float = bounded(8.0, gt=0)  # patch size, or stripe width
    # terrain class -> relative weight of its patches (``layout: patches``)
    mix: dict[str, float] = field(default_factory=lambda: {"packed_soil": 1.0})
    stripe_order: tuple[str, ...] = ()  # terrain classes of the stripes (``layout: stripes``)
    # Obstacles.
    tree_density: float = bounded(300.0, ge=0)
    trunk_radius_m: tuple[float, float] = (0.1, 0.3)
    rock_density: float = bounded(200.0, ge=0)
    rock_radius_m: tuple[float, float] = (0.08, 0.3)
    branch_density: float = bounded(150.0, ge=0)
    branch_length_m: tuple[float, float] = (0.8, 2.5)
    branch_radius_m: tuple[float, float] = (0.03, 0.07)
    # Light (camera).
    sun_elevation_deg: float = bounded(40.0, ge=0, le=90)
    sun_azimuth_deg: float = 120.0
    brightness: float = bounded(1.0, gt=0)  # factor on the rendered image
    # Defaults of a run.
    trajectories: int = bounded(4, ge=1)
    minutes: float = bounded(1.0, gt=0)  # per trajectory
    # Driver: cruise speed range (m/s), turn rate scale (rad/s).
    cruise_speed: tuple[float, float] = (0.5, 1.0)
    turn_rate: float = bounded(0.8, ge=0)
    # Driver behaviours (``driver.BEHAVIOURS``): relative weights of those named, the others
    # keeping their default weight (``driver.BEHAVIOUR_P``); empty: the defaults. And how long
    # a stop is held (s, drawn uniformly). The defaults leave existing sites' drives unchanged.
    behaviour_weights: dict[str, float] = field(default_factory=dict)
    stop_seconds: tuple[float, float] = (0.5, 2.5)

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> SiteConfig:
        """Build from a parsed YAML mapping; an unknown key, a value of the wrong type or out of
        range, an unknown terrain class or behaviour is a ``SettingsError`` (an ``InputError``)
        naming ``source``, the key path and the value."""
        site = build(cls, data, source)
        with reported(source):
            site._check_names_and_ranges()
        return site

    def _check_names_and_ranges(self) -> None:
        """Known terrain classes and behaviours, usable weights and ``[min, max]`` ranges."""
        check_names(self.mix, T.TERRAIN_NAMES, "terrain class", "mix")
        check_names(self.stripe_order, T.TERRAIN_NAMES, "terrain class", "stripe_order")
        check_names(self.behaviour_weights, BEHAVIOURS, "driver behaviour", "behaviour_weights")
        for key in ("mix", "behaviour_weights"):
            for name, weight in getattr(self, key).items():
                if not weight >= 0:
                    raise Invalid(f"{key}.{name}", f"weight must be >= 0, got {weight!r}")
        if not sum(self.mix.values()) > 0:
            raise Invalid("mix", f"weights must sum to > 0, got {self.mix!r}")
        try:
            behaviour_probabilities(self.behaviour_weights)
        except ValueError as err:
            raise Invalid(None, f"{err} (behaviour_weights: {self.behaviour_weights!r})") from None
        for key in ("trunk_radius_m", "rock_radius_m", "branch_length_m", "branch_radius_m"):
            lo, hi = getattr(self, key)
            if not 0 < lo <= hi:
                raise Invalid(key, f"must be [min, max] with 0 < min <= max, got {[lo, hi]}")
        lo, hi = self.cruise_speed
        if not 0 <= lo <= hi:
            raise Invalid(
                "cruise_speed", f"must be [min, max] with 0 <= min <= max, got {[lo, hi]}"
            )
        lo, hi = self.stop_seconds
        if not 0 < lo <= hi:
            raise Invalid("stop_seconds", f"must be [min, max] with 0 < min <= max, got {[lo, hi]}")
        if self.layout == "stripes" and not self.stripe_order:
            raise Invalid("stripe_order", "layout 'stripes' needs a 'stripe_order' list")


def site_names() -> list[str]:
    """Names of the bundled site presets."""
    folder = resources.files(SITES_PACKAGE) / "sites"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_site(name_or_path: str | Path) -> SiteConfig:
    """Load a bundled preset by name (e.g. ``maple-grove``) or a site YAML file by path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") and path.exists():
        text, source = path.read_text(), str(path)
    else:
        resource = resources.files(SITES_PACKAGE) / "sites" / f"{name_or_path}.yaml"
        if not resource.is_file():
            raise InputError(f"unknown site {name_or_path!r}; bundled sites: {site_names()}")
        text, source = resource.read_text(), str(resource)
    return SiteConfig.from_dict(load_mapping(text, source), source)


def _smooth_noise(rng: np.random.Generator, n: int, sigma_cells: float) -> np.ndarray:
    """Gaussian-filtered white noise on an ``n x n`` grid, zero mean, unit std, periodic."""
    noise = ndimage.gaussian_filter(rng.standard_normal((n, n)), sigma_cells, mode="wrap")
    return (noise - noise.mean()) / max(noise.std(), 1e-12)


@dataclass
class World:
    """The static world of one site (see the module docstring for frames and grids)."""

    site: SiteConfig
    res: float
    height: np.ndarray  # (n, n) float32, m: ground surface incl. rocks and branches
    terrain: np.ndarray  # (n, n) uint8: terrain class index
    obstacle: np.ndarray  # (n, n) uint8: NO_OBSTACLE / ROCK / BRANCH
    texture: np.ndarray  # (n, n) float32 in about [-1, 1]: visual texture of the ground
    trunks: np.ndarray  # (K, 3) float64: x, y, radius (vertical cylinders)
    trunk_height: np.ndarray  # (K,) m above the ground at the trunk
    bump: np.ndarray  # (n, n) float32, m: height of rocks and branches above the base ground
    grad_x: np.ndarray  # (n, n) float32: dh/dx of ``height`` (central differences)
    grad_y: np.ndarray  # (n, n) float32: dh/dy

    @property
    def size(self) -> float:
        return self.res * self.height.shape[0]

    # --- vectorised queries (x, y arrays in world metres) ---
    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear ground height (m) at world points; clamped at the border."""
        n = self.height.shape[0]
        gx = np.clip(np.asarray(x) / self.res - 0.5, 0.0, n - 1.001)
        gy = np.clip(np.asarray(y) / self.res - 0.5, 0.0, n - 1.001)
        ix = gx.astype(np.int32)
        iy = gy.astype(np.int32)
        fx = (gx - ix).astype(np.float32)
        fy = (gy - iy).astype(np.float32)
        flat = self.height.ravel()
        i00 = iy * n + ix
        h00 = flat[i00]
        h01 = flat[i00 + 1]
        h10 = flat[i00 + n]
        h11 = flat[i00 + n + 1]
        h0 = h00 + fx * (h01 - h00)
        h1 = h10 + fx * (h11 - h10)
        return h0 + fy * (h1 - h0)

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat index of the grid cell holding each world point (clamped)."""
        n = self.height.shape[0]
        ix = np.clip((np.asarray(x) / self.res).astype(np.int32), 0, n - 1)
        iy = np.clip((np.asarray(y) / self.res).astype(np.int32), 0, n - 1)
        return iy * n + ix

    def terrain_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain class index at world points."""
        return self.terrain.ravel()[self.cell_index(x, y)]

    def obstacle_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Obstacle material (0 none, 1 rock, 2 branch) at world points."""
        return self.obstacle.ravel()[self.cell_index(x, y)]

    def normal_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Unit surface normals (..., 3) from the height gradient of the cell at each point."""
        i = self.cell_index(x, y)
        gx = self.grad_x.ravel()[i]
        gy = self.grad_y.ravel()[i]
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)

    def trunks_near(self, x: float, y: float, radius: float) -> np.ndarray:
        """Indices of trunks whose centre is within ``radius`` of (x, y)."""
        d2 = (self.trunks[:, 0] - x) ** 2 + (self.trunks[:, 1] - y) ** 2
        return np.flatnonzero(d2 < radius**2)


_WORLDS: dict[str, World] = {}


def build_world(site: SiteConfig) -> World:
    """Generate the site's world from its preset (deterministic in ``site.world_seed``).

    Worlds are cached per process (by the preset's full content)."""
    key = repr(site)
    if key not in _WORLDS:
        if len(_WORLDS) >= 4:
            _WORLDS.pop(next(iter(_WORLDS)))
        _WORLDS[key] = _build_world(site)
    return _WORLDS[key]


def _build_world(site: SiteConfig) -> World:
    """The world of ``site`` on its grid (frames and grids: the module docstring; arrays
    ``[iy, ix]``), drawn from the site's own random stream in a fixed order: ground, terrain
    classes, rocks, branches, trunks, texture."""
    rng = np.random.default_rng([site.world_seed, 7031])
    res = site.resolution_m
    n = int(round(site.size_m / res))
    c = (np.arange(n) + 0.5) * res  # cell centres (m)
    xx, yy = np.meshgrid(c, c)  # [iy, ix]
    base = _base_ground(site, rng, xx, yy)
    terrain = _terrain_classes(site, rng, xx, yy)
    bump = np.zeros((n, n), dtype=np.float32)  # m above the base ground
    obstacle = np.zeros((n, n), dtype=np.uint8)  # NO_OBSTACLE / ROCK / BRANCH
    _add_rocks(site, rng, c, bump, obstacle)
    _add_branches(site, rng, c, bump, obstacle)
    trunk_arr = _trunks(site, rng)
    trunk_height = rng.uniform(8.0, 20.0, size=len(trunk_arr))
    texture = 0.6 * _smooth_noise(rng, n, 0.6) + 0.4 * _smooth_noise(rng, n, 3.0)
    height = (base + bump).astype(np.float32)
    grad_y, grad_x = np.gradient(height, res)
    return World(
        site=site,
        res=res,
        height=height,
        terrain=terrain,
        obstacle=obstacle,
        texture=np.clip(texture / 2.0, -1, 1).astype(np.float32),
        trunks=trunk_arr,
        trunk_height=trunk_height,
        bump=bump,
        grad_x=grad_x.astype(np.float32),
        grad_y=grad_y.astype(np.float32),
    )


def _area_ha(site: SiteConfig) -> float:
    return (site.size_m / 100.0) ** 2


def _base_ground(
    site: SiteConfig, rng: np.random.Generator, xx: np.ndarray, yy: np.ndarray
) -> np.ndarray:
    """Ground height (m) at the cell centres ``xx, yy`` (m) before rocks and branches: the
    incline, hills and fine roughness."""
    n = len(xx)
    a = np.radians(site.incline_direction_deg)
    base = np.tan(np.radians(site.incline_deg)) * (xx * np.cos(a) + yy * np.sin(a))
    # Hills: noise on a coarse grid (cheap for large sigma), upsampled bilinearly.
    coarse = max(8, int(site.size_m / 1.0))
    hills = _smooth_noise(rng, coarse, site.hill_wavelength_m / 1.0 / 4.0)
    hills = ndimage.zoom(hills, n / coarse, order=1, mode="grid-wrap", grid_mode=True)[:n, :n]
    base = base + site.hill_amplitude_m * hills
    return base + site.roughness_m * _smooth_noise(rng, n, 0.3 / site.resolution_m / 2)


def _terrain_classes(
    site: SiteConfig, rng: np.random.Generator, xx: np.ndarray, yy: np.ndarray
) -> np.ndarray:
    """Terrain class index (uint8) of each cell: patches with warped borders, as stripes
    across the incline direction (``layout: stripes``) or as Voronoi cells of random seeds
    drawn with the site's ``mix`` weights."""
    n, res = len(xx), site.resolution_m
    names = list(site.mix)
    weights = np.array([site.mix[k] for k in names], dtype=float)
    weights = weights / weights.sum()
    wx = 0.35 * site.patch_size_m * _smooth_noise(rng, n, site.patch_size_m / res / 3)
    wy = 0.35 * site.patch_size_m * _smooth_noise(rng, n, site.patch_size_m / res / 3)
    if site.layout == "stripes":
        a = np.radians(site.incline_direction_deg)
        order = [T.terrain_index(k) for k in site.stripe_order]
        u = (xx + wx * 0.5) * np.cos(a) + (yy + wy * 0.5) * np.sin(a)
        stripe = np.floor(u / site.patch_size_m).astype(int) % len(order)
        return np.asarray(order, dtype=np.uint8)[stripe]
    from scipy.spatial import cKDTree

    n_seeds = max(4, int((site.size_m / site.patch_size_m) ** 2 * 1.3))
    seeds = rng.uniform(0, site.size_m, size=(n_seeds, 2))
    labels = rng.choice([T.terrain_index(k) for k in names], size=n_seeds, p=weights)
    pts = np.stack([(xx + wx).ravel(), (yy + wy).ravel()], axis=1)
    _, nearest = cKDTree(seeds).query(pts, workers=1)
    return labels[nearest].reshape(n, n).astype(np.uint8)


def _box(c: np.ndarray, cx: float, cy: float, ext: float, res: float) -> tuple[slice, slice]:
    """The rows and columns of the cells (centres ``c``, m) within ``ext`` m of (cx, cy)."""
    n = len(c)
    i0, i1 = max(0, int((cy - ext) / res)), min(n, int((cy + ext) / res) + 2)
    j0, j1 = max(0, int((cx - ext) / res)), min(n, int((cx + ext) / res) + 2)
    return slice(i0, i1), slice(j0, j1)


def _raise(bump: np.ndarray, obstacle: np.ndarray, box, hh: np.ndarray, cls: int) -> None:
    """Raise ``bump`` (m) to the obstacle's height ``hh`` over ``box``; mark ``cls`` where the
    obstacle is above 5 mm."""
    sub = bump[box]
    obstacle[box][hh > 0.005] = cls
    np.maximum(sub, hh, out=sub)


def _add_rocks(site: SiteConfig, rng: np.random.Generator, c: np.ndarray, bump, obstacle) -> None:
    """Rocks: half-ellipsoid bumps (height 0.4-0.8 of their radius) at random places."""
    res = site.resolution_m
    for _ in range(rng.poisson(site.rock_density * _area_ha(site))):
        cx, cy = rng.uniform(0, site.size_m, 2)
        r = rng.uniform(*site.rock_radius_m)
        h = r * rng.uniform(0.4, 0.8)
        rows, cols = box = _box(c, cx, cy, r, res)
        dx = (c[cols][None, :] - cx) / r
        dy = (c[rows][:, None] - cy) / r
        q = 1.0 - dx**2 - dy**2
        hh = np.where(q > 0, h * np.sqrt(np.clip(q, 0, 1)), 0.0).astype(np.float32)
        _raise(bump, obstacle, box, hh, T.ROCK)


def _add_branches(
    site: SiteConfig, rng: np.random.Generator, c: np.ndarray, bump, obstacle
) -> None:
    """Fallen branches: cylinders lying on the ground (ridges) at random places and headings."""
    res = site.resolution_m
    for _ in range(rng.poisson(site.branch_density * _area_ha(site))):
        cx, cy = rng.uniform(0, site.size_m, 2)
        length = rng.uniform(*site.branch_length_m)
        r = rng.uniform(*site.branch_radius_m)
        ang = rng.uniform(0, np.pi)
        ux, uy = np.cos(ang), np.sin(ang)
        rows, cols = box = _box(c, cx, cy, length / 2 + r, res)
        px = c[cols][None, :] - cx
        py = c[rows][:, None] - cy
        along = np.clip(px * ux + py * uy, -length / 2, length / 2)
        d = np.hypot(px - along * ux, py - along * uy)
        # a cylinder lying on the ground, widened to at least one cell so it is resolved
        rr = max(r, 0.6 * res)
        q = 1.0 - (d / rr) ** 2
        hh = np.where(q > 0, r + r * np.sqrt(np.clip(q, 0, 1)), 0.0).astype(np.float32)
        _raise(bump, obstacle, box, hh, T.BRANCH)


def _trunks(site: SiteConfig, rng: np.random.Generator) -> np.ndarray:
    """Trunks ``(x m, y m, radius m)``, shape (K, 3): a Poisson disc-ish process (a candidate
    closer than 1.2 m, bark to bark, to an earlier trunk is rejected)."""
    n_trees = rng.poisson(site.tree_density * _area_ha(site))
    trunks: list[tuple[float, float, float]] = []
    for _ in range(n_trees * 3):
        if len(trunks) >= n_trees:
            break
        x, y = rng.uniform(0, site.size_m, 2)
        r = rng.uniform(*site.trunk_radius_m)
        if trunks:
            arr = np.asarray(trunks)
            if np.min(np.hypot(arr[:, 0] - x, arr[:, 1] - y) - arr[:, 2]) < r + 1.2:
                continue
        trunks.append((x, y, r))
    return np.asarray(trunks, dtype=np.float64).reshape(-1, 3)
