"""``forestdata drive``: a zoo model plans the simulated robot's commands in closed loop.

The data flow of one control period (0.1 s, 10 Hz):

    simulator step (command) -> sensor messages -> online front end -> dataset frames
      -> the model's OnlineModel (observe) -> MPPI (Planner.plan: N candidates, rollout)
      -> the next command

Time indices: the front end completes frame ``f`` once the first scan after ``f`` has been
registered (``conversion/online.py``), so at time ``t`` its newest frame is one or two
periods older than ``t``. Frame ``f``'s action ``a_f`` is the command in effect at ``f``; that
command and the ones applied after it (``pending``) are rolled out first, then the
candidates, so that the candidates' poses are those of ``t + dt ..``. Poses: the front end's
causal odometry starts in the frame of the robot's first pose; the simulator's start pose
(what a robot knows from its localisation when it starts) maps it to the site's map frame,
where the path is.

The robot is scored on the simulator's ground truth: cross-track distance to the path
(median, 95th percentile), time to the goal, collisions with trunks, stalls, and the planning
latency of each step.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from forestdata.errors import InputError
from forestdata.planning import Planner, PlannerSettings, ReferencePath, read_path

#: Within this distance (m) of the path's end, the goal is reached.
GOAL_TOLERANCE_M = 0.5
#: The front end must give its first frame within this time (s) of the start.
FIRST_FRAME_S = 1.0


@dataclass
class DriveResult:
    """What a drive measured (ground truth), in SI units; ``latency_ms``: per planning step."""

    model: str
    site: str
    seed: int
    seconds: float
    reached_goal: bool
    time_to_goal_s: float | None
    cross_track_median_m: float
    cross_track_p95_m: float
    collisions: int  # collision events (steps entering contact with a trunk)
    stalls: int  # stall events
    latency_median_ms: float
    latency_p95_ms: float
    latency_max_ms: float
    path_length_m: float
    driven: list[list[float]] = field(default_factory=list)  # x, y per step (map frame)
    latency_ms: list[float] = field(default_factory=list)  # per planning step


def default_path(world, start: np.ndarray, seed: int, length: float = 20.0) -> ReferencePath:
    """The reference path of a site chosen by ``seed``: ``length`` m from the start pose
    ``(x, y, yaw)``, a gentle curve (curvature drawn from the seed), its waypoints pushed at
    least 1.0 m from every trunk's bark and kept 3 m inside the map."""
    rng = np.random.default_rng(seed)
    curvature = rng.uniform(-0.04, 0.04)  # 1/m
    s = np.linspace(0.0, length, int(length) + 1)
    yaw = start[2] + curvature * s
    xy = start[:2] + np.cumsum(np.stack([np.cos(yaw), np.sin(yaw)], 1) * np.gradient(s)[:, None], 0)
    xy -= xy[0] - start[:2]
    for _ in range(3):  # a waypoint pushed off one trunk may come close to another
        for x, y, r in world.trunks:
            d = xy - (x, y)
            dist = np.linalg.norm(d, axis=1)
            close = (dist < r + 1.0) & (np.arange(len(xy)) > 0)
            xy[close] = (x, y) + d[close] / np.maximum(dist[close, None], 1e-6) * (r + 1.0)
    return ReferencePath(np.clip(xy, 3.0, world.size - 3.0))


def check_path_on_map(path: ReferencePath, world) -> None:
    """A path whose waypoints leave the site's map is an ``InputError`` naming the first."""
    off = np.flatnonzero((path.waypoints < 0).any(1) | (path.waypoints > world.size).any(1))
    if len(off):
        x, y = path.waypoints[off[0]]
        raise InputError(
            f"the path leaves the map at waypoint {off[0]} ({x:.1f}, {y:.1f}) m: the site "
            f"'{world.site.name}' spans 0..{world.size:.0f} m in x and y"
        )


