"""The steppable simulator (``SteppedSimulation``): the simulator's physics and sensors driven one
control period at a time (a few simulated seconds each, low-resolution lidar)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from forestdata.simulator import SimSettings, SteppedSimulation
from forestdata.simulator.bag import make_typestore
from forestdata.simulator.lidar import LidarSettings
from forestdata.simulator.robot import RATE, CommandSource, free_start, simulate_motion
from forestdata.simulator.simulate import (
    draw_noise,
    sample_signals,
    simulate_drive,
    trajectory_rngs,
)
from forestdata.simulator.stepper import LOOKAHEAD
from forestdata.simulator.world import SiteConfig, build_world, load_site

from forestdata.errors import InputError

FAST = SimSettings(lidar=LidarSettings(column_step=16))
FLAT = SiteConfig(
    name="flat-stepper",
    size_m=40.0,
    hill_amplitude_m=0.0,
    roughness_m=0.0,
    mix={"packed_soil": 1.0},
    tree_density=0,
    rock_density=0,
    branch_density=0,
)


def test_steps_are_the_physics_of_simulate_motion_and_follow_the_driver():
    """Exactly simulate_motion's motion under the same piecewise-constant commands; replaying
    the built-in driver's commands (20 Hz, a step holds one per 0.1 s) stays near ``simulate``'s
    drive for the same seed (its start pose included)."""
    site = load_site("maple-grove")
    world = build_world(site)
    drive = simulate_drive(world, 4.0, seed=0, index=0)
    sim = SteppedSimulation("maple-grove", seed=0, settings=FAST, duration=4.0)
    steps = [sim.step((drive.cmd_v[2 * k], drive.cmd_w[2 * k])) for k in range(40)]
    ends = np.arange(1, 41) * 20  # the trajectory row at the end of each period
    assert sim.time == pytest.approx(4.0)
    got = np.array([s.position for s in steps])
    assert np.abs(got[:, :2] - drive.position()[ends, :2]).max() < 0.05

    held = [(drive.cmd_v[2 * k], drive.cmd_w[2 * k]) for k in range(40)] + [(0.0, 0.0)]
    rngs = trajectory_rngs(0, site.name, 0)
    same = simulate_motion(
        world,
        4.0,
        free_start(world, rngs["start"]),
        CommandSource(fixed=lambda t: held[int(t * RATE + 1e-6) // 20]),
        rngs["robot"],
    )
    np.testing.assert_array_equal(got, same.position()[ends])


def test_constant_forward_command_moves_forward_by_v_t_on_flat_ground():
    sim = SteppedSimulation(FLAT, start=(10.0, 20.0, 0.0), settings=FAST, duration=5.0)
    steps = [sim.step((0.6, 0.0)) for _ in range(50)]
    dx = steps[-1].position[0] - steps[9].position[0]  # 1 s to 5 s: past the controller's lag
    assert dx == pytest.approx(0.6 * 4.0, rel=0.03)
    assert abs(steps[-1].position[1] - 20.0) < 0.02
    assert steps[-1].linear_velocity[0] == pytest.approx(0.6, rel=0.03)
    assert steps[-1].orientation == pytest.approx([1, 0, 0, 0], abs=1e-3)
    assert steps[-1].terrain == "packed_soil"
    assert not any(s.collided or s.stalled for s in steps)


def test_step_messages_are_the_bag_and_the_whole_trajectory_sensors(tmp_path):
    """The messages of the steps are, in order, those ``write_bag`` writes (read back with the
    converter's reader); their IMU and truth values are those the whole-trajectory sampling
    (``simulate``'s) gives for the stepped motion."""
    from forestdata.conversion.bag import BagSet

    sim = SteppedSimulation("maple-grove", seed=2, settings=FAST, duration=3.0)
    messages = [m for k in range(30) for m in sim.step((0.5, 0.2 * math.sin(k / 5))).messages]
    stamps = [m.stamp_ns for m in messages]
    assert stamps == sorted(stamps)
    assert all(sim.time * 1e9 > s - stamps[0] >= 0 for s in stamps)
    paths = sim.write_bag(tmp_path / "bags")
    with BagSet(paths) as bags:
        read = [(c.topic, t, bytes(d)) for c, t, d in bags.reader.messages()]
        assert bags.count("/velodyne_packets") == 29  # 0.10008 s scans logged at their ends
    assert sorted(read) == sorted((m.topic, m.stamp_ns, m.data) for m in messages)

    ts = make_typestore("ros1")
    imu = [ts.deserialize_ros1(m.data, m.msgtype) for m in messages if m.topic == "/imu/data"]
    gyro = np.array([[g.x, g.y, g.z] for g in (m.angular_velocity for m in imu)])
    truth = [m for m in messages if m.topic == "/ground_truth/odom"]
    gt_p = [ts.deserialize_ros1(m.data, m.msgtype).pose.pose.position for m in truth]
    # the whole stepped motion (and its last look-ahead), sampled as simulate samples it
    full = sim._motion.trajectory(0, sim._motion.k + LOOKAHEAD)
    noise = draw_noise(sim._times, trajectory_rngs(2, "maple-grove", 0))
    whole = sample_signals(full, sim.world, sim._times, noise)
    np.testing.assert_allclose(gyro, whole.imu_w[: len(gyro)], rtol=0, atol=1e-9)
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in gt_p], whole.gt_p[: len(gt_p)], atol=1e-9)


