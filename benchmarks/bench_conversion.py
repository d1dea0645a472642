"""Conversion benchmark: speed, memory and label accuracy on the simulator's bags.

    python benchmarks/bench_conversion.py speed BAG_DIR [--jobs 2]
        converts every bag of BAG_DIR (e.g. two 5-minute full-resolution HDL-32E bags written
        by `forestdata simulate`), prints the real-time factor (bag seconds / wall seconds),
        the time per stage, the peak memory of the worker processes, and the label accuracy
        against the simulator's ground truth, incl. heightmap mean-z error vs the true terrain.
    python benchmarks/bench_conversion.py memory BAG [BAG ...]
        converts each bag alone in a fresh process and prints its peak resident memory.

The converter never imports the simulator; this benchmark does, only to read the true
terrain height of the site (``World.height_at``) for the heightmap error.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def heightmap_terrain_error(root: Path, episode: dict, bag_dir: Path, every: int = 5) -> dict:
    """Mean-z error (m) of the heightmaps against the true terrain under each cell, using the
    true pose at each frame (so pose error is part of the figure), over masked cells."""
    import pyarrow.parquet as pq
    from forestdata.conversion.bag import BagSet, read_sites_file
    from forestdata.conversion.profile import load_profile
    from forestdata.conversion.streams import read_small_streams
    from forestdata.simulator.world import build_world, load_site

    from forestdata.geometry import interpolate_poses, transform_from_quat, yaw_of
    from forestdata.schema import DT, HEIGHTMAP

    settings = episode["settings"]
    sites = read_sites_file(bag_dir)
    site = next(v["site"] for v in sites.values() if v["trajectory"] == episode["trajectory"])
    world = build_world(load_site(site))
    prof = load_profile("simulator")
    with BagSet([bag_dir / p for p in settings["source_paths"]]) as bag:  # relative to bag_dir
        roles, _ = bag.resolve_roles(prof)
        gt = read_small_streams(
            bag, {"ground_truth": roles["ground_truth"]}, None, np.eye(4)
        ).ground_truth
    t = pq.read_table(
        root / "data",
        columns=[
            "index",
            "observation.lidar.heightmap",
            "observation.lidar.heightmap_mask",
            "observation.available",
        ],
        filters=[("episode_index", "in", episode["lerobot_episodes"])],  # all its parts
    )
    t = t.take(np.argsort(t.column("index").to_numpy()))
    frames = t.column("index").to_numpy() - t.column("index").to_numpy().min()  # trajectory frame
    keep = np.flatnonzero(frames % every == 0)
    grid = settings["grid_start"] + DT * frames[keep]
    T = interpolate_poses(gt[:, 0], transform_from_quat(gt[:, 4:8], gt[:, 1:4]), grid)
    hm_col = t.column("observation.lidar.heightmap").to_numpy(zero_copy_only=False)
    mk_col = t.column("observation.lidar.heightmap_mask").to_numpy(zero_copy_only=False)
    n, cell, side = HEIGHTMAP.cells, HEIGHTMAP.cell_m, HEIGHTMAP.size_m
    centre = side / 2 - (np.arange(n) + 0.5) * cell  # row -> forward, col -> left
    fwd, left = np.meshgrid(centre, centre, indexing="ij")
    errs = []
    for j, i in enumerate(keep):
        mean_z = np.asarray(hm_col[i]).reshape(3, n, n)[0]  # stored flat (C order)
        mask = np.asarray(mk_col[i]).reshape(n, n)
        if not mask.any():
            continue
        yaw = float(yaw_of(T[j, :3, :3]))
        x = T[j, 0, 3] + np.cos(yaw) * fwd - np.sin(yaw) * left
        y = T[j, 1, 3] + np.sin(yaw) * fwd + np.cos(yaw) * left
        true = world.height_at(x, y) - T[j, 2, 3]
        ok = mask & (world.obstacle_at(x, y) == 0)
        errs.append((mean_z - true)[ok])
    e = np.concatenate(errs)
    return {
        "mean_z_error_rmse_m": float(np.sqrt(np.mean(e**2))),
        "mean_z_error_median_abs_m": float(np.median(np.abs(e))),
        "mean_z_error_bias_m": float(np.mean(e)),
        "cells": int(e.size),
    }


def speed(bag_dir: Path, jobs: int, out: Path | None, no_refine: bool) -> dict:
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options

    from forestdata.dataset import read_episode_meta
    from forestdata.loader import join_parts

    out = out or Path(tempfile.mkdtemp(prefix="bench-conv-")) / "ds"
    t0 = time.perf_counter()
    phases: dict = {}
    root = convert(
        bag_dir,
        out,
        "simulator",
        jobs=jobs,
        options=Options(progress=False, refine=not no_refine),
        overwrite=True,
        timings=phases,
    )
    wall = time.perf_counter() - t0
    meta = read_episode_meta(root)
    eps = join_parts(meta["episodes"])  # one entry per trajectory
    bag_s = sum(e["duration_s"] for e in eps)
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res = {
        "bags": len(eps),
        "bag_seconds": bag_s,
        "wall_seconds": wall,
        "jobs": jobs,
        "realtime_factor": bag_s / wall,
        "realtime_factor_without_writer": bag_s / phases["process_s"],
        "phases_s": phases,
        "peak_rss_worker_mb": children,
        "peak_rss_main_mb": own,
        "episodes": [],
    }
    for e in eps:
        q = e["quality"]
        row = {
            "trajectory": e["trajectory"],
            "duration_s": e["duration_s"],
            "timing_s": q.get("timing_s"),
            # per lidar scan, each stage (target: well under 80 ms all-in per worker, 2x real time)
            "ms_per_scan": {
                k: round(1000 * v / q["lidar_scans"], 1) for k, v in q.get("timing_s", {}).items()
            }
            if q.get("lidar_scans")
            else None,
            "truth": q.get("truth"),
            "heightmap_coverage": q["heightmap_coverage"],
            "odometry_failures": q["odometry_failures"],
            "label_trajectory": q.get("label_trajectory"),
            "gravity_method": q.get("gravity_method"),
        }
        try:
            row["heightmap_terrain"] = heightmap_terrain_error(root, e, bag_dir)
        except Exception as err:  # the simulator is optional for the speed figures
            row["heightmap_terrain"] = f"unavailable: {err}"
        res["episodes"].append(row)
    return res


def memory(bags: list[Path]) -> list[dict]:
    out = []
    for bag in bags:
        with tempfile.TemporaryDirectory() as d:
            conv = [
                sys.executable,
                "-m",
                "forestdata",
                "convert",
                str(bag),
                f"{d}/ds",
                "--site",
                "bench",
                "--no-report",
            ]
            # a fresh wrapper process per bag: its RUSAGE_CHILDREN peak is this bag's alone
            wrapper = (
                "import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
                "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); "
                "sys.exit(r.returncode)"
            )
            t0 = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-c", wrapper, *conv], capture_output=True, text=True
            )
            wall = time.perf_counter() - t0
            if r.returncode:
                raise RuntimeError(r.stderr[-2000:])
            peak_kb = int(r.stdout.strip().splitlines()[-1])
            info = json.loads((Path(d) / "ds" / "meta" / "forestdata_episodes.json").read_text())
            dur = sum(e["duration_s"] for e in info["episodes"])  # all parts
            out.append(
                {
                    "bag": str(bag),
                    "duration_s": dur,
                    "wall_s": wall,
                    "peak_rss_mb": peak_kb / 1024,
                    "timing_s": info["episodes"][0]["quality"].get("timing_s"),
                }
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("speed")
    s.add_argument("bag_dir", type=Path)
    s.add_argument("--jobs", type=int, default=2)
    s.add_argument("--out", type=Path)
    s.add_argument("--no-refine", action="store_true")
    m = sub.add_parser("memory")
    m.add_argument("bags", type=Path, nargs="+")
    a = ap.parse_args()
    res = speed(a.bag_dir, a.jobs, a.out, a.no_refine) if a.cmd == "speed" else memory(a.bags)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
