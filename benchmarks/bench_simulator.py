"""Benchmark and calibration of the forest simulator.

    OMP_NUM_THREADS=1 python benchmarks/bench_simulator.py [--seconds 20] [--minutes 3] [--write]
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_simulator.py --speed-only

Prints (Markdown) the control-error calibration per site and per terrain class (from the true
motion and the commands), the simulation speed at full HDL-32E resolution (simulated s per wall
s, one process on one core) and the bag size per minute; writes the figures under
``docs/figures/``; with ``--write`` replaces the ``## Simulator`` section of BENCHMARKS.md.

``--speed-only``: only the speed on one core (this process pinned to one core, one thread per
library): CPU time per lidar turn and per camera frame with the mesh caster (``raycast.cast``,
Embree) and the former analytic one (``raycast.cast_analytic``), the simulated seconds per CPU
second of one trajectory in this process with each, and of a whole ``forestdata simulate`` run
in a child process on the same core (imports, world and scene building included), plus the
distance differences between the two casters on real lidar turns.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    py = platform.python_version()
    return f"{cpu}, {os.cpu_count()} logical CPUs, Python {py}, numpy {np.__version__}"


def machine_line() -> str:
    """Hostname, cores, CPU, Python, numpy and open3d versions, date (UTC)."""
    import datetime

    import open3d

    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"{platform.node()}: {machine()}, open3d {open3d.__version__}, {stamp}"


def one_core() -> str:
    """Pin this process (and the processes it starts) to one core; one thread per library for
    the processes it starts (this one's libraries read the variables at import: set them in
    the command)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"core {core}"
    return "no affinity (not Linux)"


@contextlib.contextmanager
def caster(name: str):
    """Sensors cast with ``raycast.cast`` ("mesh", the default) or the former
    ``raycast.cast_analytic`` ("analytic") inside the block."""
    from forestdata.simulator import raycast

    mesh = raycast.cast
    raycast.cast = {"mesh": mesh, "analytic": raycast.cast_analytic}[name]
    try:
        yield
    finally:
        raycast.cast = mesh


def components(world, traj, n: int = 20) -> dict[str, float]:
    """CPU s per lidar turn (cast + noise, full resolution) and per camera frame (render +
    JPEG), with the caster currently selected."""
    from forestdata.simulator import camera as cam
    from forestdata.simulator import lidar as lid

    rng = np.random.default_rng(0)
    lid.cast_scan(world, traj, 0, rng, lid.LidarSettings())  # warm-up (the scene is built)
    t0 = time.process_time()
    for k in range(n):
        lid.cast_scan(world, traj, k, rng, lid.LidarSettings())
    t_scan = (time.process_time() - t0) / n
    t0 = time.process_time()
    for k in range(n):
        cam.encode_jpeg(cam.render(world, traj, 0.2 * k, rng, cam.CameraSettings())[0])
    t_frame = (time.process_time() - t0) / n
    return {"scan": t_scan, "frame": t_frame}


def cast_differences(world, traj, scans=(2, 12, 22, 32, 42)) -> dict[str, float]:
    """Mesh against analytic cast on the lidar rays of some turns: fraction of rays with the
    same kind, |distance difference| (m) on rays both put on the ground / the same trunk, and
    both casts' error against a dense march (0.5 mm steps) on the bilinear heights for 200
    random ground rays."""
    from forestdata.simulator import lidar as lid
    from forestdata.simulator import raycast
    from forestdata.simulator.rig import VELODYNE, sensor_pose

    same, ground, trunk, errs = [], [], [], {"mesh": [], "analytic": []}
    rng = np.random.default_rng(0)
    for k in scans:
        f = np.arange(k * lid.FIRINGS_PER_SCAN, (k + 1) * lid.FIRINGS_PER_SCAN)
        t = f * lid.FIRING_CYCLE
        az = np.round((lid.DEG_PER_S * t % 360.0) * 100.0).astype(np.int64) % 36000
        az = az.astype(np.uint16)
        bp, br = traj.interp(t)
        sp, sr = sensor_pose(bp, br, VELODYNE)
        srt = np.ascontiguousarray(sr.transpose(0, 2, 1))
        d = np.matmul(lid.firing_directions(az), srt).reshape(-1, 3)
        o = (sp[:, None, :] + np.matmul(lid.firing_offsets(az), srt)).reshape(-1, 3)
        new = raycast.cast(world, o, d, 1.0, 70.0)
        old = raycast.cast_analytic(world, o, d, 1.0, 70.0)
        same.append(new.kind == old.kind)
        g = (new.kind == raycast.GROUND) & (old.kind == raycast.GROUND)
        ground.append(np.abs(new.distance[g] - old.distance[g]))
        tk = (new.kind == raycast.TRUNK) & (old.kind == raycast.TRUNK) & (new.trunk == old.trunk)
        trunk.append(np.abs(new.distance[tk] - old.distance[tk]))
        for i in rng.choice(np.flatnonzero(g), 40, replace=False):
            s = np.arange(1.0, 70.0, 0.0005)
            p = o[i] + s[:, None] * d[i]
            below = np.flatnonzero(p[:, 2] <= world.height_at(p[:, 0], p[:, 1]))
            if len(below):
                errs["mesh"].append(abs(new.distance[i] - s[below[0]]))
                errs["analytic"].append(abs(old.distance[i] - s[below[0]]))
    ground_d, trunk_d = np.concatenate(ground), np.concatenate(trunk)
    out = {
        "same_kind": float(np.concatenate(same).mean()),
        "rays": int(np.concatenate(same).size),
        "ground_median": float(np.median(ground_d)),
        "ground_p90": float(np.quantile(ground_d, 0.9)),
        "ground_p99": float(np.quantile(ground_d, 0.99)),
        "ground_max": float(ground_d.max()),
        "trunk_max": float(trunk_d.max()) if len(trunk_d) else float("nan"),
        "mesh_height_max": float(raycast.mesh_height_error(world).max()),
        "mesh_height_p99": float(np.quantile(raycast.mesh_height_error(world), 0.99)),
    }
    for name, e in errs.items():
        out[f"{name}_march_median"] = float(np.median(e))
        out[f"{name}_march_p90"] = float(np.quantile(e, 0.9))
        out[f"{name}_march_max"] = float(np.max(e))
    return out


