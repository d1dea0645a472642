"""Front camera: a small vectorised ray-cast renderer of the same world the lidar sees.

Pixel ``(u, v)`` (u right, v down, centre ``(W/2, H/2)``) looks along
``(1, -(u - W/2) / f, -(v - H/2) / f)`` in ``camera_link`` (x forward, y left, z up), with
``f = (W / 2) / tan(hfov / 2)``. Ground pixels take their terrain class's colour (or the rock /
branch colour) with texture, sun shading and a gloss highlight on wet or icy classes; trunks are
dark bark cylinders; the sky is a gradient; distance fog; sensor noise. Night windows dim the
scene to a noisy near-black frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from forestdata.simulator import raycast
from forestdata.simulator import terrain as T
from forestdata.simulator.rig import CAMERA, sensor_pose
from forestdata.simulator.robot import Trajectory
from forestdata.simulator.world import World

CAMERA_RATE = 15.0  # Hz


@dataclass(frozen=True)
class CameraSettings:
    width: int = 128
    height: int = 96
    hfov_deg: float = 70.0
    max_range: float = 40.0  # m, beyond it: fog colour
    noise: float = 0.012  # std of pixel noise (intensity in [0, 1])
    jpeg_quality: int = 85


@functools.lru_cache(maxsize=8)
def pixel_rays(settings: CameraSettings) -> np.ndarray:
    """(H, W, 3) unit ray directions in camera_link (cached per settings: read-only)."""
    w, h = settings.width, settings.height
    f = (w / 2) / np.tan(np.radians(settings.hfov_deg) / 2)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([np.ones_like(u), -(u - w / 2) / f, -(v - h / 2) / f], axis=-1)
    rays = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rays.flags.writeable = False
    return rays


def render(
    world: World,
    traj: Trajectory,
    t: float,
    rng: np.random.Generator,
    settings: CameraSettings,
    night: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Render the frame at trajectory time ``t`` (s).

    Returns the RGB image (H, W, 3) uint8 and the per-pixel material (H, W) int16: terrain
    class index, 10 + obstacle (rock / branch), 20 trunk, -1 sky.
    """
    site = world.site
    bp, br = traj.interp(np.array([t]))
    cp, cr = sensor_pose(bp, br, CAMERA)
    rays_c = pixel_rays(settings).reshape(-1, 3)
    dirs = rays_c @ cr[0].T
    orig = np.repeat(cp, len(dirs), axis=0)
    hits = raycast.cast(world, orig, dirs, 0.05, settings.max_range)

    sun_el, sun_az = np.radians(site.sun_elevation_deg), np.radians(site.sun_azimuth_deg)
    sun = np.array(
        [np.cos(sun_el) * np.cos(sun_az), np.cos(sun_el) * np.sin(sun_az), np.sin(sun_el)]
    )
    horizon = np.array([0.78, 0.82, 0.86], dtype=np.float32)
    zenith = np.array([0.32, 0.48, 0.78], dtype=np.float32)
    # the image as rows R, G, B of one value per pixel (3, H * W): numpy broadcasts a per-pixel
    # factor over long rows far faster than over rows of 3
    elev = np.clip(dirs[:, 2], 0, 1)
    img = np.empty((3, len(dirs)), dtype=np.float32)
    for c in range(3):
        img[c] = horizon[c] * (1 - elev) + zenith[c] * elev  # sky
    mat = np.full(len(dirs), -1, dtype=np.int16)

    g = np.flatnonzero(hits.kind == raycast.GROUND)
    if len(g):
        px, py = hits.points[g, 0], hits.points[g, 1]
        cell = world.cell_index(px, py)
        cls = world.terrain.ravel()[cell]
        ob = world.obstacle.ravel()[cell]
        mat[g] = np.where(ob > 0, 10 + ob, cls)
        base = np.where(ob > 0, T.OBSTACLE_COLOR.T[:, ob], T.COLOR.T[:, cls])  # (3, G)
        tex = world.texture.ravel()[cell]
        fine = np.sin(px * 37.0) * np.sin(py * 41.0)  # sub-cell grain
        contrast = np.where(ob > 0, 0.3, T.TEXTURE[cls])
        albedo = base * (1.0 + contrast * (0.8 * tex + 0.2 * fine))
        # normal n = (-dh/dx, -dh/dy, 1) / norm (World.normal_at), per component
        gx, gy = world.grad_x.ravel()[cell], world.grad_y.ravel()[cell]
        inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        n_sun = (sun[2] - gx * sun[0] - gy * sun[1]) * inv  # n . sun
        dx, dy, dz = dirs[g, 0], dirs[g, 1], dirs[g, 2]
        n_dir = (dz - gx * dx - gy * dy) * inv  # n . d
        lambert = np.clip(n_sun, 0, 1)
        # the reflected ray d - 2 (n . d) n, dotted with the sun
        refl_sun = dx * sun[0] + dy * sun[1] + dz * sun[2] - 2 * n_dir * n_sun
        spec = np.clip(refl_sun, 0, 1) ** 20 * np.where(ob > 0, 0.0, T.GLOSS[cls])
        shade = 0.35 + 0.65 * lambert
        img[:, g] = albedo * shade + 0.6 * spec
    tk = np.flatnonzero(hits.kind == raycast.TRUNK)
    if len(tk):
        mat[tk] = 20
        c = world.trunks[hits.trunk[tk], :2]
        radial = hits.points[tk, :2] - c
        radial /= np.hypot(radial[:, 0], radial[:, 1])[:, None]
        lambert = np.clip(radial @ sun[:2] / max(np.linalg.norm(sun[:2]), 1e-6), 0, 1)
        ang = np.arctan2(radial[:, 1], radial[:, 0])
        bark = 1.0 + 0.25 * np.sin(ang * 23.0 + hits.trunk[tk]) * np.sin(hits.points[tk, 2] * 3.0)
        img[:, tk] = T.TRUNK_COLOR[:, None] * (bark * (0.4 + 0.6 * lambert))
    hit = hits.kind != raycast.NO_HIT
    fog = np.zeros(len(dirs), dtype=np.float32)
    fog[hit] = 0.8 * (1.0 - np.exp(-hits.distance[hit] / 45.0))
    img = img * (1 - fog) + horizon[:, None] * fog
    img = img * site.brightness
    if night:
        img = img * 0.04
    img = img + rng.normal(0, settings.noise * (3.0 if night else 1.0), (len(dirs), 3)).T
    rgb = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)  # (3, H * W)
    out = np.ascontiguousarray(rgb.T).reshape(settings.height, settings.width, 3)
    return out, mat.reshape(settings.height, settings.width)


def encode_jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    """JPEG bytes of an RGB uint8 image."""
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
