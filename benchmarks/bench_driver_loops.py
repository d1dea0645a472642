"""The simulated driver's un-sticking loops, with and without its escape (issue 24, item 7).

    python benchmarks/bench_driver_loops.py [--site maple-grove] [--seeds 1 2 3 4 5 6]
        [--trajectories 8] [--minutes 3]

Motion only (``simulate_drive``: driver and dynamics, no sensors), each trajectory of each seed
twice: with the driver as it is, and with its escape switched off (``ESCAPE_AFTER`` and
``ESCAPE_TRYING`` set out of reach: the driver before the escape existed, command for command,
since deciding on an escape draws no random numbers). Per drive, ``forestdata.motion`` on the
commands (every 2nd of the 20 Hz commands: the 0.1 s grid) and on the true motion (forward
velocity and yaw rate over each 0.1 s): the longest back-and-forth episode (s), its share of the
time, the standstill share, whether ``forestdata info`` would flag it, and the escapes the
driver started.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def true_motion(traj, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Forward velocity (m/s, base frame at the step's start) and yaw rate (rad/s) over each
    ``dt`` step of a simulated trajectory (200 Hz samples)."""
    k = int(round(dt * 200))
    x, y, yaw = traj.x[::k], traj.y[::k], traj.yaw[::k]
    dx, dy = np.diff(x), np.diff(y)
    v = (dx * np.cos(yaw[:-1]) + dy * np.sin(yaw[:-1])) / dt
    return v, np.diff(yaw) / dt


def one_drive(world, seconds: float, seed: int, index: int, escape: bool) -> dict:
    from forestdata.simulator import driver as D
    from forestdata.simulator.robot import CommandSource, free_start, simulate_motion
    from forestdata.simulator.simulate import trajectory_rngs

    from forestdata.motion import motion_summary, motion_warnings

    saved = D.ESCAPE_AFTER, D.ESCAPE_TRYING
    if not escape:
        D.ESCAPE_AFTER, D.ESCAPE_TRYING = 10**9, float("inf")
    try:
        rngs = trajectory_rngs(seed, world.site.name, index)
        start = free_start(world, rngs["start"])
        driver = D.TeleopDriver(world, rngs["driver"])
        traj = simulate_motion(world, seconds, start, CommandSource(driver), rngs["robot"])
    finally:
        D.ESCAPE_AFTER, D.ESCAPE_TRYING = saved
    cmd = motion_summary(traj.cmd_v[::2], traj.cmd_w[::2], 0.1)
    true = motion_summary(*true_motion(traj), 0.1)
    return {
        "cmd": cmd,
        "true": true,
        "flagged": bool(motion_warnings(true)),
        "escapes": driver.escapes,
        "cmd_v": traj.cmd_v,
        "cmd_w": traj.cmd_w,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="maple-grove")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--trajectories", type=int, default=8)
    ap.add_argument("--minutes", type=float, default=3.0)
    args = ap.parse_args()
    from forestdata.simulator.world import build_world, load_site

    commit = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    from bench_simulator import machine

    command = " ".join(["python benchmarks/bench_driver_loops.py", *sys.argv[1:]])
    print(
        f"Command: `{command}`. Machine: {machine()}, commit {commit}, {time.strftime('%Y-%m-%d')}"
    )
    print()
    world = build_world(load_site(args.site))
    t0 = time.time()
    rows = []
    for seed in args.seeds:
        for i in range(args.trajectories):
            off = one_drive(world, 60 * args.minutes, seed, i, escape=False)
            on = one_drive(world, 60 * args.minutes, seed, i, escape=True)
            rows.append((seed, i, off, on))
    print(
        "| seed, trajectory | longest back-and-forth (s), commands: without -> with escape | "
        "true motion | share of time (true) | escapes |"
    )
    print("|---|---|---|---|---|")
    for seed, i, off, on in rows:
        if off["true"].longest_oscillation_s > 15 or on["true"].longest_oscillation_s > 15:
            print(
                f"| {seed}, {i} | {off['cmd'].longest_oscillation_s:.1f} -> "
                f"{on['cmd'].longest_oscillation_s:.1f} | {off['true'].longest_oscillation_s:.1f}"
                f" -> {on['true'].longest_oscillation_s:.1f} | "
                f"{100 * off['true'].oscillation_fraction:.0f} % -> "
                f"{100 * on['true'].oscillation_fraction:.0f} % | {on['escapes']} |"
            )
    n = len(rows)
    for label, key in (("without escape", "off"), ("with escape", "on")):
        runs = [r[2] if key == "off" else r[3] for r in rows]
        longest_cmd = max(r["cmd"].longest_oscillation_s for r in runs)
        longest_true = max(r["true"].longest_oscillation_s for r in runs)
        share = np.mean([r["true"].oscillation_fraction for r in runs])
        still = np.mean([r["true"].standstill_fraction for r in runs])
        flagged = sum(r["flagged"] for r in runs)
        print(
            f"\n{label}: {n} drives of {args.minutes:g} min; longest back-and-forth episode "
            f"{longest_cmd:.1f} s (commands), {longest_true:.1f} s (true motion); mean share "
            f"{100 * share:.1f} %; mean standstill {100 * still:.1f} %; flagged by info "
            f"{flagged}"
        )
    changed = sum(not np.array_equal(off["cmd_v"], on["cmd_v"]) for _, _, off, on in rows)
    escapes = sum(on["escapes"] for _, _, _, on in rows)
    print(
        f"\n{escapes} escapes in {sum(on['escapes'] > 0 for *_, on in rows)} drives; "
        f"{changed} of {n} drives changed by the escape; {time.time() - t0:.0f} s wall"
    )


if __name__ == "__main__":
    main()