def test_driving_into_a_trunk_collides_and_stalls():
    world = build_world(load_site("maple-grove"))
    free = [
        (x, y, r)
        for x, y, r in world.trunks
        if 12 < x < world.size - 12
        and 12 < y < world.size - 12
        and len(world.trunks_near(x, y, 4.0)) == 1  # fmt: skip
    ]
    x, y, r = free[0]
    sim = SteppedSimulation("maple-grove", start=(x - r - 1.5, y, 0.0), settings=FAST, duration=6.0)
    steps = [sim.step((0.8, 0.0)) for _ in range(60)]
    hit = [k for k, s in enumerate(steps) if s.collided]
    assert hit and not steps[0].collided
    assert all(s.collided for s in steps[hit[0] + 5 :])
    gap = [math.hypot(s.position[0] - x, s.position[1] - y) - r - 0.5 for s in steps]
    assert min(gap) > -0.01  # the footprint (0.5 m) stops at the bark ...
    assert steps[-1].position[0] < x - r  # ... in front of the trunk
    assert steps[-1].stalled and not steps[hit[0] - 5].stalled


def test_bad_input_is_refused():
    with pytest.raises(InputError, match="unknown site 'no-such-site'"):
        SteppedSimulation("no-such-site")
    with pytest.raises(InputError, match=r"\(75, 10\) m is off the map .*\[0, 60\) m"):
        SteppedSimulation(FLAT.__class__(**{**FLAT.__dict__, "size_m": 60.0}), start=(75, 10, 0))
    sim = SteppedSimulation(FLAT, start=(10.0, 20.0, 0.0), settings=FAST, duration=0.2)
    for bad in ((math.nan, 0.0), (0.5, math.inf), (0.5,), "fast"):
        with pytest.raises(InputError, match="command"):
            sim.step(bad)
    sim.step((0.1, 0.0))
    sim.step((0.1, 0.0))
    with pytest.raises(InputError, match="lasts 0.2 s"):
        sim.step((0.1, 0.0))


def test_the_default_start_is_simulates_for_the_seed():
    world = build_world(load_site("maple-grove"))
    start = free_start(world, trajectory_rngs(5, "maple-grove", 0)["start"])
    sim = SteppedSimulation("maple-grove", seed=5, settings=FAST, duration=0.1)
    assert sim.step((0.0, 0.0)).position[:2] == pytest.approx(start[:2], abs=0.02)  # settling
