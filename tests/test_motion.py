"""The motion detector (``forestdata.motion``) on constructed command sequences, the simulated
driver's escape from a loop beside a trunk, and ``forestdata info``'s motion warning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from forestdata.simulator import driver as D
from forestdata.simulator.robot import CommandSource, simulate_motion
from synthetic import make_episode
from test_simulator_physics import flat_world

from forestdata.dataset import write_dataset
from forestdata.geometry import quat_from_yaw
from forestdata.info import summarize
from forestdata.motion import (
    OSCILLATION_EPISODE_WARN,
    measured_motion,
    motion_summary,
    motion_warnings,
)
from forestdata.schema import DT, MODALITIES, Schema


def segments(*parts: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Forward velocity (m/s) and yaw rate (rad/s) on the 0.1 s grid from (seconds, v, w)."""
    v = np.concatenate([np.full(round(s / DT), a) for s, a, _ in parts])
    w = np.concatenate([np.full(round(s / DT), b) for s, _, b in parts])
    return v, w


def test_standstill_is_flagged():
    v, w = segments((10, 0.5, 0.0), (110, 0.0, 0.0), (60, 0.8, 0.1))
    s = motion_summary(v, w, DT)
    assert s.standstill_fraction == pytest.approx(110 / 180)
    assert s.oscillation_episodes == 0
    assert len(motion_warnings(s)) == 1 and "standstill" in motion_warnings(s)[0]
    # frames without data do not count: the same standstill over invalid frames is not flagged
    valid = np.ones(len(v), bool)
    valid[100:1200] = False
    assert motion_summary(v, w, DT, valid).standstill_fraction == 0.0


def test_the_loop_of_issue_24_is_flagged():
    """160 s of forward +-0.25 m/s and yaw +-0.5 rad/s alternating every 2 s, in 3 minutes."""
    rock = [(2.0, 0.25, 0.5), (2.0, -0.25, -0.5)] * 40
    v, w = segments((10, 0.8, 0.0), *rock, (10, 0.8, 0.0))
    s = motion_summary(v, w, DT)
    assert s.oscillation_episodes == 1
    assert s.longest_oscillation_s == pytest.approx(158.0, abs=0.2)  # first to last reversal
    assert s.oscillation_fraction == pytest.approx(158.0 / 180.0, abs=0.01)
    assert s.standstill_fraction == 0.0
    (warning,) = motion_warnings(s.record())
    assert "back-and-forth" in warning and "158 s" in warning


def test_normal_driving_is_not_flagged():
    """Cruise, curves, a turn in place, a stop, a short reverse and one back-off at a trunk
    (two reversals each), with stick noise inside the dead band at standstill."""
    v, w = segments(
        (8, 0.8, 0.05),
        (4, 0.5, 0.6),
        (3, 0.0, 0.8),
        (4, 0.0, 0.0),
        (1.5, -0.3, 0.0),
        (9, 0.7, -0.1),
        (1.5, -0.25, 0.4),
        (6, 0.6, 0.0),
        (3, 0.0, 0.0),
        (10, 0.9, 0.0),
    )
    v = v + np.random.default_rng(0).uniform(-0.03, 0.03, len(v)) * (np.abs(v) < 0.01)
    s = motion_summary(v, w, DT)
    assert s.oscillation_episodes == 0 and s.oscillation_fraction == 0.0
    assert s.standstill_fraction == pytest.approx(7 / 50, abs=0.01)
    assert motion_warnings(s) == []
    # two forward-and-back cycles within OSCILLATION_MAX_GAP make an episode, one does not
    v2, w2 = segments((5, 0.8, 0), (1.5, -0.3, 0), (3, 0.5, 0), (1.5, -0.3, 0), (5, 0.8, 0))
    assert motion_summary(v2, w2, DT).oscillation_episodes == 1
    assert motion_summary(v2, w2, DT).longest_oscillation_s < OSCILLATION_EPISODE_WARN


def test_measured_motion_reads_the_dataset_features():
    """The converter's features: base-frame velocity and the rotation over one frame."""
    v, w = segments((20, 0.0, 0.0), (10, 0.5, 0.3))
    linear = np.stack([v, np.zeros_like(v), np.zeros_like(v)], axis=1)
    angular = np.array([quat_from_yaw(r * DT) for r in w])
    available = np.ones((len(v), len(MODALITIES)), bool)
    s = measured_motion(linear, angular, available, DT)
    assert s == motion_summary(v, w, DT)
    assert s.standstill_fraction == pytest.approx(2 / 3)


