"""Sampling model-predictive control: MPPI that follows a reference path with a dynamics model.

Frames and units: the map frame (x, y in m; yaw in rad, counter-clockwise from x). A command
is ``(linear m/s, angular rad/s)``, held over one period ``dt`` (0.1 s, the dataset grid). A
plan is ``H`` commands ``a_t..a_{t+H-1}``; a rollout of it gives the poses at ``t+1..t+H``.

Each ``Planner.plan`` call (one control period, 10 Hz): perturb the nominal plan with Gaussian
noise into ``candidates`` command sequences (the nominal itself and a standstill among them),
roll each out with the model (``rollout``: commands ``(N, H, 2)`` -> positions ``(N, H, 2)``),
score them (cross-track distance to the path, progress along it, trunks, effort) and average
them with weights ``exp(-(cost - min) / temperature)`` (MPPI). The first command is applied;
the plan, shifted by one period, is the next call's nominal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from forestdata.errors import InputError

#: ``rollout(actions (N, H, 2)) -> positions (N, H, 2)``: the map-frame positions at
#: ``t+1..t+H`` under each candidate.
Rollout = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlannerSettings:
    """MPPI's sampling and cost. Costs are per candidate, summed over the horizon's steps."""

    candidates: int = 512
    horizon: int = 30  # steps of ``dt`` (3 s)
    dt: float = 0.1  # s
    speed: tuple[float, float] = (-0.3, 1.0)  # m/s, command limits
    max_turn: float = 1.0  # rad/s
    noise: tuple[float, float] = (0.3, 0.6)  # std of the perturbations, m/s and rad/s
    correlation: float = 0.85  # of a perturbation from one step to the next (smooth swerves)
    temperature: float = 0.5  # MPPI's lambda, cost units
    track: float = 0.5  # per m^2 of cross-track distance, per step
    progress: float = 10.0  # per m of progress along the path over the horizon
    goal: float = 4.0  # per m from the goal at the horizon's end, once it is within reach
    trunk: float = 200.0  # per step closer than ``clearance`` to a trunk's bark
    clearance: float = 0.7  # m, bark to robot centre: the simulated robot's 0.5 m footprint + 0.2
    effort: float = 0.05  # per (rad/s)^2 of turning and (m/s)^2 of speed change, per step


class ReferencePath:
    """A polyline of map-frame waypoints ``(M, 2)`` m, resampled every ``spacing`` m so that
    the nearest sample gives the cross-track distance and the arc length ``s`` (m)."""

    def __init__(self, waypoints: np.ndarray, spacing: float = 0.05) -> None:
        waypoints = np.asarray(waypoints, dtype=np.float64)
        if waypoints.ndim != 2 or waypoints.shape[1] != 2 or len(waypoints) < 2:
            raise InputError(f"a path needs at least 2 waypoints (x, y), got {waypoints.shape}")
        if not np.isfinite(waypoints).all():
            raise InputError("a path's waypoints must be finite numbers")
        seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        if s[-1] <= 0:
            raise InputError("a path must have a length (its waypoints are all the same)")
        self.waypoints, self.length = waypoints, float(s[-1])
        self.s = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / spacing)) + 1))
        self.points = np.stack([np.interp(self.s, s, waypoints[:, i]) for i in (0, 1)], 1)
        self.tree = cKDTree(self.points)

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cross-track distance (m) and arc length (m) of the nearest path point, per point."""
        xy = np.asarray(xy, dtype=np.float64)
        dist, idx = self.tree.query(xy.reshape(-1, 2))
        return dist.reshape(xy.shape[:-1]), self.s[idx].reshape(xy.shape[:-1])


