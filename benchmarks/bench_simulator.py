"""Benchmark and calibration of the forest simulator.

    OMP_NUM_THREADS=1 python benchmarks/bench_simulator.py [--seconds 20] [--minutes 3] [--write]

Prints (Markdown) the control-error calibration per site and per terrain class (from the true
motion and the commands), the simulation speed at full HDL-32E resolution (simulated s per wall
s, one process on one core) and the bag size per minute; writes the figures under
``docs/figures/``; with ``--write`` replaces the ``## Simulator`` section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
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


def calibration(minutes: float, figures: Path) -> tuple[str, dict]:
    from forestdata.simulator.calibration import control_error, summarize
    from forestdata.simulator.figures import calibration_figure
    from forestdata.simulator.simulate import simulate_drive
    from forestdata.simulator.world import build_world, load_site, site_names

    stats: dict = {}
    rows = []
    for name in site_names():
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


def figures(out: Path) -> None:
    from forestdata.simulator.camera import CameraSettings, render
    from forestdata.simulator.figures import site_figure
    from forestdata.simulator.simulate import simulate_drive
    from forestdata.simulator.world import build_world, load_site, site_names

    for name in site_names():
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
    args = ap.parse_args()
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