def trunk_ahead_drive(seed: int):
    """The loop's situation: inside the border margin of a 40 m site, a trunk straight ahead
    on the line to the site centre; the operator cruises toward it. 120 s of motion."""
    world = dataclasses.replace(
        flat_world("rock"), trunks=np.array([[7.0, 20.0, 0.14]]), trunk_height=np.array([10.0])
    )
    driver = D.TeleopDriver(world, np.random.default_rng(seed))
    driver.behaviour, driver.goal, driver.until = "cruise", (0.6, 0.0), 1e9
    rng = np.random.default_rng(seed)
    traj = simulate_motion(world, 120.0, (5.0, 20.0, 0.0), CommandSource(driver), rng)
    return motion_summary(traj.cmd_v[::2], traj.cmd_w[::2], DT), traj


@pytest.mark.parametrize("seed", [1, 3])
def test_driver_escapes_a_trunk_straight_ahead(seed, monkeypatch):
    summary, traj = trunk_ahead_drive(seed)
    assert summary.longest_oscillation_s < 15.0, summary
    assert np.hypot(traj.x - 7.0, traj.y - 20.0).max() > 10.0  # it drove away
    assert motion_warnings(summary) == []
    # without the escape the same drive loops beside the trunk (the bug of issue 24)
    monkeypatch.setattr(D, "ESCAPE_AFTER", 10**6)
    monkeypatch.setattr(D, "ESCAPE_TRYING", float("inf"))
    looping, traj = trunk_ahead_drive(seed)
    assert looping.longest_oscillation_s > 45.0, looping
    assert np.hypot(traj.x - 7.0, traj.y - 20.0).max() < 5.0
    assert motion_warnings(looping)


def test_info_warns_of_a_standstill_trajectory(tmp_path):
    schema = Schema(image_size=16, heightmap_cells=8)
    n = 60
    moving, still = make_episode(schema, n, 0, "moving-00"), make_episode(schema, n, 1, "still-01")
    v, w = segments((6, 0.6, 0.1))
    moving.frames["observation.velocity.linear"][:] = np.stack([v, 0 * v, 0 * v], 1)
    moving.frames["observation.velocity.angular"][:] = [quat_from_yaw(r * DT) for r in w]
    still.frames["observation.velocity.linear"][:] = 0.0
    still.frames["observation.velocity.angular"][:] = [1.0, 0.0, 0.0, 0.0]
    root = write_dataset(tmp_path / "ds", [moving, still], schema)
    text = summarize(root)
    warnings = [line for line in text.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, text
    assert "'still-01'" in warnings[0] and "mostly standstill (100 % of the frames" in warnings[0]


def test_conversion_summary_names_the_flagged_trajectory():
    from forestdata.conversion.summary import TrajectoryLabels, format_summary

    v, w = segments((30, 0.0, 0.0), (10, 0.5, 0.0))
    flagged = motion_summary(v, w, DT).record()
    rows = [
        TrajectoryLabels(f"t-{i}", "x.bag", 400, {"imu": 1.0}, 1.0, 1.0, motion=m)
        for i, m in enumerate([flagged, {}])
    ]
    motion_lines = [s for s in format_summary(rows).splitlines() if "motion:" in s]
    assert motion_lines == [f"  motion: t-0: {motion_warnings(flagged)[0]}"]


def test_driver_escapes_after_trying_without_progress(monkeypatch):
    """Pushing forward for ``ESCAPE_TRYING`` s while circling within 1 m of one spot (fast
    enough that the 2 s stuck rule never fires, no trunk, far from the border): an escape."""
    world = flat_world("rock")

    def first_escape(steps: int) -> float | None:
        driver = D.TeleopDriver(world, np.random.default_rng(0))
        driver.behaviour, driver.goal, driver.until = "cruise", (0.6, 0.0), 1e9
        for k in range(steps):
            t = k / D.CMD_RATE
            a = 0.4 * t  # rad: 0.4 m/s around a circle of 1 m radius about (20, 20)
            driver.command(t, 20.0 + np.cos(a), 20.0 + np.sin(a), a + np.pi / 2)
            if driver.behaviour == "escape":
                return t
        return None

    t = first_escape(int(60 * D.CMD_RATE))
    assert t == pytest.approx(D.ESCAPE_TRYING, abs=0.2)
    monkeypatch.setattr(D, "ESCAPE_TRYING", float("inf"))
    assert first_escape(int(60 * D.CMD_RATE)) is None