class ModelRollout:
    """The planner's ``rollout`` through a zoo model's ``OnlineModel``: velocities integrated
    from the newest frame's pose, the pending commands first (module docstring)."""

    def __init__(self, online, horizon: int, dt: float) -> None:
        self.online, self.horizon, self.dt = online, horizon, dt
        self.pending: deque = deque()  # (bag time s, command) applied since the newest frame
        self.position = np.zeros(3)
        self.orientation = np.array([1.0, 0.0, 0.0, 0.0])

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        import torch

        from forestdata.models.distributions import integrate_poses

        n, h = actions.shape[:2]
        lag = len(self.pending)
        if lag:
            commands = np.asarray([u for _, u in self.pending])
            past = np.broadcast_to(commands[None], (n, lag, 2))
            full = np.concatenate([past, actions[:, : h - lag]], 1)
        else:
            full = actions
        lin, rot = self.online.rollout(torch.as_tensor(full, dtype=torch.float32))
        p = torch.as_tensor(self.position, dtype=torch.float32).expand(n, 3)
        q = torch.as_tensor(self.orientation, dtype=torch.float32).expand(n, 4)
        xy = integrate_poses(p, q, lin, rot, self.dt)[0][..., :2].numpy()
        xy = xy[:, lag:]
        if lag:  # the candidates' last ``lag`` steps are not rolled out: hold their end
            xy = np.concatenate([xy, np.repeat(xy[:, -1:], lag, 1)], 1)
        return xy


def _pose_to_map(start: np.ndarray, position: np.ndarray, orientation: np.ndarray):
    """A pose in the odometry frame (its origin: the start pose) in the map frame."""
    from forestdata.geometry import quat_from_yaw, quat_mul, rot_z

    p = np.r_[start[:2], 0.0] + rot_z(start[2]) @ np.asarray(position, dtype=np.float64)
    return p, quat_mul(quat_from_yaw(start[2]), orientation)


def drive(
    model: str | Path,
    site: str,
    out: Path,
    path_file: Path | None = None,
    seconds: float = 60.0,
    seed: int = 0,
    condition: str = "all",
    settings: PlannerSettings | None = None,
    overwrite: bool = False,
    sim_settings=None,
) -> DriveResult:
    """Drive ``site``'s robot with ``model`` (a baseline name or a trained folder) along the
    path (``path_file``, else ``default_path``) for at most ``seconds``; writes ``out``:
    ``bag/`` (the run, as ``forestdata simulate`` writes it), ``drive.png`` (the
    reference and driven paths) and ``metrics.json`` (``DriveResult``). ``sim_settings``: the
    simulator's ``SimSettings`` (sensors, faults; default: what ``forestdata simulate``
    writes). Nothing is written when the drive fails."""
    from forestdata.conversion.online import OnlineFrontEnd
    from forestdata.models.config import CONDITIONS
    from forestdata.models.evaluate import predictor_of
    from forestdata.simulator.stepper import SteppedSimulation

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    if condition not in CONDITIONS:
        raise InputError(f"unknown condition '{condition}' (one of {', '.join(CONDITIONS)})")
    settings = settings or PlannerSettings()
    predictor = predictor_of(model)
    _check_decodes_velocities(predictor, model)
    online = predictor.online(CONDITIONS[condition])
    sim = SteppedSimulation(site, seed=seed, duration=seconds + 1.0, settings=sim_settings)
    start = sim.start
    path = read_path(path_file) if path_file else default_path(sim.world, start, seed)
    check_path_on_map(path, sim.world)
    planner = Planner(path, sim.world.trunks, settings, seed)
    front = OnlineFrontEnd("simulator")
    rollout = ModelRollout(online, settings.horizon, settings.dt)
    log = _run(sim, front, online, planner, rollout, start, seconds)
    out.mkdir(parents=True, exist_ok=True)
    write_run(sim, out / "bag", site)
    result = _score(log, path, str(model), site, seed)
    (out / "metrics.json").write_text(json.dumps(asdict(result), indent=1))
    plot_drive(out / "drive.png", path, np.asarray(result.driven), sim.world, result)
    return result


def write_run(sim, folder: Path, site: str) -> list[Path]:
    """The driven run as ``forestdata simulate`` writes it: the bag(s) and ``sites.yaml``
    (so that ``forestdata convert FOLDER`` converts it)."""
    import yaml

    paths = sim.write_bag(folder)
    entry = {sim.name: {"site": site, "trajectory": f"drive-{sim.name}"}}
    (folder / "sites.yaml").write_text(yaml.safe_dump(entry, sort_keys=True))
    return paths


def _check_decodes_velocities(predictor, model) -> None:
    known = getattr(predictor, "modalities", None)
    if known is not None and not {"linear_velocity", "angular_velocity"} <= set(known):
        raise InputError(
            f"{model}: the model does not decode both velocities (it knows {sorted(known)}); "
            "a planner needs them"
        )