def cli_run(seconds: float) -> tuple[str, float, float]:
    """``forestdata simulate`` (ROS 1 packets, maple-grove, one trajectory of ``seconds``) in
    a child process on this process's core: the command, wall s and CPU s (imports, world and
    scene building included)."""
    exe = Path(sys.executable).with_name("forestdata")
    tmp = Path(tempfile.mkdtemp(prefix="bench-sim-cli-"))
    cmd = [
        str(exe), "simulate", str(tmp / "out"), "--site", "maple-grove", "--trajectories", "1",
        "--minutes", f"{seconds / 60:.6g}", "--seed", "0", "--quiet",
    ]  # fmt: skip
    try:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    shown = "forestdata simulate OUT " + " ".join(cmd[3:])
    return shown, wall, cpu


def speed_comparison(seconds: float) -> str:
    """The ``--speed-only`` figures (see the module docstring), as Markdown."""
    from forestdata.simulator.simulate import SimSettings, simulate_drive, simulate_trajectory
    from forestdata.simulator.world import build_world, load_site

    site = load_site("maple-grove")
    world = build_world(site)
    traj = simulate_drive(world, 5.0, seed=0, index=0)
    rows = []
    for name in ("analytic", "mesh"):
        with caster(name):
            parts = components(world, traj)
            tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))
            try:
                c0 = time.process_time()
                simulate_trajectory(tmp, site, 0, seconds, seed=0, settings=SimSettings())
                cpu = time.process_time() - c0
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        rows.append(
            f"| {name} | {1000 * parts['scan']:.1f} | {1000 * parts['frame']:.1f} | "
            f"{seconds:g} | {cpu:.1f} | {seconds / cpu:.2f} |"
        )
    shown, wall, cpu = cli_run(seconds)
    diff = cast_differences(world, traj)
    return "\n".join(
        [
            "Speed on one core (HDL-32E at full resolution, camera 128x96 JPEG at 15 Hz, ROS 1"
            " packets, site maple-grove, seed 0; CPU time, one thread):",
            "",
            "| caster | lidar turn, cast + noise (ms) | camera frame, render + JPEG (ms) "
            "| simulated s | CPU s | simulated s per CPU s |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            f"Whole run, `{shown}` (mesh caster; a child process on the same core, imports and"
            f" world and scene building included): {cpu:.1f} CPU s, {wall:.1f} wall s ="
            f" {seconds / cpu:.2f} simulated s per CPU s ({seconds / wall:.2f} per wall s).",
            "",
            f"Mesh against analytic cast, {diff['rays']:,} lidar rays of 5 turns: same kind"
            f" (ground / trunk / none) for {100 * diff['same_kind']:.2f} %; |distance"
            f" difference| on the ground median {1000 * diff['ground_median']:.2f} mm, 90 %"
            f" {1000 * diff['ground_p90']:.1f} mm, 99 % {100 * diff['ground_p99']:.1f} cm, max"
            f" {diff['ground_max']:.1f} m; on trunks at most {diff['trunk_max']:.1e} m. Against"
            " a 0.5 mm march on the bilinear heights (200 ground rays): mesh median"
            f" {1000 * diff['mesh_march_median']:.2f} mm, 90 % {1000 * diff['mesh_march_p90']:.1f}"
            f" mm, max {100 * diff['mesh_march_max']:.1f} cm; analytic median"
            f" {1000 * diff['analytic_march_median']:.2f} mm, 90 %"
            f" {1000 * diff['analytic_march_p90']:.1f} mm, max"
            f" {100 * diff['analytic_march_max']:.1f} cm (the large differences are grazing rays"
            " whose first crossing the analytic cast's coarse samples skip). Mesh against"
            f" bilinear heights: at most {100 * diff['mesh_height_max']:.1f} cm inside a cell,"
            f" 99 % of cells under {1000 * diff['mesh_height_p99']:.1f} mm.",
        ]
    )


def calibration(
    minutes: float, figures: Path | None, sites: list[str] | None = None
) -> tuple[str, dict]:
    from forestdata.simulator.calibration import control_error, summarize
    from forestdata.simulator.figures import calibration_figure
    from forestdata.simulator.simulate import simulate_drive
    from forestdata.simulator.world import build_world, load_site, site_names

    stats: dict = {}
    rows = []
    for name in sites or site_names():
        site = load_site(name)
        world = build_world(site)
        trajs = [
            simulate_drive(world, minutes * 60, seed=0, index=i) for i in range(site.trajectories)
        ]
        stats[name] = {}
        for h in (1.0, 3.0):
            stats[name][h] = summarize([control_error(t, world, h) for t in trajs], h)
        s1, s3 = stats[name][1.0], stats[name][3.0]
        speed = np.mean([np.hypot(np.diff(t.x), np.diff(t.y)).sum() / t.duration for t in trajs])
        rows.append(
            f"| {name} | {site.trajectories} x {minutes:g} min | {speed:.2f} | "
            f"{100 * s1['median_error_m']:.1f} ({100 * s1['median_relative']:.1f} %) | "
            f"{100 * s3['median_error_m']:.1f} ({100 * s3['median_relative']:.1f} %) | "
            f"{s3['r2_command']:.2f} -> {s3['r2_command_perception']:.2f} |"
        )
    if figures is not None:
        calibration_figure(stats, figures / "simulator_calibration.png")
    classes = {}
    for name in stats:
        for c, e in stats[name][3.0]["per_class"].items():
            classes.setdefault(c, []).append((name, e))
    class_rows = [
        f"| {c} | " + ", ".join(f"{n}: {100 * e['median_relative']:.1f} %" for n, e in v) + " |"
        for c, v in classes.items()
    ]
    text = "\n".join(
        [
            "Control error: the command integrated as a unicycle from the true pose for H s vs",
            "the true position at t + H (median over windows every 0.5 s; relative = divided by",
            "the true path length, windows moving >= 0.15 m/s). R^2: least-squares fit of the 3 s",
            "error from command features alone -> plus what camera/lidar see (terrain class now",
            "and ahead, slope, roll, rocks/branches, trunk contact). Paper's Husky data: 23.6 cm",
            "median at 3 s.",
            "",
            "| site | data | mean speed (m/s) | 1 s: median cm (rel) | 3 s: median cm (rel) "
            "| R^2 cmd -> +perception |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            "Median relative control error at 3 s by terrain class under the robot:",
            "",
            "| class | per site |",
            "|---|---|",
            *class_rows,
            "",
            "![calibration](docs/figures/simulator_calibration.png)",
        ]
    )
    return text, stats


def speed(seconds: float) -> str:
    from forestdata.simulator import camera as cam
    from forestdata.simulator import lidar as lid
    from forestdata.simulator.simulate import SimSettings, simulate_drive, simulate_trajectory
    from forestdata.simulator.world import build_world, load_site

    site = load_site("maple-grove")
    world = build_world(site)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))
    try:
        for label, settings, dur in (
            ("ROS 1, packets", SimSettings(), seconds),
            ("ROS 1, PointCloud2", SimSettings(lidar_mode="pointcloud2"), seconds / 4),
            ("ROS 2 MCAP, packets", SimSettings(fmt="ros2"), seconds / 4),
        ):
            out = tmp / label.replace(" ", "_").replace(",", "")
            out.mkdir()
            t0, c0 = time.perf_counter(), time.process_time()
            res = simulate_trajectory(out, site, 0, dur, seed=0, settings=settings)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            size = sum(
                (p.stat().st_size if p.is_file() else sum(f.stat().st_size for f in p.iterdir()))
                for p in res.paths
            )
            mb_min = size / 1e6 / dur * 60
            rows.append(
                f"| {label} | {dur:g} | {wall:.1f} | {dur / wall:.2f} | {cpu:.1f} | "
                f"{dur / cpu:.2f} | {mb_min:.0f} |"
            )
        traj = simulate_drive(world, 5.0, seed=0, index=0)
        rng = np.random.default_rng(0)
        t0 = time.process_time()
        for k in range(20):
            lid.cast_scan(world, traj, k, rng, lid.LidarSettings())
        t_scan = (time.process_time() - t0) / 20
        t0 = time.process_time()
        for k in range(20):
            cam.encode_jpeg(cam.render(world, traj, 0.2 * k, rng, cam.CameraSettings())[0])
        t_frame = (time.process_time() - t0) / 20
        t0 = time.perf_counter()
        simulate_drive(world, 60.0, seed=0, index=0)
        t_drive = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return "\n".join(
        [
            "Full suite (HDL-32E at full resolution: 181 packets, ~69k firings a turn at 10 Hz;",
            "camera 128x96 JPEG at 15 Hz; IMU 100 Hz; odometry 50 Hz; ground truth 100 Hz), site",
            "maple-grove, one process:",
            "",
            "| output | simulated s | wall s | simulated s per wall s | CPU s "
            "| simulated s per CPU s | MB per minute |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"Components (CPU time): one lidar turn (cast + noise) {1000 * t_scan:.0f} ms "
            "(real time needs < 100 ms); one camera frame (render + JPEG) "
            f"{1000 * t_frame:.0f} ms; "
            f"driver + dynamics {60.0 / t_drive:.0f} x real time.",
        ]
    )


