"""Velodyne HDL-32E model: ray-cast scans with real firing timing, and the raw packet format.

Timing (HDL-32E manual, as velodyne-decoder implements it): one firing column of the 32 lasers
every ``FIRING_CYCLE`` = 46.08 us, laser ``j`` of a column fires ``j * 1.152 us`` after the
column's first laser; 12 columns per packet, 181 packets per scan at 10 Hz (600 rpm).
Each laser fires at its own time from the pose the robot has at that time: the points of a
scan carry the real motion distortion.

Azimuth: 0 along the sensor's +x, increasing clockwise seen from above (a direction
``(cos(el) cos(az), -cos(el) sin(az), sin(el))`` in the sensor frame), as the sensor spins.
Each laser's range is measured from its own origin, ``VERT_OFFSET`` above the sensor origin
(the default HDL-32E calibration of velodyne-decoder 3.1, which it applies when decoding), so
packets decode to the cast points.

Packet (1206 bytes, little endian): 12 blocks of (uint16 flag 0xEEFF, uint16 azimuth in
0.01 deg, 32 x (uint16 distance in 2 mm, uint8 intensity)), then uint32 timestamp (us past the
hour of the packet's first firing), then the factory bytes 0x37 (strongest return) and 0x21
(HDL-32E). A distance of 0 is "no return".
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from forestdata.simulator import raycast
from forestdata.simulator import terrain as T
from forestdata.simulator.rig import VELODYNE, sensor_pose
from forestdata.simulator.robot import Trajectory
from forestdata.simulator.world import World

#: Elevation (deg) of laser ``j`` (its position in a firing column), HDL-32E.
ELEVATION_DEG = np.array(
    [-30.67, -9.33, -29.33, -8.00, -28.00, -6.67, -26.67, -5.33, -25.33, -4.00, -24.00, -2.67,
     -22.67, -1.33, -21.33, 0.00, -20.00, 1.33, -18.67, 2.67, -17.33, 4.00, -16.00, 5.33,
     -14.67, 6.67, -13.33, 8.00, -12.00, 9.33, -10.67, 10.67]
)  # fmt: skip
#: Vertical offset (m) of each laser's origin along the sensor's z axis (the default HDL-32E
#: calibration of velodyne-decoder, which it applies when decoding).
VERT_OFFSET = np.array(
    [0.01717, 0.00476, 0.01627, 0.00407, 0.0154, 0.00338, 0.01454, 0.0027, 0.01371, 0.00202,
     0.01289, 0.00135, 0.01209, 0.00067, 0.01131, 0.0, 0.01054, -0.00067, 0.00978, -0.00135,
     0.00904, -0.00202, 0.0083, -0.0027, 0.00758, -0.00338, 0.00686, -0.00407, 0.00615,
     -0.00476, 0.00545, -0.00545]
)  # fmt: skip
#: Ring number (0 = lowest beam) of each laser, as velodyne drivers number them.
RING = np.argsort(np.argsort(ELEVATION_DEG)).astype(np.uint16)
N_LASERS = 32
FIRING_CYCLE = 46.08e-6  # s per column
SINGLE_FIRING = 1.152e-6  # s between lasers of a column
BLOCKS_PER_PACKET = 12
PACKETS_PER_SCAN = 181
FIRINGS_PER_SCAN = BLOCKS_PER_PACKET * PACKETS_PER_SCAN
ROTATION_HZ = 10.0
DEG_PER_S = 360.0 * ROTATION_HZ
DISTANCE_RESOLUTION = 0.002  # m
PACKET_SIZE = 1206
SCAN_PERIOD = FIRINGS_PER_SCAN * FIRING_CYCLE  # 0.10008 s
RETURN_MODE_STRONGEST = 0x37
MODEL_HDL32E = 0x21

_BLOCK = np.dtype(
    [("flag", "<u2"), ("azimuth", "<u2"), ("data", [("distance", "<u2"), ("intensity", "u1")], 32)]
)
PACKET_DTYPE = np.dtype(
    [("blocks", _BLOCK, 12), ("timestamp", "<u4"), ("return_mode", "u1"), ("model", "u1")]
)
assert PACKET_DTYPE.itemsize == PACKET_SIZE


@dataclass(frozen=True)
class LidarSettings:
    """Noise and resolution of the simulated lidar.

    ``column_step`` > 1 casts only every ``column_step``-th firing column (the others report no
    return): a cheaper, lower-resolution sensor for quick tests; the packet format is unchanged.
    """

    range_noise: float = 0.012  # m, std
    dropout: float = 0.01  # probability of a missing return
    min_range: float = 1.0  # m
    max_range: float = 70.0  # m
    column_step: int = 1
    intensity_noise: float = 0.08  # relative std


@dataclass
class LidarScan:
    """One turn: ``FIRINGS_PER_SCAN`` columns x 32 lasers.

    ``t_firing`` (F,) absolute column times (s, the time base of the trajectory plus
    ``time_offset``), ``azimuth`` (F,) uint16 block azimuth (0.01 deg), ``distance`` (F, 32) m
    (0 = no return, multiples of 2 mm), ``intensity`` (F, 32) uint8, ``t_rel`` (F, 32) s of each
    firing relative to the scan start ``t_firing[0]``, ``material`` (F, 32) int: terrain class
    index, or 10 + obstacle (rock/branch), or 20 for trunks, -1 for no return.
    """

    t_firing: np.ndarray
    azimuth: np.ndarray
    distance: np.ndarray
    intensity: np.ndarray
    t_rel: np.ndarray
    material: np.ndarray

    @property
    def stamp(self) -> float:
        return float(self.t_firing[0])

    def directions(self) -> np.ndarray:
        """(F, 32, 3) unit directions in the sensor frame of each firing."""
        return firing_directions(self.azimuth)

    def points(self) -> dict[str, np.ndarray]:
        """The returns as a point list in the sensor frame at each firing's time: x, y, z
        (float32), intensity (float32), ring (uint16), time (float32, s after ``stamp``)."""
        valid = self.distance > 0
        xyz = firing_offsets(self.azimuth) + self.directions() * self.distance[..., None]
        ring = np.broadcast_to(RING, self.distance.shape)
        return {
            "x": xyz[..., 0][valid].astype(np.float32),
            "y": xyz[..., 1][valid].astype(np.float32),
            "z": xyz[..., 2][valid].astype(np.float32),
            "intensity": self.intensity[valid].astype(np.float32),
            "ring": ring[valid].astype(np.uint16),
            "time": self.t_rel[valid].astype(np.float32),
        }


def firing_directions(azimuth_centideg: np.ndarray) -> np.ndarray:
    """Unit directions (F, 32, 3) of the lasers of columns with block azimuths (F,) in 0.01 deg.

    Laser ``j`` is fired ``j * SINGLE_FIRING`` after the block azimuth was read; the sensor has
    turned ``DEG_PER_S * j * SINGLE_FIRING`` degrees by then (as the decoder interpolates)."""
    # cos / sin of (block azimuth + laser delay) by the angle-addition formulas: F + 32 angles
    # instead of F x 32
    col = np.radians(np.asarray(azimuth_centideg, dtype=np.float64) / 100.0)[:, None]
    lag = np.radians(DEG_PER_S * SINGLE_FIRING * np.arange(N_LASERS))[None, :]
    cos_col, sin_col, cos_lag, sin_lag = np.cos(col), np.sin(col), np.cos(lag), np.sin(lag)
    el = np.radians(ELEVATION_DEG)[None, :]
    ce = np.cos(el)
    out = np.empty((len(col), N_LASERS, 3))
    out[..., 0] = ce * (cos_col * cos_lag - sin_col * sin_lag)  # ce cos(az)
    out[..., 1] = -ce * (sin_col * cos_lag + cos_col * sin_lag)  # -ce sin(az)
    out[..., 2] = np.sin(el)
    return out


def firing_offsets(azimuth_centideg: np.ndarray) -> np.ndarray:
    """Origins (F, 32, 3) of the lasers' ranges in the sensor frame (see ``VERT_OFFSET``)."""
    off = np.zeros((len(azimuth_centideg), N_LASERS, 3))
    off[..., 2] = VERT_OFFSET[None, :]
    return off


