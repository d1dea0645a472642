"""Field classes that kiss-icp's users report, on simulated bags with ground truth: a standstill
in a feature-poor clearing reported as motion, shaky motion over rocks, vertical drift on a
long drive.

    python benchmarks/bench_field_classes.py [--cases clearing rock-field drive20]
        [--column-step 4] [--bags DIR] [--work DIR] [--json FILE] [--shipped-only]

Per case: simulates one trajectory (``forestdata simulate``, every ``--column-step``-th lidar
firing column; or reuses ``--bags DIR/<case>``), converts it to a cache with the shipped
``simulator`` profile and the default refinement (``process_trajectory``; or reuses ``--work
DIR/<case>``), and compares the labels with the simulator's truth:

- ``clearing``: site ``clearing`` (9 far-apart trunks in 70 m x 70 m, flat smooth ground, an
  operator who stops often, 3-10 s), 2 min, seed 1;
- ``rock-field``: site ``rock-field`` (1800 rocks a hectare, 5-45 cm, rough ground), 2 min,
  seed 1;
- ``drive20``: site ``maple-grove``, 20 min, seed 21 (the memory benchmark's long drive).

Figures per bag (over the frames with a velocity label): fraction labelled; forward, lateral,
vertical velocity and yaw-rate RMSE; end-point drift (% of the true distance, and its vertical
component in m); the largest vertical position error over the drive; at standstills (truth
speed < 0.02 m/s and |yaw rate| < 0.02 rad/s) the number of frames and the labels' mean and
95th-percentile |forward velocity| (a standstill reported as motion is the failure class),
with the same figure for the registered scan poses alone (before the lidar-IMU smoother); on
the roughest frames (top decile of the true roll/pitch rate, ``hypot(w_x, w_y)``) the forward
and yaw-rate RMSE. Targets: forward <= 0.03 m/s, yaw rate <= 0.02 rad/s RMSE, drift <= 1 %.

Each bag's labels are made from its cached lidar pass (which the label settings do not change)
with the shipped profile, and again with each of ``VARIANTS``' label settings (not with
``--shipped-only``): each of the three label knobs turned off on its own
(``labels.zero_velocity``: the smoother's zero-velocity updates at standstills;
``labels.imu_lever_arm``: the smoother on the IMU's mounting point;
``labels.gyro_grid_attitude``: the grid's attitude carried by the gyro from the last scan),
and all three off (the labels before they were added).
Positions are compared in the episode's map frame (origin and heading of the first frame,
z up), which the truth shares (``conversion/truth.py``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORWARD_TARGET = 0.03  # m/s, forward velocity RMSE
YAW_TARGET = 0.02  # rad/s, yaw-rate RMSE
DRIFT_TARGET = 1.0  # % of the distance travelled, end-point drift
STILL_SPEED = 0.02  # m/s: truth speed below this (and yaw rate below STILL_RATE) = standstill
STILL_RATE = 0.02  # rad/s
ROUGH_QUANTILE = 0.9  # the roughest frames: true roll/pitch rate above this quantile


@dataclass(frozen=True)
class Case:
    site: str
    minutes: float
    seed: int


#: the label settings each bag is also relabelled with (the three knobs are on in the shipped
#: profile)
VARIANTS = {
    "no zero_velocity": {"zero_velocity": False},
    "no imu_lever_arm": {"imu_lever_arm": False},
    "no gyro_grid_attitude": {"gyro_grid_attitude": False},
    "none of the three": {
        "zero_velocity": False,
        "imu_lever_arm": False,
        "gyro_grid_attitude": False,
    },
}

CASES = {
    "clearing": Case("clearing", 2.0, 1),
    "rock-field": Case("rock-field", 2.0, 1),
    "drive20": Case("maple-grove", 20.0, 21),
}


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its finished children so far: on a
    shared machine the wall times depend on the load, these do not."""
    own, children = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def simulate(bags: Path, case: Case, column_step: int) -> float:
    """Write the case's bag into ``bags``; the wall seconds it took."""
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(bags), "--site", case.site]
    cmd += ["--trajectories", "1", "--minutes", str(case.minutes), "--seed", str(case.seed)]
    cmd += ["--lidar-column-step", str(column_step), "--jobs", "1", "--quiet"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def convert(bags: Path, work: Path) -> tuple[Path, float]:
    """The cache folder of the one trajectory in ``bags`` (converted into ``work`` unless it
    is there) and the wall seconds the conversion took (0 when reused)."""
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory
    from forestdata.conversion.profile import load_profile

    (traj,) = find_trajectories(bags)
    folder = work / traj.name
    if (folder / "episode.json").exists():
        return folder, 0.0
    t0 = time.perf_counter()
    options = Options(progress=False)  # the default refinement
    process_trajectory(traj, load_profile("simulator"), work, "sim", traj.name, options)
    return folder, time.perf_counter() - t0


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


LABEL_KEYS = (
    "label.velocity.linear",
    "label.velocity.angular",
    "pose.position",
    "observation.available",
)
TRUTH_KEYS = ("truth.velocity.linear", "truth.velocity.angular", "truth.pose.position")


def cached_arrays(folder: Path) -> dict[str, np.ndarray]:
    """The labels and the truth the converter wrote into the cache ``folder``."""
    from forestdata.conversion.cache import feature_path

    return {k: np.load(feature_path(folder, k)) for k in (*LABEL_KEYS, *TRUTH_KEYS)}


def relabel(folder: Path, bags: Path, changes: dict[str, dict]) -> dict[str, dict]:
    """Per entry of ``changes`` (name -> label settings): the labels of the cached lidar pass
    in ``folder`` made again with the shipped profile's ``labels`` section changed so (the
    lidar pass does not depend on it), and the cached truth. The entry ``{}`` is the shipped
    profile's labels (the cache's own, where it was converted with the same settings)."""
    import dataclasses

    from forestdata.conversion.bag import BagSet, find_trajectories
    from forestdata.conversion.cache import SCAN_POSES_FILE, SCAN_STAMPS_FILE, read_meta
    from forestdata.conversion.labels import label_frames
    from forestdata.conversion.pipeline import _read_extrinsics_and_streams
    from forestdata.conversion.profile import load_profile

    from forestdata.schema import DT, MODALITIES

    meta = read_meta(folder)
    if meta["quality"]["pose_segments"] != 1:
        raise SystemExit(f"{folder}: more than one pose segment; relabelling wants one")
    profile = load_profile("simulator")
    (traj,) = find_trajectories(bags)
    with BagSet(traj.paths) as bag:
        roles, _ = bag.resolve_roles(profile)
        _, _, streams = _read_extrinsics_and_streams(bag, roles, profile, None, traj.paths[0])
    stamps = np.load(folder / SCAN_STAMPS_FILE)
    poses = np.load(folder / SCAN_POSES_FILE)
    grid = meta["grid_start"] + DT * np.arange(meta["num_frames"])
    cached = cached_arrays(folder)
    available = cached["observation.available"]
    lidar_ok = available[:, MODALITIES.index("lidar")]
    camera_ok = available[:, MODALITIES.index("camera")]
    segments = np.zeros(len(stamps), dtype=np.int64)

    def run(prof):
        frames, _, quality = label_frames(
            stamps, poses, segments, grid, streams, lidar_ok, camera_ok, prof
        )
        return frames, quality

    results = {}
    for name, labels in changes.items():
        changed = dataclasses.replace(profile, labels=dataclasses.replace(profile.labels, **labels))
        frames, quality = run(changed)
        out = {k: frames[k] for k in LABEL_KEYS}
        out.update({k: cached[k] for k in TRUTH_KEYS})
        out["zero_velocity_scans"] = quality.get("zero_velocity_scans")
        results[name] = out
    return results


def field_metrics(folder: Path, arrays: dict[str, np.ndarray]) -> dict:
    """The figures of the module docstring for ``arrays`` (``cached_arrays`` or ``relabel``)
    of the episode cached in ``folder``."""
    from forestdata.conversion.cache import (
        SCAN_POSES_FILE,
        SCAN_STAMPS_FILE,
        read_meta,
    )

    from forestdata.geometry import (
        interpolate_poses,
        quat_to_matrix,
        so3_log,
        velocity_labels,
        yaw_rate,
    )
    from forestdata.schema import DT, MODALITIES

    meta = read_meta(folder)

    def load(key: str) -> np.ndarray:
        return np.asarray(arrays[key], dtype=np.float64)

    v, vt = load("label.velocity.linear"), load("truth.velocity.linear")  # base, m/s
    q, qt = load("label.velocity.angular"), load("truth.velocity.angular")  # over DT
    p, pt = load("pose.position"), load("truth.pose.position")  # map frame, m
    ok = arrays["observation.available"][:, MODALITIES.index("velocity_linear")].copy()
    ok[0] = False  # frame 0 never has a label
    w_true = so3_log(quat_to_matrix(qt)) / DT  # (N, 3) rad/s about base x, y, z
    yaw, yaw_t = yaw_rate(q, DT), yaw_rate(qt, DT)
    err_f, err_l, err_z = (v[:, i] - vt[:, i] for i in range(3))
    err_yaw = yaw - yaw_t
    dist = float(np.linalg.norm(np.diff(pt, axis=0), axis=1).sum())
    drift = p[-1] - pt[-1]
    # standstill: the true base speed and yaw rate both small
    still = ok & (np.linalg.norm(vt, axis=1) < STILL_SPEED) & (np.abs(yaw_t) < STILL_RATE)
    # the registered scan poses alone (before the lidar-IMU smoother), on the same grid
    stamps = np.load(folder / SCAN_STAMPS_FILE)
    grid = meta["grid_start"] + DT * np.arange(meta["num_frames"])
    raw_lin, _ = velocity_labels(
        interpolate_poses(stamps, np.load(folder / SCAN_POSES_FILE), grid), DT
    )
    rough_rate = np.hypot(w_true[:, 0], w_true[:, 1])
    rough = ok & (rough_rate >= np.quantile(rough_rate[ok], ROUGH_QUANTILE))
    moving = ok & ~still
    out = {
        "trajectory": meta["trajectory"],
        "duration_s": float(meta["num_frames"] * DT),
        "true_distance_m": dist,
        "pose_segments": meta["quality"]["pose_segments"],
        "labelled_fraction": float(ok[1:].mean()),
        "forward_rmse": _rmse(err_f[ok]),
        "lateral_rmse": _rmse(err_l[ok]),
        "vertical_rmse": _rmse(err_z[ok]),
        "yaw_rate_rmse": _rmse(err_yaw[ok]),
        "drift_pct": 100.0 * float(np.linalg.norm(drift)) / dist if dist > 0 else float("nan"),
        "drift_m": float(np.linalg.norm(drift)),
        "drift_vertical_m": float(drift[2]),
        "max_vertical_error_m": float(np.abs(p[:, 2] - pt[:, 2]).max()),
        "standstill_frames": int(still.sum()),
        "moving_forward_rmse": _rmse(err_f[moving]),
        "moving_yaw_rate_rmse": _rmse(err_yaw[moving]),
        "rough_rate_threshold": float(np.quantile(rough_rate[ok], ROUGH_QUANTILE)),
        "rough_frames": int(rough.sum()),
        "rough_forward_rmse": _rmse(err_f[rough]),
        "rough_yaw_rate_rmse": _rmse(err_yaw[rough]),
        "rough_vertical_rmse": _rmse(err_z[rough]),
        "odometry_failures": meta["quality"]["odometry_failures"],
    }
    if still.any():
        f = np.abs(v[still, 0])
        raw = np.abs(raw_lin[still, 0])
        out.update(
            standstill_yaw_rate_mean=float(np.abs(yaw[still]).mean()),
            standstill_forward_mean=float(f.mean()),
            standstill_forward_p95=float(np.quantile(f, 0.95)),
            standstill_forward_max=float(f.max()),
            standstill_registered_forward_mean=float(raw.mean()),
            standstill_registered_forward_p95=float(np.quantile(raw, 0.95)),
        )
    return out


def _fmt(x: float | None, digits: int = 4) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def table(results: dict[str, dict]) -> str:
    """The BENCHMARKS.md table of the results."""
    head = (
        "| bag | labelled | forward RMSE | lateral RMSE | yaw-rate RMSE | vertical v RMSE "
        "| drift (vertical) | max vertical error | standstill frames: mean / p95 "
        "\\|forward\\| (registered alone) | roughest decile: forward / yaw-rate RMSE |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for name, r in results.items():
        still = "-"
        if r["standstill_frames"]:
            still = (
                f"{r['standstill_frames']}: {_fmt(r['standstill_forward_mean'])} / "
                f"{_fmt(r['standstill_forward_p95'])} m/s "
                f"({_fmt(r['standstill_registered_forward_mean'])} / "
                f"{_fmt(r['standstill_registered_forward_p95'])})"
            )
        rows.append(
            f"| {name} ({r['duration_s'] / 60:.0f} min, {r['true_distance_m']:.0f} m) "
            f"| {100 * r['labelled_fraction']:.1f} % | {_fmt(r['forward_rmse'])} m/s "
            f"| {_fmt(r['lateral_rmse'])} m/s | {_fmt(r['yaw_rate_rmse'])} rad/s "
            f"| {_fmt(r['vertical_rmse'])} m/s "
            f"| {_fmt(r['drift_pct'], 2)} % ({r['drift_m']:.2f} m; "
            f"z {r['drift_vertical_m']:+.2f} m) "
            f"| {r['max_vertical_error_m']:.2f} m | {still} "
            f"| {_fmt(r['rough_forward_rmse'])} m/s / {_fmt(r['rough_yaw_rate_rmse'])} rad/s |"
        )
    target = (
        f"| target | | <= {FORWARD_TARGET} | | <= {YAW_TARGET} | | <= {DRIFT_TARGET:g} % "
        "| | near 0 | <= 0.03 / <= 0.02 |"
    )
    return head + "\n".join(rows) + "\n" + target


def misses(r: dict) -> list[str]:
    """The targets a bag's figures miss."""
    out = []
    if r["forward_rmse"] > FORWARD_TARGET:
        out.append(f"forward RMSE {r['forward_rmse']:.4f} m/s > {FORWARD_TARGET}")
    if r["yaw_rate_rmse"] > YAW_TARGET:
        out.append(f"yaw-rate RMSE {r['yaw_rate_rmse']:.4f} rad/s > {YAW_TARGET}")
    if r["drift_pct"] > DRIFT_TARGET:
        out.append(f"drift {r['drift_pct']:.2f} % > {DRIFT_TARGET}")
    if r["standstill_frames"] and r["standstill_forward_p95"] > FORWARD_TARGET:
        out.append(f"standstill p95 |forward| {r['standstill_forward_p95']:.4f} m/s")
    if r["rough_frames"] and r["rough_forward_rmse"] > FORWARD_TARGET:
        out.append(f"roughest-decile forward RMSE {r['rough_forward_rmse']:.4f} m/s")
    if r["rough_frames"] and r["rough_yaw_rate_rmse"] > YAW_TARGET:
        out.append(f"roughest-decile yaw-rate RMSE {r['rough_yaw_rate_rmse']:.4f} rad/s")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--column-step", type=int, default=4)
    ap.add_argument("--bags", type=Path, default=Path("/tmp/bench_field_classes/bags"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_field_classes/work"))
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument(
        "--shipped-only",
        action="store_true",
        help="only the shipped labels (not also relabelled with the VARIANTS' label settings)",
    )
    a = ap.parse_args()
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}"
    )
    print(f"date: {datetime.datetime.now().isoformat(timespec='seconds')}")
    print(f"lidar: every {a.column_step}th firing column; profile simulator, refinement on")
    results, walls = {}, {}
    for name in a.cases:
        case = CASES[name]
        bags, work = a.bags / name, a.work / name
        sim_s, c0 = 0.0, cpu_seconds()
        if not any(bags.glob("*.bag")):
            sim_s = simulate(bags, case, a.column_step)
        c1 = cpu_seconds()
        folder, conv_s = convert(bags, work)
        c2 = cpu_seconds()
        t0 = time.perf_counter()
        changes = {"shipped": {}} if a.shipped_only else {"shipped": {}, **VARIANTS}
        variants = {
            (name if label == "shipped" else f"{name}, {label}"): arrays
            for label, arrays in relabel(folder, bags, changes).items()
        }
        relabel_s, c3 = time.perf_counter() - t0, cpu_seconds()
        walls[name] = {
            "simulate_s": round(sim_s, 1),
            "convert_s": round(conv_s, 1),
            "relabel_s": round(relabel_s, 1),
            "simulate_cpu_s": round(c1 - c0, 1),
            "convert_cpu_s": round(c2 - c1, 1),
            "relabel_cpu_s": round(c3 - c2, 1),
        }
        print(
            f"{name}: {case.site}, {case.minutes:g} min, seed {case.seed}; wall (CPU) seconds: "
            f"simulate {sim_s:.0f} ({c1 - c0:.0f}), convert {conv_s:.0f} ({c2 - c1:.0f}), "
            f"relabel {relabel_s:.0f} ({c3 - c2:.0f}); 0: reused"
        )
        for row, arrays in variants.items():
            r = results[row] = field_metrics(folder, arrays)
            r["zero_velocity_scans"] = arrays.get("zero_velocity_scans")
            print(f"  {row}: misses: {', '.join(misses(r)) or 'none'}")
            print("    " + json.dumps(r))
    print()
    print(table(results))
    if a.json:
        a.json.write_text(json.dumps({"results": results, "wall_s": walls}, indent=1))


if __name__ == "__main__":
    main()