def read_path(path: Path) -> ReferencePath:
    """A path file: rows ``x,y`` in m (map frame), comma- or space-separated, ``#`` comments."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such path file")
    try:
        text = path.read_text().replace(",", " ")
        rows = [line.split("#")[0].split() for line in text.splitlines()]
        waypoints = np.array([[float(v) for v in r] for r in rows if r], dtype=np.float64)
    except ValueError as e:
        raise InputError(f"{path}: a path file holds rows 'x, y' in m ({e})") from e
    if waypoints.ndim != 2 or waypoints.shape[1] != 2:
        raise InputError(f"{path}: a path file holds rows 'x, y' in m, 2 numbers a row")
    try:
        return ReferencePath(waypoints)
    except InputError as e:
        raise InputError(f"{path}: {e}") from e


class Planner:
    """MPPI over ``settings.candidates`` command sequences (module docstring); ``trunks``
    ``(K, 3)``: x, y, radius (m) of the trunks to keep clear of."""

    def __init__(
        self,
        path: ReferencePath,
        trunks: np.ndarray,
        settings: PlannerSettings | None = None,
        seed: int = 0,
    ) -> None:
        self.path, self.settings = path, settings or PlannerSettings()
        self.trunks = np.asarray(trunks, dtype=np.float64).reshape(-1, 3)
        self.rng = np.random.default_rng(seed)
        self.nominal = np.zeros((self.settings.horizon, 2))
        self.applied = np.zeros(2)  # the command of the last ``plan``

    def candidates(self) -> np.ndarray:
        """``(N, H, 2)`` command sequences: the nominal, a standstill, constant arcs (5 speeds
        x 9 turn rates: a way out of a local minimum such as a trunk ahead), the rest the
        nominal perturbed."""
        st = self.settings
        white = self.rng.normal(size=(st.candidates, st.horizon, 2))
        noise = np.empty_like(white)  # AR(1) in time, unit variance at every step
        noise[:, 0] = white[:, 0]
        for k in range(1, st.horizon):
            noise[:, k] = st.correlation * noise[:, k - 1]
            noise[:, k] += np.sqrt(1 - st.correlation**2) * white[:, k]
        noise *= np.asarray(st.noise)
        noise[0] = 0.0
        actions = self.nominal[None] + noise
        actions[1] = 0.0
        arcs = np.stack(
            np.meshgrid(
                np.linspace(0.2, 1.0, 5) * st.speed[1], np.linspace(-1, 1, 9) * st.max_turn
            ),
            -1,
        ).reshape(-1, 1, 2)
        actions[2 : 2 + len(arcs)] = arcs
        actions[..., 0] = np.clip(actions[..., 0], *st.speed)
        actions[..., 1] = np.clip(actions[..., 1], -st.max_turn, st.max_turn)
        return actions

    def costs(self, xy: np.ndarray, actions: np.ndarray, position: np.ndarray) -> np.ndarray:
        """The cost of each candidate ``(N,)`` from its positions ``(N, H, 2)``."""
        st = self.settings
        dist, s = self.path.project(xy)
        _, s0 = self.path.project(position[None])
        cost = st.track * np.square(dist).sum(1)
        cost -= st.progress * (np.minimum(s[:, -1], self.path.length) - s0[0])
        reach = st.speed[1] * st.horizon * st.dt
        to_goal = np.linalg.norm(xy[:, -1] - self.path.goal, axis=1)
        if self.path.length - s0[0] < reach:
            cost += st.goal * to_goal
        cost += st.trunk * self._trunk_steps(xy, position, reach)
        before = np.broadcast_to(self.applied, (len(xy), 1, 2))
        change = np.diff(np.concatenate([before, actions], 1), axis=1)
        cost += st.effort * (np.square(actions[..., 1]).sum(1) + np.square(change[..., 0]).sum(1))
        return cost

    def _trunk_steps(self, xy: np.ndarray, position: np.ndarray, reach: float) -> np.ndarray:
        """Steps of each candidate closer than ``clearance`` to a trunk's bark ``(N,)``."""
        near = self.trunks[
            np.linalg.norm(self.trunks[:, :2] - position, axis=1)
            < reach + self.settings.clearance + self.trunks[:, 2]
        ]
        if not len(near):
            return np.zeros(len(xy))
        gap = np.linalg.norm(xy[:, :, None, :] - near[:, :2], axis=-1) - near[:, 2]
        return (gap < self.settings.clearance).any(-1).sum(1)

    def plan(self, position: np.ndarray, rollout: Rollout) -> np.ndarray:
        """The command ``(2,)`` to apply now, from the robot's map-frame ``position`` (2,) and
        the model's ``rollout``; updates the nominal plan."""
        actions = self.candidates()
        xy = np.asarray(rollout(actions), dtype=np.float64)
        cost = self.costs(xy, actions, np.asarray(position, dtype=np.float64)[:2])
        weights = np.exp(-(cost - cost.min()) / self.settings.temperature)
        plan = np.tensordot(weights / weights.sum(), actions, axes=1)
        self.nominal = np.concatenate([plan[1:], plan[-1:]])
        self.applied = plan[0]
        return plan[0]