_GROUND_LOOKS: dict[int, tuple[weakref.ref, np.ndarray, np.ndarray]] = {}


def ground_looks(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Per grid cell (flat, ``World.cell_index``): the material a return from the ground there
    reports (int16: terrain class, or 10 + obstacle) and its reflectivity before the incidence
    term (float32: the class's or the obstacle's, times ``1 + 0.3 texture``). Built once per
    world and cached per process while the world lives."""
    key = id(world)
    cached = _GROUND_LOOKS.get(key)
    if cached is not None and cached[0]() is world:
        return cached[1], cached[2]
    cls, ob = world.terrain.ravel(), world.obstacle.ravel()
    material = np.where(ob > 0, 10 + ob.astype(np.int16), cls).astype(np.int16)
    reflectivity = np.where(ob > 0, T.OBSTACLE_REFLECTIVITY[ob], T.REFLECTIVITY[cls]) * (
        1.0 + 0.3 * world.texture.ravel()
    )
    ref = weakref.ref(world, lambda _, key=key: _GROUND_LOOKS.pop(key, None))
    _GROUND_LOOKS[key] = (ref, material, reflectivity)
    return material, reflectivity


def cast_scan(
    world: World,
    traj: Trajectory,
    scan_index: int,
    rng: np.random.Generator,
    settings: LidarSettings,
    azimuth0_deg: float = 0.0,
) -> LidarScan:
    """Cast scan number ``scan_index`` (firings continue from scan to scan without gaps; scan 0
    starts at trajectory time 0 with azimuth ``azimuth0_deg``)."""
    n0 = scan_index * FIRINGS_PER_SCAN
    f = np.arange(n0, n0 + FIRINGS_PER_SCAN)
    t_firing = f * FIRING_CYCLE
    az_q = (
        np.round(((azimuth0_deg + DEG_PER_S * t_firing) % 360.0) * 100.0).astype(np.int64) % 36000
    )
    azimuth = az_q.astype(np.uint16)
    t_rel = (t_firing - t_firing[0])[:, None] + SINGLE_FIRING * np.arange(N_LASERS)[None, :]
    distance = np.zeros((FIRINGS_PER_SCAN, N_LASERS))
    intensity = np.zeros((FIRINGS_PER_SCAN, N_LASERS), dtype=np.uint8)
    material = np.full((FIRINGS_PER_SCAN, N_LASERS), -1, dtype=np.int16)

    cols = np.arange(0, FIRINGS_PER_SCAN, max(1, settings.column_step))
    dirs_s = firing_directions(azimuth[cols])  # (C, 32, 3) sensor frame
    base_p, base_r = traj.interp(t_firing[cols])
    sp, sr = sensor_pose(base_p, base_r, VELODYNE)  # (C, 3), (C, 3, 3) sensor -> world
    # row vectors times (sr^T; sp): world directions, and laser origins (0, 0, VERT_OFFSET, 1)
    # in homogeneous sensor coordinates (batched matmuls: far cheaper than broadcasting)
    to_world = np.concatenate([sr.transpose(0, 2, 1), sp[:, None, :]], axis=1)  # (C, 4, 3)
    dirs_w = np.matmul(dirs_s, to_world[:, :3]).reshape(-1, 3)
    offsets = np.zeros((N_LASERS, 4))
    offsets[:, 2], offsets[:, 3] = VERT_OFFSET, 1.0
    orig_w = np.matmul(offsets, to_world).reshape(-1, 3)
    hits = raycast.cast(world, orig_w, dirs_w, settings.min_range, settings.max_range)

    dist = hits.distance.copy()
    ok = np.isfinite(dist)
    ok &= rng.random(len(dist)) >= settings.dropout
    mat = np.full(len(dist), -1, dtype=np.int16)
    refl = np.zeros(len(dist), dtype=np.float32)
    cos_inc = np.ones(len(dist), dtype=np.float32)
    g = np.flatnonzero(ok & (hits.kind == raycast.GROUND))
    if len(g):
        px, py = hits.points[g, 0], hits.points[g, 1]
        cell = world.cell_index(px, py)
        cell_material, cell_reflectivity = ground_looks(world)
        mat[g] = cell_material[cell]
        refl[g] = cell_reflectivity[cell]
        # |normal . direction| with the normal (-dh/dx, -dh/dy, 1) / norm of World.normal_at
        gx, gy = world.grad_x.ravel()[cell], world.grad_y.ravel()[cell]
        dx, dy, dz = dirs_w[g, 0], dirs_w[g, 1], dirs_w[g, 2]
        cos_inc[g] = np.abs(dz - gx * dx - gy * dy) / np.sqrt(gx * gx + gy * gy + 1.0)
    tk = np.flatnonzero(ok & (hits.kind == raycast.TRUNK))
    if len(tk):
        mat[tk] = 20
        refl[tk] = T.TRUNK_REFLECTIVITY
        # |radial . direction| in the horizontal plane (radial: unit, from the trunk's axis)
        rx = hits.points[tk, 0] - world.trunks[hits.trunk[tk], 0]
        ry = hits.points[tk, 1] - world.trunks[hits.trunk[tk], 1]
        cos_inc[tk] = np.abs(rx * dirs_w[tk, 0] + ry * dirs_w[tk, 1]) / np.hypot(rx, ry)
    noisy = (
        dist + rng.normal(0.0, settings.range_noise, len(dist)) if settings.range_noise else dist
    )
    ok &= (noisy > settings.min_range) & (noisy < settings.max_range)
    inten = (
        refl * (0.35 + 0.65 * cos_inc) * (1.0 + rng.normal(0, settings.intensity_noise, len(dist)))
    )
    q = np.where(ok, np.round(np.where(ok, noisy, 0) / DISTANCE_RESOLUTION), 0)
    distance[cols] = (q * DISTANCE_RESOLUTION).reshape(len(cols), N_LASERS)
    intensity[cols] = (
        np.where(ok, np.clip(np.round(inten), 1, 255), 0)
        .astype(np.uint8)
        .reshape(len(cols), N_LASERS)
    )
    material[cols] = np.where(ok, mat, -1).reshape(len(cols), N_LASERS)
    return LidarScan(t_firing, azimuth, distance, intensity, t_rel, material)


def encode_packets(scan: LidarScan, time_offset: float) -> list[tuple[float, bytes]]:
    """The scan as ``PACKETS_PER_SCAN`` raw HDL-32E packets: ``(stamp, data)`` with ``stamp``
    the absolute time (s, ``time_offset`` + trajectory time) of the packet's first firing."""
    pk = np.zeros(PACKETS_PER_SCAN, dtype=PACKET_DTYPE)
    blocks = pk["blocks"]
    blocks["flag"] = 0xEEFF
    blocks["azimuth"] = scan.azimuth.reshape(PACKETS_PER_SCAN, BLOCKS_PER_PACKET)
    blocks["data"]["distance"] = (
        np.round(scan.distance / DISTANCE_RESOLUTION)
        .astype(np.uint16)
        .reshape(PACKETS_PER_SCAN, BLOCKS_PER_PACKET, N_LASERS)
    )
    blocks["data"]["intensity"] = scan.intensity.reshape(
        PACKETS_PER_SCAN, BLOCKS_PER_PACKET, N_LASERS
    )
    stamps = time_offset + scan.t_firing[::BLOCKS_PER_PACKET]
    pk["timestamp"] = np.round(np.mod(stamps, 3600.0) * 1e6).astype(np.uint64) % (3600 * 10**6)
    pk["return_mode"] = RETURN_MODE_STRONGEST
    pk["model"] = MODEL_HDL32E
    raw = pk.tobytes()
    return [
        (float(stamps[i]), raw[i * PACKET_SIZE : (i + 1) * PACKET_SIZE])
        for i in range(PACKETS_PER_SCAN)
    ]


def decode_packets(packets: list[tuple[float, bytes]]) -> np.ndarray:
    """Decode packets back to (x, y, z, intensity) without velodyne-decoder (for checks):
    returns (N, 4) float64 in the sensor frame."""
    pk = np.frombuffer(b"".join(p for _, p in packets), dtype=PACKET_DTYPE)
    az = pk["blocks"]["azimuth"].reshape(-1)
    dist = pk["blocks"]["data"]["distance"].reshape(-1, N_LASERS) * DISTANCE_RESOLUTION
    inten = pk["blocks"]["data"]["intensity"].reshape(-1, N_LASERS).astype(float)
    azf = az.astype(float)
    xyz = firing_offsets(azf) + firing_directions(azf) * dist[..., None]
    v = dist > 0
    return np.concatenate([xyz[v], inten[v][:, None]], axis=1)
