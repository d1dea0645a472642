"""How often the converter's failure detector is right, measured on clean simulated bags.

    python benchmarks/bench_failure_detector.py [--site maple-grove] [--seeds 3 4 5]
        [--minutes 1] [--column-step 2] [--bags DIR] [--work DIR] [--no-gyro-prior]

Per seed: simulates one clean trajectory of ``--site`` (``forestdata simulate``; or reuses
``--bags DIR/seed<S>``, ``DIR/<site>-seed<S>`` for a site other than maple-grove), converts it
to a cache (``process_trajectory``; or reuses ``--work DIR/...``, named alike), reads its small
streams again and asks, per failure reason, which frames it takes the velocity label from, and
what error those labels would have had if kept:

- every scan failed by ``jump``, ``gyro``, ``wheel`` (``odometry.scan_failures``) or the
  smoother's innovation gate (``gate``) is left out of the smoother; a short run of them is
  bridged (``labels.bridge_s``: its labels kept, counted under "bridged"), a longer one loses
  its labels. A flagged frame's label if kept is the value the converter computed there (and
  wrote, marked unavailable).

A frame's label is "wrong" when its forward velocity error exceeds 3x the forward target
(0.03 m/s) or its yaw-rate error 3x the yaw target (0.02 rad/s). Precision: the fraction of a
reason's flagged frames that are wrong; misses: kept frames that are wrong. Frames flagged by
several reasons count under each. The kept mask is recomputed here and checked against the
converter's ``label_frames`` run on the cached lidar pass (stamps, poses, lidar and camera
flags): the failure rules do not change the lidar pass, so a cache made before a change of the
rules is still the right input (delete ``--work`` after a change of the lidar pass).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from forestdata.conversion.profile import Profile

FORWARD_TARGET = 0.03  # m/s, forward velocity RMSE target
YAW_TARGET = 0.02  # rad/s, yaw-rate RMSE target
WRONG = 3.0  # a frame is wrong beyond this many times the target


def _simulate(bags: Path, site: str, seed: int, minutes: float, column_step: int) -> None:
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(bags), "--site", site]
    cmd += ["--trajectories", "1", "--minutes", str(minutes), "--seed", str(seed)]
    cmd += ["--lidar-column-step", str(column_step), "--jobs", "1", "--quiet"]
    subprocess.run(cmd, check=True, capture_output=True)


def evaluate(bags: Path, work: Path, profile: Profile) -> dict:
    """Per-reason flagged frames, their precision, and the kept frames' error, for the one
    trajectory in ``bags`` converted into ``work`` (converted first if it is not there)."""
    from forestdata.conversion.bag import BagSet, find_trajectories
    from forestdata.conversion.labels import (
        _label_trajectory_checked,
        label_frames,
        trajectory_limits,
        velocity_available,
    )
    from forestdata.conversion.odometry import scan_failures
    from forestdata.conversion.pipeline import (
        Options,
        _read_extrinsics_and_streams,
        process_trajectory,
    )

    from forestdata.geometry import yaw_rate
    from forestdata.schema import DT, MODALITIES

    (traj,) = find_trajectories(bags)
    folder = work / traj.name
    if not (folder / "episode.json").exists():
        process_trajectory(traj, profile, work, "sim", traj.name, Options(progress=False))
    meta = json.loads((folder / "episode.json").read_text())
    if meta["quality"]["pose_segments"] != 1:
        raise SystemExit(f"{folder}: more than one pose segment; this benchmark wants clean bags")
    with BagSet(traj.paths) as bag:
        roles, _ = bag.resolve_roles(profile)
        _, _, streams = _read_extrinsics_and_streams(bag, roles, profile, None, traj.paths[0])
    stamps = np.load(folder / "scan_stamps.npy")
    poses = np.load(folder / "scan_poses.npy")
    grid = meta["grid_start"] + DT * np.arange(meta["num_frames"])
    imu, wheel = streams.imu, streams.wheel_odometry
    true_forward = np.load(folder / "truth.velocity.linear.npy")[:, 0]
    true_yaw = yaw_rate(np.load(folder / "truth.velocity.angular.npy"), DT)

    cached = np.load(folder / "observation.available.npy")
    lidar_ok = cached[:, MODALITIES.index("lidar")]
    camera_ok = cached[:, MODALITIES.index("camera")]
    segments = np.zeros(len(stamps), dtype=np.int64)

    def labels(prof: Profile) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """The converter's labels of the cached lidar pass under ``prof`` (``label_frames``):
        per-frame forward (m/s) and yaw-rate (rad/s) error, and the velocity flags."""
        frames, available, _ = label_frames(
            stamps, poses, segments, grid, streams, lidar_ok, camera_ok, prof
        )
        linear = frames["label.velocity.linear"]
        angular = frames["label.velocity.angular"]
        errors = (linear[:, 0] - true_forward, yaw_rate(angular, DT) - true_yaw)
        return errors, available[:, MODALITIES.index("velocity_linear")]

    errors, converter_kept = labels(profile)
    # the scans left out of the smoother (by a rule or the gate): every one masked with
    # bridge_s 0; with the profile's bridge_s the short runs keep their labels
    no_bridge = dataclasses.replace(profile, labels=dataclasses.replace(profile.labels, bridge_s=0))
    limits = trajectory_limits(profile, streams)  # the failure detector's, as the converter's
    masks = scan_failures(
        stamps, poses, imu.t, imu.gyro, wheel[:, 0], wheel[:, 1], profile.odometry, limits
    )
    checked = (stamps, poses, segments, imu, wheel)
    _, failed, _, _ = _label_trajectory_checked(*checked, no_bridge, dict(masks))
    _, masked, _, _ = _label_trajectory_checked(*checked, profile, dict(masks))

    def wrong(err: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return (np.abs(err[0]) > WRONG * FORWARD_TARGET) | (np.abs(err[1]) > WRONG * YAW_TARGET)

    timeout = profile.lidar_timeout
    none = np.zeros(len(stamps), dtype=bool)
    labellable = velocity_available(stamps, none, grid, timeout)  # with no failure flagged
    masks["gate"] = failed & ~np.logical_or.reduce(list(masks.values()))
    is_wrong = wrong(errors)  # the label as computed, written and marked unavailable if masked
    out = {"frames": int(labellable.sum()), "reasons": {}}
    kept = labellable & velocity_available(stamps, masked, grid, timeout)
    for name, mask in masks.items():
        flagged = labellable & ~velocity_available(stamps, mask & masked, grid, timeout)
        bad = is_wrong[flagged]
        out["reasons"][name] = {"flagged": int(flagged.sum()), "wrong": int(bad.sum())}
    # the converter's own labelling of the cached lidar pass, with the current code and profile
    if not np.array_equal(kept, converter_kept):
        raise SystemExit(f"{folder}: the kept frames differ from label_frames'")
    out["kept"] = int(kept.sum())
    out["any"] = {"flagged": int((~kept & labellable).sum())}
    out["any"]["wrong"] = int((is_wrong & ~kept & labellable).sum())
    bridged = labellable & kept & ~velocity_available(stamps, failed, grid, timeout)
    out["bridged"] = {"frames": int(bridged.sum()), "wrong": int((is_wrong & bridged).sum())}
    out["misses"] = int((is_wrong & kept).sum())
    out["forward_sq"] = float((errors[0][kept] ** 2).sum())
    out["yaw_sq"] = float((errors[1][kept] ** 2).sum())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--site", default="maple-grove", help="simulator site preset")
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--column-step", type=int, default=2)
    ap.add_argument("--bags", type=Path, default=Path("/tmp/bench_failure_detector/bags"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_failure_detector/work"))
    ap.add_argument(
        "--no-gyro-prior",
        action="store_true",
        help="odometry.gyro_prior off (the lidar pass before it; use its own --work)",
    )
    a = ap.parse_args()
    from forestdata.conversion.profile import load_profile

    print(f"command: {' '.join(sys.argv)}")
    print(f"site: {a.site}, {a.minutes:g} min per seed, every {a.column_step}th firing column")
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; "
        f"{datetime.datetime.now().isoformat(timespec='seconds')}"
    )
    profile = load_profile("simulator")
    if a.no_gyro_prior:
        odometry = dataclasses.replace(profile.odometry, gyro_prior=False)
        profile = dataclasses.replace(profile, odometry=odometry)
    o = profile.odometry
    print(
        f"rules: max_speed {o.max_speed or 'from the bag'} m/s, "
        f"max_rate {o.max_rate or 'from the bag'} rad/s, "
        f"max_gyro_disagreement {o.max_gyro_disagreement} rad/s, "
        f"max_wheel_disagreement {o.max_wheel_disagreement} m/s, gate {profile.labels.gate} sigma"
        f"; gyro_prior {o.gyro_prior}"
    )
    print(
        f"wrong label: |forward error| > {WRONG * FORWARD_TARGET:.2f} m/s "
        f"or |yaw-rate error| > {WRONG * YAW_TARGET:.2f} rad/s"
    )
    results = []
    for seed in a.seeds:
        name = f"seed{seed}" if a.site == "maple-grove" else f"{a.site}-seed{seed}"
        bags, work = a.bags / name, a.work / name
        if not any(bags.glob("*.bag")):
            _simulate(bags, a.site, seed, a.minutes, a.column_step)
        r = evaluate(bags, work, profile)
        results.append(r)
        print(
            f"seed {seed}: {r['frames']} frames, kept {r['kept']}, misses {r['misses']}, "
            f"bridged {r['bridged']['frames']} ({r['bridged']['wrong']} wrong), "
            + ", ".join(f"{k} {v['flagged']} ({v['wrong']} wrong)" for k, v in r["reasons"].items())
        )
    frames = sum(r["frames"] for r in results)
    kept = sum(r["kept"] for r in results)
    print(f"\nall seeds: {frames} frames that could be labelled")
    print(f"{'reason':<8} {'flagged':>8} {'wrong':>6} {'precision':>10}")
    for name in [*results[0]["reasons"], "any"]:
        f = sum((r["any"] if name == "any" else r["reasons"][name])["flagged"] for r in results)
        w = sum((r["any"] if name == "any" else r["reasons"][name])["wrong"] for r in results)
        precision = f"{100 * w / f:.0f} %" if f else "-"
        print(f"{name:<8} {f:>8} {w:>6} {precision:>10}")
    misses = sum(r["misses"] for r in results)
    forward = np.sqrt(sum(r["forward_sq"] for r in results) / kept)
    yaw = np.sqrt(sum(r["yaw_sq"] for r in results) / kept)
    print(f"labelled: {kept} / {frames} = {100 * kept / frames:.1f} %")
    print(f"misses (kept frames that are wrong): {misses} = {100 * misses / kept:.2f} % of kept")
    bridged = sum(r["bridged"]["frames"] for r in results)
    bridged_wrong = sum(r["bridged"]["wrong"] for r in results)
    print(f"bridged (kept across failed scans): {bridged} frames, {bridged_wrong} of them wrong")
    print(f"kept labels: forward RMSE {forward:.4f} m/s, yaw-rate RMSE {yaw:.4f} rad/s")


if __name__ == "__main__":
    main()