def figures(out: Path, sites: list[str] | None = None) -> None:
    from forestdata.simulator.camera import CameraSettings, render
    from forestdata.simulator.figures import site_figure
    from forestdata.simulator.simulate import simulate_drive
    from forestdata.simulator.world import build_world, load_site, site_names

    for name in sites or site_names():
        site = load_site(name)
        world = build_world(site)
        trajs = [
            simulate_drive(world, 60.0 * site.minutes, seed=0, index=i)
            for i in range(site.trajectories)
        ]
        rng = np.random.default_rng(0)
        frames = [
            render(world, trajs[0], t, rng, CameraSettings(160, 120))[0] for t in (8.0, 25.0, 45.0)
        ]
        site_figure(world, trajs, frames, out / f"simulator_site_{name}.png")


def write_section(text: str) -> None:
    path = ROOT / "BENCHMARKS.md"
    body = path.read_text() if path.exists() else "# Benchmarks\n"
    head = "## Simulator"
    if head in body:
        start = body.index(head)
        nxt = body.find("\n## ", start + len(head))
        body = body[:start] + text.rstrip() + "\n" + ("" if nxt < 0 else body[nxt:])
    else:
        body = body.rstrip() + "\n\n" + text.rstrip() + "\n"
    path.write_text(body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated s of the speed run")
    ap.add_argument("--minutes", type=float, default=3.0, help="minutes per calibration trajectory")
    ap.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    ap.add_argument(
        "--speed-only", action="store_true", help="only the one-core speed and caster comparison"
    )
    ap.add_argument(
        "--calibration-sites",
        nargs="+",
        default=None,
        help="only these sites: their calibration printed and their site figures (no speed run)",
    )
    args = ap.parse_args()
    if args.calibration_sites:
        print(f"Command: `python benchmarks/bench_simulator.py {' '.join(sys.argv[1:])}`.")
        print(f"Machine: {machine()}.\n")
        print(calibration(args.minutes, None, args.calibration_sites)[0])
        figures(ROOT / "docs" / "figures", args.calibration_sites)
        return
    if args.speed_only:
        env = " ".join(
            f"{v}={os.environ[v]}"
            for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")
            if v in os.environ
        )
        pinned = one_core()
        cmd = f"{env} python benchmarks/bench_simulator.py " + " ".join(sys.argv[1:])
        print(f"Command: `{cmd.strip()}` ({pinned}). Machine: {machine_line()}.\n")
        print(speed_comparison(args.seconds))
        return
    fig_dir = ROOT / "docs" / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    cal, _ = calibration(args.minutes, fig_dir)
    figures(fig_dir)
    spd = speed(args.seconds)
    cmd = "OMP_NUM_THREADS=1 python benchmarks/bench_simulator.py " + " ".join(sys.argv[1:])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = "\n".join(
        [
            "## Simulator",
            "",
            f"Command: `{cmd.strip()}`. Machine: {machine()}"
            f" (shared with other jobs: load average {load:.1f} at the end of the run; wall-clock"
            " speeds are lower bounds, CPU-time speeds are closer to a quiet core).",
            "",
            "### Calibration",
            "",
            cal,
            "",
            "### Speed and size",
            "",
            spd,
            "",
            "### Sites",
            "",
            *[f"![{n}](docs/figures/simulator_site_{n}.png)" for n in _sites()],
            "",
        ]
    )
    print(text)
    if args.write:
        write_section(text)


def _sites() -> list[str]:
    from forestdata.simulator.world import site_names

    return site_names()


if __name__ == "__main__":
    main()
