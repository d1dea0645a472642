"""MPPI on a kinematic model (the unicycle): it follows a path, stops at its goal, keeps off
trunks; paths from files and their errors."""

from __future__ import annotations

import numpy as np
import pytest

from forestdata.errors import InputError
from forestdata.planning import Planner, PlannerSettings, ReferencePath, read_path

DT = 0.1


def unicycle(pose: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Positions ``(N, H, 2)`` of the unicycle from ``pose`` (x, y, yaw) under ``actions``."""
    n, h = actions.shape[:2]
    x, y, yaw = (np.full(n, v, dtype=float) for v in pose)
    out = np.empty((n, h, 2))
    for k in range(h):
        x = x + actions[:, k, 0] * np.cos(yaw) * DT
        y = y + actions[:, k, 0] * np.sin(yaw) * DT
        yaw = yaw + actions[:, k, 1] * DT
        out[:, k] = np.stack([x, y], 1)
    return out


def drive(planner: Planner, pose: np.ndarray, steps: int) -> np.ndarray:
    poses = [pose.copy()]
    for _ in range(steps):
        cmd = planner.plan(pose[:2], lambda a, p=pose.copy(): unicycle(p, a))
        pose = np.r_[unicycle(pose, cmd[None, None])[0, 0], pose[2] + cmd[1] * DT]
        poses.append(pose.copy())
    return np.asarray(poses)


def test_follows_a_straight_path_to_its_goal_and_stops():
    path = ReferencePath(np.array([[0.0, 0.0], [10.0, 0.0]]))
    poses = drive(Planner(path, np.zeros((0, 3)), seed=1), np.array([0.0, 0.5, 0.0]), 200)
    dist, _ = path.project(poses[:, :2])
    assert np.linalg.norm(poses[-1, :2] - path.goal) < 0.5
    assert np.median(dist[50:]) < 0.15  # the 0.5 m offset at the start is closed
    assert np.linalg.norm(poses[-1, :2] - poses[-10, :2]) < 0.1  # it stands at the goal


def test_goes_around_a_trunk_on_the_path():
    path = ReferencePath(np.array([[0.0, 0.0], [12.0, 0.0]]))
    trunks = np.array([[6.0, 0.05, 0.3]])
    poses = drive(Planner(path, trunks, seed=2), np.array([0.0, 0.0, 0.0]), 220)
    gap = np.linalg.norm(poses[:, :2] - trunks[0, :2], axis=1) - trunks[0, 2]
    assert gap.min() > 0.5  # the simulated robot's footprint radius
    assert np.linalg.norm(poses[-1, :2] - path.goal) < 0.5


def test_candidates_respect_the_limits_and_hold_the_nominal_and_a_standstill():
    st = PlannerSettings(candidates=600)
    planner = Planner(ReferencePath(np.array([[0.0, 0.0], [5.0, 0.0]])), np.zeros((0, 3)), st)
    planner.nominal[:] = (0.5, 0.1)
    a = planner.candidates()
    assert a.shape == (600, st.horizon, 2)
    assert np.all(a[0] == (0.5, 0.1)) and np.all(a[1] == 0.0)
    assert a[..., 0].min() >= st.speed[0] and a[..., 0].max() <= st.speed[1]
    assert np.abs(a[..., 1]).max() <= st.max_turn


def test_path_files_and_their_errors(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("# x, y in m\n0, 0\n3, 4\n")
    path = read_path(f)
    assert path.length == pytest.approx(5.0)
    dist, s = path.project(np.array([[1.5, 2.0], [0.0, 1.0]]))
    assert dist[0] == pytest.approx(0.0, abs=0.05) and s[0] == pytest.approx(2.5, abs=0.05)
    with pytest.raises(InputError, match="no such path file"):
        read_path(tmp_path / "missing.csv")
    f.write_text("0 0 0\n1 1 1\n")
    with pytest.raises(InputError, match="2 numbers a row"):
        read_path(f)
    f.write_text("0, 0\nx, 1\n")
    with pytest.raises(InputError, match="rows 'x, y'"):
        read_path(f)
    f.write_text("1, 1\n1, 1\n")
    with pytest.raises(InputError, match="must have a length"):
        read_path(f)
