"""The evaluator against closed forms: baselines on trajectories they model exactly, the
statistics, start frames, applicability of conditions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from forestdata.models.baselines import ConstantVelocityBaseline, ControlBaseline
from forestdata.models.config import CONDITIONS
from forestdata.models.distributions import integrate_poses, yaw_quaternion
from forestdata.models.evaluate import applicable
from forestdata.models.metrics import pose_errors, start_frames, summarize

N, DT = 60, 0.1


def _window(speed: np.ndarray, yaw_rate: np.ndarray, command_scale: float = 1.0) -> dict:
    """An episode following the dataset definitions: frame t's velocity is over (t-dt, t] and
    results from the command a_{t-1}; ``command_scale`` < 1 means the robot lags its command."""
    lin = torch.zeros(N, 3, dtype=torch.float64)
    lin[1:, 0] = torch.as_tensor(speed[:-1])
    rot = yaw_quaternion(torch.as_tensor(np.r_[0.0, yaw_rate[:-1]] * DT))
    p0 = torch.zeros(1, 3, dtype=torch.float64)
    q0 = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)
    pos, ori = integrate_poses(p0, q0, lin[None, 1:], rot[None, 1:], DT)
    action = np.stack([speed, yaw_rate], 1) / command_scale
    available = torch.ones(N, 5, dtype=torch.bool)
    return {
        "action": torch.as_tensor(action, dtype=torch.float32),
        "linear_velocity": lin.float(),
        "angular_velocity": rot.float(),
        "available": available,
        "pose_position": torch.cat([p0, pos[0]]).float(),
        "pose_orientation": torch.cat([q0, ori[0]]).float(),
    }


def test_control_is_exact_when_the_robot_follows_its_command():
    rng = np.random.default_rng(0)
    w = _window(rng.uniform(0.2, 1.0, N), rng.uniform(-0.5, 0.5, N))
    r = pose_errors(ControlBaseline(), w, CONDITIONS["all"], horizon=10)
    assert r["pose_error"].max() < 1e-5 and r["velocity_error"].max() < 1e-5
    # a robot at half its command: control's error at 1 s is half the distance travelled
    w = _window(np.full(N, 1.0), np.zeros(N), command_scale=0.5)
    r = pose_errors(ControlBaseline(), w, CONDITIONS["all"], horizon=10)
    np.testing.assert_allclose(r["pose_error"], 1.0 * 10 * DT, rtol=1e-5)


def test_constant_velocity_is_exact_on_a_constant_arc_and_holds_the_last_measurement():
    w = _window(np.full(N, 0.8), np.full(N, 0.3))
    r = pose_errors(ConstantVelocityBaseline(), w, CONDITIONS["all"], horizon=30)
    assert r["pose_error"].max() < 1e-5
    # with the velocities missing after frame 20, frame 20's measurement is held
    w["available"][21:, :2] = False
    lin, rot = ConstantVelocityBaseline().predict_episode(w, CONDITIONS["all"], np.array([35]), 4)
    torch.testing.assert_close(lin[0], w["linear_velocity"][20].expand(4, 3))
    torch.testing.assert_close(rot[0], w["angular_velocity"][20].expand(4, 4))


def test_start_frames_and_summary():
    s = start_frames(100, 30)
    assert s[0] == 10 and s[-1] == 69  # t + H <= N - 1, after 1 s of context
    e = np.array([1.0, 2.0, 3.0, 4.0])
    st = summarize(e)
    assert st["median"] == 2.5 and st["q1"] == 1.75 and st["q3"] == 3.25
    assert st["mean"] == 2.5 and st["rmse"] == pytest.approx(math.sqrt(7.5)) and st["n"] == 4


def test_applicability():
    assert applicable(ControlBaseline(), CONDITIONS["all"])
    assert not applicable(ControlBaseline(), CONDITIONS["vision"])
    assert not applicable(ConstantVelocityBaseline(), CONDITIONS["vision"])


def test_terrain_transitions():
    """A start is a transition when the terrain class changes in ``[t, t+H]``."""
    from forestdata.models.metrics import terrain_transitions

    np.testing.assert_array_equal(
        terrain_transitions(np.array([0, 0, 0, 1, 1, 1, 1, 0]), np.array([0, 1, 2, 3, 5]), 2),
        [False, True, True, False, True],
    )


def test_terrain_windows():
    """Ahead: the class changes in ``(t, t+H]``; behind: no change ahead, one in
    ``(t-H, t]``; steady: neither (codes: the index in ``SPLITS``)."""
    from forestdata.models.metrics import SPLITS, terrain_windows

    terrain = np.array([0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    codes = terrain_windows(terrain, np.array([0, 1, 2, 3, 4, 5, 6]), 2)
    names = [SPLITS[c] for c in codes]
    assert names == ["steady", "ahead", "ahead", "behind", "behind", "steady", "steady"]