def _run(sim, front, online, planner, rollout, start, seconds) -> dict:
    """The closed loop (module docstring); returns the per-step truth and latencies."""
    from forestdata.loader import window_of_frames

    dt = planner.settings.dt
    log = {"xy": [], "collided": [], "stalled": [], "latency": [], "time": []}
    command, n_frames = np.zeros(2), 0
    while sim.time < seconds - 1e-9:
        frames = front.frames()
        if frames:
            online.observe(window_of_frames(frames))
            n_frames += len(frames)
            newest = front.grid_start + (n_frames - 1) * dt  # the newest frame's bag time, s
            while rollout.pending and rollout.pending[0][0] <= newest - dt + 1e-6:
                rollout.pending.popleft()
            rollout.position, rollout.orientation = _pose_to_map(
                start, frames[-1]["pose.position"], frames[-1]["pose.orientation"]
            )
        if not n_frames and sim.time >= FIRST_FRAME_S:
            raise InputError(
                f"the drive cannot start: no sensor frame within the first {FIRST_FRAME_S:.0f} s"
            )
        t0 = time.perf_counter()
        if n_frames:
            command = planner.plan(rollout.position[:2], rollout)  # the causal pose, not truth
            log["latency"].append(time.perf_counter() - t0)
        rollout.pending.append((sim.clock_start + sim.time, np.array(command)))
        step = sim.step((float(command[0]), float(command[1])))
        for msg in step.messages:
            front.push(msg)
        log["xy"].append(step.position[:2].tolist())
        log["collided"].append(step.collided)
        log["stalled"].append(step.stalled)
        log["time"].append(sim.time)
        if np.linalg.norm(step.position[:2] - planner.path.goal) < GOAL_TOLERANCE_M:
            break
    return log


def _events(flags: list[bool]) -> int:
    f = np.asarray(flags, dtype=bool)
    return int(np.sum(f & ~np.r_[False, f[:-1]]))


def _score(log: dict, path: ReferencePath, model: str, site: str, seed: int) -> DriveResult:
    xy = np.asarray(log["xy"])
    dist, _ = path.project(xy)
    to_goal = np.linalg.norm(xy - path.goal, axis=1)
    reached = np.flatnonzero(to_goal < GOAL_TOLERANCE_M)
    lat = np.asarray(log["latency"]) * 1000.0 if log["latency"] else np.zeros(1)
    return DriveResult(
        model=model,
        site=site,
        seed=seed,
        seconds=float(log["time"][-1]),
        reached_goal=bool(len(reached)),
        time_to_goal_s=float(log["time"][reached[0]]) if len(reached) else None,
        cross_track_median_m=float(np.median(dist)),
        cross_track_p95_m=float(np.percentile(dist, 95)),
        collisions=_events(log["collided"]),
        stalls=_events(log["stalled"]),
        latency_median_ms=float(np.median(lat)),
        latency_p95_ms=float(np.percentile(lat, 95)),
        latency_max_ms=float(lat.max()),
        path_length_m=path.length,
        driven=xy.round(3).tolist(),
        latency_ms=lat.round(2).tolist(),
    )


def plot_drive(png: Path, path: ReferencePath, driven: np.ndarray, world, result) -> None:
    """The reference and the driven path over the trunks near them, in the map frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    pts = np.concatenate([path.points, driven.reshape(-1, 2)])
    lo, hi = pts.min(0) - 3, pts.max(0) + 3
    for x, y, r in world.trunks:
        if lo[0] < x < hi[0] and lo[1] < y < hi[1]:
            ax.add_patch(plt.Circle((x, y), r, color="saddlebrown"))
    ax.plot(*path.points.T, "k--", label="reference")
    if len(driven):
        ax.plot(*driven.T, "C0", label=f"driven ({result.model})")
    ax.plot(*path.goal, "k*", ms=12)
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x (m)", ylabel="y (m)")
    ax.set_aspect("equal")
    ax.set_title(
        f"{result.site} seed {result.seed}: cross-track median "
        f"{result.cross_track_median_m:.2f} m, p95 {result.cross_track_p95_m:.2f} m"
    )
    ax.legend(loc="best")
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)
