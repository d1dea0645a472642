"""``forestdata map``: an episode's registered lidar map as a point cloud file (Open3D).

The scans are read again from the source bags and placed with the episode's poses
(``pose.position`` / ``pose.orientation`` at the 0.1 s grid), interpolated on SE(3) at each
point's own time: the map is deskewed by construction. Points are in the episode's
gravity-aligned map frame; the cloud is voxel-downsampled.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagError, BagSet
from forestdata.conversion.decoders import make_decoder
from forestdata.conversion.odometry import _open3d
from forestdata.conversion.profile import load_profile

from forestdata.geometry import interpolate_poses, transform_from_quat
from forestdata.schema import DT


def export_map(
    root: Path,
    episode: int,
    out: Path,
    bag_dir: Path | None = None,
    voxel: float = 0.1,
    profile: str | None = None,
    progress: bool = False,
) -> int:
    """Write the map of the trajectory of LeRobot episode ``episode`` of dataset ``root`` (all
    its parts, see ``forestdata.dataset.MAX_EPISODE_FRAMES``) to ``out``; returns its size.
    ``progress``: a tqdm bar on stderr over the scans (shown after 2 s)."""
    import pyarrow.parquet as pq
    from tqdm import tqdm

    from forestdata.dataset import read_episode_meta

    o3d = _open3d()
    meta = read_episode_meta(root)
    eps = [e for e in meta["episodes"] if e["episode_index"] == episode]
    if not eps:
        raise BagError(f"{root}: no episode {episode}")
    ep = eps[0]
    parts = [e["episode_index"] for e in meta["episodes"] if e["trajectory"] == ep["trajectory"]]
    settings = ep["settings"]
    paths = [Path(p) for p in settings["source_paths"]]  # relative to the conversion's BAG_DIR
    if bag_dir is not None:
        paths = [Path(bag_dir) / p.name for p in paths]
    elif not all(p.is_absolute() for p in paths):
        raise BagError(
            f"{root}: episode {episode}'s bags are recorded by name ({', '.join(map(str, paths))}):"
            " pass --bag-dir, the folder of the source bags"
        )
    prof = load_profile(profile or ep["profile"] or "simulator")
    cols = ["index", "pose.position", "pose.orientation"]
    table = pq.read_table(
        Path(root) / "data", columns=cols, filters=[("episode_index", "in", parts)]
    )
    order = np.argsort(table.column("index").to_numpy())  # parts are written in order
    pos = np.stack(table.column("pose.position").to_numpy(zero_copy_only=False))[order]
    quat = np.stack(table.column("pose.orientation").to_numpy(zero_copy_only=False))[order]
    grid = ep["quality"].get("grid_start", None)
    T_map_base = transform_from_quat(quat, pos)
    T_base_lidar = np.asarray(settings["T_base_lidar"])
    grid_t = float(settings.get("grid_start", grid or 0.0)) + DT * np.arange(len(pos))
    with BagSet(paths, settings.get("assume_serialization")) as bag:
        topic = settings["roles"]["lidar"]
        decoder = make_decoder(bag, topic, prof.lidar)
        scans = tqdm(
            bag.messages({"lidar": topic}),
            total=bag.count(topic),
            desc="placing scans",
            unit="scan",
            leave=False,
            delay=2.0,
            disable=not progress,
        )
        clouds = _placed_scans(scans, decoder, grid_t, T_map_base, T_base_lidar, voxel, o3d)
    if not clouds:
        raise BagError(f"{paths}: no lidar scan inside episode {episode}")
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.concatenate(clouds))
    pc = pc.voxel_down_sample(voxel)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(out), pc):
        raise BagError(f"{out}: Open3D could not write the point cloud (use .ply, .pcd or .xyz)")
    return len(pc.points)


def _placed_scans(messages, decoder, grid_t, T_map_base, T_base_lidar, voxel, o3d) -> list:
    """Each scan's points inside the grid's time span, in the map frame: the base pose
    ``T_map_base`` (N, 4, 4) at the grid times ``grid_t`` interpolated at each point's own
    time, then the lidar's ``T_base_lidar``; voxel-downsampled per scan. A list of (K, 3)."""
    clouds = []
    for _, frame in decoder.frames(messages):
        scan = decoder.decode(frame)
        if scan is None:
            continue
        inside = (scan.times >= grid_t[0]) & (scan.times <= grid_t[-1])
        if not inside.any():
            continue
        # T_map_lidar at each point's own time
        P = interpolate_poses(grid_t, T_map_base, scan.times[inside]) @ T_base_lidar
        pts = np.einsum("nij,nj->ni", P[:, :3, :3], scan.points[inside]) + P[:, :3, 3]
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(pts)
        clouds.append(np.asarray(pc.voxel_down_sample(voxel).points))
    return clouds
