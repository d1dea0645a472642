"""Lidar gaps: how the converter bridges a lidar dropout, measured on simulated bags.

    python benchmarks/bench_lidar_gaps.py [--work /tmp/bench_lidar_gaps]
        [--gaps 0.2 1 3 6 8 9.5 10] [--seed 5] [--minutes 0.75] [--column-step 4]

Per gap length: one maple-grove trajectory of ``--seed`` (``--minutes`` long, every
``--column-step``-th lidar firing column: cheap, low-resolution scans) simulated with
``forestdata simulate ... --dropout lidar:START:END``, START from ``PLACEMENTS`` (the robot
moving or turning across the gap; the truth's mean speed and yaw rate over the gap are
printed), and one clean bag of the same run; bags already under ``WORK/bags`` are reused.
Each is converted with the shipped ``simulator`` profile (default refinement) by
``process_trajectory`` into ``WORK/caches`` (always anew: the conversion is what is measured).

Per gap: the outcome (``quality.lidar_gaps``: ``bridged`` by ``registered`` or
``relocalized``, or ``new_segment``), the prediction sources, the re-registration's fitness,
the prediction's error against the truth across the gap (the base's motion from the last scan
before it to the first after it, m and degrees), and the labels from the second scan after
the gap (the first is registered across the gap): forward-velocity and yaw-rate RMSE against
the truth over the first 5 s after it and over the rest of the episode (in brackets: the
clean bag's labels over the same frames), the fraction of frames labelled after it, the
largest map-frame position error after it (the truth in the map frame: origin and heading of
the base at the first grid time, as ``truth.pose.position``), and the episode's pose segments.
Targets: forward 0.03 m/s, yaw rate 0.02 rad/s RMSE.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

FORWARD_TARGET = 0.03  # m/s, forward velocity RMSE target
YAW_TARGET = 0.02  # rad/s, yaw-rate RMSE target
AFTER_S = 5.0  # s after the gap's second scan: "first 5 s", then "rest"

#: gap length (s) -> its start (s into the trajectory), seed 5 of maple-grove: where the
#: robot moves or turns (from its ground truth)
PLACEMENTS = {
    0.2: 25.0,  # a 0.55 rad/s turn at 0.3 m/s
    1.0: 7.0,  # turning -0.3 to -0.5 rad/s into a reverse
    3.0: 6.5,  # the gap_bag fixture's: a turn, a turn in place while reversing, a stop
    6.0: 12.0,  # cruising at 0.8 m/s, -0.1 rad/s
    8.0: 20.0,  # cruising at 0.8-0.9 m/s, through a 0.55 rad/s turn
    # turning both ways, reversing, speeding up to 0.8 m/s; a dropout of 10 s leaves 10.1 s
    # between scans, over odometry.reacquire_max_gap_s (10 s): 9.5 s is the longest bridged
    9.5: 3.0,
    10.0: 3.0,
}


def _simulate(out: Path, seed: int, minutes: float, column_step: int, *extra: str) -> Path:
    """The bag of one simulated trajectory in ``out`` (simulated unless already there)."""
    bags = sorted(out.glob("*.bag"))
    if bags:
        return bags[0]
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(out), "--site", "maple-grove"]
    cmd += ["--trajectories", "1", "--minutes", str(minutes), "--seed", str(seed)]
    cmd += ["--lidar-column-step", str(column_step), "--jobs", "1", "--quiet", *extra]
    r = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return Path(r.stdout.split()[0])


def _convert(bag: Path, work: Path) -> tuple[Path, float]:
    """The cache folder of ``bag`` (shipped ``simulator`` profile, refinement), and wall s."""
    import shutil

    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory
    from forestdata.conversion.profile import load_profile

    shutil.rmtree(work, ignore_errors=True)
    (traj,) = find_trajectories(bag.parent)
    t0 = time.perf_counter()
    folder = process_trajectory(
        traj, load_profile("simulator"), work, "maple-grove", "t", Options(progress=False)
    )
    return folder, time.perf_counter() - t0


def _prediction_error(bag: Path, folder: Path, k: int) -> tuple[float, float, float, float]:
    """The motion predicted across the gap ``(stamps[k], stamps[k+1])`` as the converter
    predicts it (``gaps.predict_motion``, same sources and start state), against the truth's:
    ``(error m, error deg, true distance m, true turn deg)``, base frame."""
    from forestdata.conversion.bag import BagSet, find_trajectories
    from forestdata.conversion.gaps import MotionSources, predict_motion
    from forestdata.conversion.pipeline import _read_extrinsics_and_streams
    from forestdata.conversion.profile import load_profile

    from forestdata.geometry import interpolate_poses, invert_transform, transform_from_quat

    profile = load_profile("simulator")
    (traj,) = find_trajectories(bag.parent)
    with BagSet(traj.paths) as b:
        roles, _ = b.resolve_roles(profile)
        _, _, streams = _read_extrinsics_and_streams(b, roles, profile, None, traj.paths[0])
    stamps = np.load(folder / "scan_stamps.npy")
    poses = np.load(folder / "scan_poses.npy")  # T_map_base at the stamps
    rel = invert_transform(poses[k - 1]) @ poses[k]
    v0 = rel[:3, :3].T @ rel[:3, 3] / (stamps[k] - stamps[k - 1])  # m/s, base frame
    sources = MotionSources.of(streams, profile.command_timeout)
    predicted, _ = predict_motion(sources, stamps[k], stamps[k + 1], poses[k][:3, :3], v0)
    gt = streams.ground_truth  # t, world position, orientation (w, x, y, z) of base
    T_world_base = transform_from_quat(gt[:, 4:8], gt[:, 1:4])
    T0, T1 = interpolate_poses(gt[:, 0], T_world_base, stamps[k : k + 2])
    true = invert_transform(T0) @ T1
    err = invert_transform(predicted) @ true
    return (
        float(np.linalg.norm(err[:3, 3])),
        _angle_deg(err[:3, :3]),
        float(np.linalg.norm(true[:3, 3])),
        _angle_deg(true[:3, :3]),
    )


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def gap_figures(folder: Path, clean: Path) -> dict:
    """The figures of the one lidar gap of the episode in ``folder``; ``clean``: the clean
    bag's episode (same run, same grid), for its labels' error over the same frames."""
    from forestdata.conversion.cache import feature_path, read_meta

    from forestdata.geometry import yaw_rate

    meta = read_meta(folder)
    gaps = meta["quality"]["lidar_gaps"]
    if len(gaps) != 1:
        raise SystemExit(f"{folder}: {len(gaps)} lidar gaps, expected one: {gaps}")
    (gap,) = gaps
    if abs(read_meta(clean)["grid_start"] - meta["grid_start"]) > 1e-6:
        raise SystemExit(f"{folder}: not on the clean bag's grid")

    def load(f: Path, key: str) -> np.ndarray:
        return np.load(feature_path(f, key))

    stamps = np.load(folder / "scan_stamps.npy")
    grid = meta["grid_start"] + 0.1 * np.arange(meta["num_frames"])  # s
    k = int(np.argmax(np.diff(stamps)))  # the gap: (stamps[k], stamps[k + 1])
    inside = (grid > stamps[k] + 1e-6) & (grid < stamps[k + 1] - 1e-6)
    after = grid > stamps[k + 2] + 1e-6  # from the second scan after the gap
    first = after & (grid <= stamps[k + 2] + AFTER_S + 1e-6)
    rest = after & ~first
    vt = load(folder, "truth.velocity.linear")[:, 0]  # m/s, forward
    wt = yaw_rate(load(folder, "truth.velocity.angular"), 0.1)  # rad/s
    out = {
        "gap": gap,
        "k": k,
        "truth_speed": float(np.abs(vt[inside]).mean()),
        "truth_yaw_rate": float(np.abs(wt[inside]).mean()),
        "labelled_after": float(load(folder, "observation.available")[after, 0].mean()),
        "segments": meta["quality"]["pose_segments"],
    }
    p, pt = load(folder, "pose.position"), load(folder, "truth.pose.position")  # m, map frame
    error = np.linalg.norm(p - pt, axis=1)
    out["position_error_before"] = float(error[grid <= stamps[k] + 1e-6].max())
    out["position_error_after"] = float(error[after].max())
    for name, f in (("gap", folder), ("clean", clean)):
        ok = load(f, "observation.available")[:, 0]
        v = load(f, "label.velocity.linear")[:, 0]
        w = yaw_rate(load(f, "label.velocity.angular"), 0.1)
        for part, sel in (("first", first), ("rest", rest)):
            s = sel & ok
            out[f"{name}_{part}_forward"] = _rmse(v[s] - vt[s])
            out[f"{name}_{part}_yaw"] = _rmse(w[s] - wt[s])
    return out


def _pair(r: dict, part: str, what: str) -> str:
    """The gap bag's RMSE (the clean bag's over the same frames), marked where it misses."""
    gap, clean = r[f"gap_{part}_{what}"], r[f"clean_{part}_{what}"]
    if np.isnan(gap):
        return f"none labelled ({clean:.3f}) **miss**"
    target = FORWARD_TARGET if what == "forward" else YAW_TARGET
    mark = " **miss**" if gap > target else ""
    return f"{gap:.3f} ({clean:.3f}){mark}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_lidar_gaps"))
    ap.add_argument("--gaps", type=float, nargs="+", default=sorted(PLACEMENTS))
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--minutes", type=float, default=0.75)
    ap.add_argument("--column-step", type=int, default=4)
    a = ap.parse_args()
    started = time.perf_counter()
    print(f"command: python {' '.join(sys.argv)}")
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, python {platform.python_version()}")
    print(f"date: {datetime.datetime.now().isoformat(timespec='minutes')}")
    print(
        f"bags: maple-grove seed {a.seed}, {a.minutes * 60:.0f} s each, every "
        f"{a.column_step}th lidar firing column (--lidar-column-step {a.column_step}: "
        "low-resolution scans); converted with the simulator profile, default refinement"
    )
    step = ["--lidar-column-step", str(a.column_step)]
    clean_bag = _simulate(a.work / "bags" / "clean", a.seed, a.minutes, a.column_step)
    clean, seconds = _convert(clean_bag, a.work / "caches" / "clean")
    print(f"clean bag converted in {seconds:.0f} s ({' '.join(step)})")
    rows = []
    for length in a.gaps:
        start = PLACEMENTS[length]
        dropout = f"lidar:{start:g}:{start + length:g}"
        name = f"gap{length:g}s"
        bag = _simulate(
            a.work / "bags" / name, a.seed, a.minutes, a.column_step, "--dropout", dropout
        )
        folder, seconds = _convert(bag, a.work / "caches" / name)
        r = gap_figures(folder, clean)
        r["length"], r["dropout"], r["convert_s"] = length, dropout, seconds
        r["prediction_error"] = _prediction_error(bag, folder, r["k"])
        rows.append(r)
        print(f"{name}: --dropout {dropout}, converted in {seconds:.0f} s: {json.dumps(r['gap'])}")
    print()
    print(
        "| gap (s) | dropout | truth over it: speed m/s, yaw rate rad/s | outcome | prediction"
        " | its error vs truth (m, deg) | fitness | forward RMSE m/s, first 5 s (clean)"
        " | yaw RMSE rad/s, first 5 s (clean) | forward RMSE, rest (clean) | yaw RMSE, rest (clean)"
        " | labelled after | max position error after (before) m | segments |"
    )
    print("|" + "---|" * 14)
    for r in rows:
        g = r["gap"]
        outcome = g["outcome"] + (f" ({g['reacquisition']})" if g["outcome"] == "bridged" else "")
        pred = g["prediction"].replace("rotation: ", "").replace(", translation: ", " + ")
        err_m, err_deg, dist, turn = r["prediction_error"]
        fitness = "-" if g["fitness"] is None else f"{g['fitness']:.2f}"
        print(
            f"| {g['seconds']:.1f} | {r['dropout']} | {r['truth_speed']:.2f}, "
            f"{r['truth_yaw_rate']:.2f} ({dist:.1f} m, {turn:.0f} deg) | {outcome} | {pred}"
            f" | {err_m:.2f}, {err_deg:.1f} | {fitness}"
            f" | {_pair(r, 'first', 'forward')} | {_pair(r, 'first', 'yaw')}"
            f" | {_pair(r, 'rest', 'forward')} | {_pair(r, 'rest', 'yaw')}"
            f" | {100 * r['labelled_after']:.0f} %"
            f" | {r['position_error_after']:.2f} ({r['position_error_before']:.2f})"
            f" | {r['segments']} |"
        )
    print(
        f"\ntargets: forward {FORWARD_TARGET} m/s, yaw rate {YAW_TARGET} rad/s RMSE; "
        "speed and yaw rate: mean absolute truth over the gap's frames, with the true distance "
        "and turn from the last scan before the gap to the first after it"
    )
    print(f"wall time: {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
