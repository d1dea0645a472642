"""Physics, driver, presets and realism of the forest simulator (no sensors, fast)."""

from __future__ import annotations

import numpy as np
import pytest
from forestdata.simulator import terrain as T
from forestdata.simulator.calibration import control_error, summarize
from forestdata.simulator.robot import CommandSource, simulate_motion
from forestdata.simulator.simulate import simulate_drive
from forestdata.simulator.world import SiteConfig, World, build_world, load_site, site_names


def flat_world(cls: str, incline_deg: float = 0.0) -> World:
    site = SiteConfig(
        name=f"flat-{cls}-{incline_deg}",
        size_m=40.0,
        incline_deg=incline_deg,
        incline_direction_deg=0.0,
        hill_amplitude_m=0.0,
        roughness_m=0.0,
        mix={cls: 1.0},
        tree_density=0,
        rock_density=0,
        branch_density=0,
    )
    return build_world(site)


def drive(world: World, v: float, w: float, seconds: float = 8.0, start=(10.0, 20.0, 0.0)):
    return simulate_motion(
        world, seconds, start, CommandSource(fixed=lambda t: (v, w)), np.random.default_rng(0)
    )


def steady(traj, t_from: float = 4.0):
    """Mean planar speed (m/s), yaw rate (rad/s) and wheel surface speed after ``t_from``."""
    m = traj.t > t_from
    vw = traj.velocity_world()
    speed = np.hypot(vw[m, 0], vw[m, 1]).mean()
    yaw_rate = np.gradient(traj.yaw, traj.t)[m].mean()
    wheel = 0.5 * (traj.wheel_left[m] + traj.wheel_right[m]).mean()
    return speed, yaw_rate, wheel


def test_flat_high_traction_tracks_the_command():
    world = flat_world("rock")
    speed, yaw_rate, _ = steady(drive(world, 0.8, 0.0))
    assert speed == pytest.approx(0.8, rel=0.02)
    assert abs(yaw_rate) < 1e-3
    speed, yaw_rate, _ = steady(drive(world, 0.6, 0.3))
    assert speed == pytest.approx(0.6, rel=0.05)
    assert yaw_rate == pytest.approx(0.3, rel=0.25)


def test_commanded_and_achieved_velocity_differ_by_the_controller_lag():
    traj = drive(flat_world("rock"), 0.8, 0.0, seconds=3.0)
    vw = traj.velocity_world()
    k = int(0.2 * 200)  # 0.2 s after a step command the robot is still accelerating
    assert np.hypot(*vw[k, :2]) < 0.6


def test_low_traction_slips_measurably():
    rock_speed, _, rock_wheel = steady(drive(flat_world("rock"), 0.8, 0.0))
    mud_speed, _, mud_wheel = steady(drive(flat_world("mud"), 0.8, 0.0))
    assert mud_wheel == pytest.approx(0.8, rel=0.02)  # the wheels turn as commanded ...
    slip_mud = 1 - mud_speed / mud_wheel
    slip_rock = 1 - rock_speed / rock_wheel
    assert slip_mud > 0.05  # ... but the robot moves measurably slower
    assert slip_mud > 5 * max(slip_rock, 1e-3)
    # turning in place on mud achieves much less than on rock
    _, w_rock, _ = steady(drive(flat_world("rock"), 0.0, 0.8))
    _, w_mud, _ = steady(drive(flat_world("mud"), 0.0, 0.8))
    assert w_mud < 0.75 * w_rock


def test_uphill_slows_and_downhill_speeds_up():
    flat, _, _ = steady(drive(flat_world("moss"), 0.8, 0.0))
    up, _, _ = steady(drive(flat_world("moss", incline_deg=10.0), 0.8, 0.0, start=(10, 20, 0.0)))
    down, _, _ = steady(
        drive(flat_world("moss", incline_deg=10.0), 0.8, 0.0, start=(30, 20, np.pi))
    )
    assert up < flat - 0.03
    assert down > flat


def test_pitch_and_height_follow_the_slope():
    traj = drive(flat_world("rock", incline_deg=10.0), 0.5, 0.0, start=(10, 20, 0.0))
    m = traj.t > 2.0
    # nose up while climbing: negative pitch in the ZYX convention (positive = nose down)
    assert np.degrees(traj.pitch[m]).mean() == pytest.approx(-10.0, abs=0.5)
    assert np.all(np.diff(traj.z[m]) > -1e-4)


def test_a_trunk_stops_the_robot():
    world = flat_world("packed_soil")
    blocked = World(
        **{
            **world.__dict__,
            "trunks": np.array([[15.0, 20.0, 0.3]]),
            "trunk_height": np.array([10.0]),
        }
    )
    traj = drive(blocked, 0.8, 0.0, seconds=10.0)
    limit = 15.0 - 0.3 - traj.params.footprint_radius
    assert traj.x.max() <= limit + 0.01
    assert traj.contact[-200:].all()
    vw = traj.velocity_world()
    assert np.abs(vw[-100:, 0]).max() < 0.02  # stopped ...
    assert traj.wheel_left[-1] == pytest.approx(0.8, rel=0.02)  # ... with the wheels spinning


def test_rough_ground_shakes_the_robot():
    smooth = load_site("terrain-transitions")
    w_smooth = build_world(smooth)
    w_rough = build_world(load_site("hemlock-ridge"))
    rates = []
    for world in (w_smooth, w_rough):
        traj = simulate_drive(world, 30.0, seed=3, index=0)
        rates.append(np.std(np.diff(traj.pitch) * 200.0))
    assert rates[1] > 1.5 * rates[0]


def test_drive_is_deterministic_for_a_seed():
    world = build_world(load_site("maple-grove"))
    a = simulate_drive(world, 10.0, seed=5, index=1)
    b = simulate_drive(world, 10.0, seed=5, index=1)
    c = simulate_drive(world, 10.0, seed=6, index=1)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.cmd_v, b.cmd_v)
    assert not np.allclose(a.x, c.x)


def test_driver_turns_in_place_stops_and_crosses_terrain_classes():
    world = build_world(load_site("terrain-transitions"))
    trajs = [simulate_drive(world, 120.0, seed=0, index=i) for i in range(2)]  # 4 minutes
    v = np.concatenate([t.cmd_v for t in trajs])
    w = np.concatenate([t.cmd_w for t in trajs])
    assert np.mean((v == 0) & (np.abs(w) > 0.3)) > 0.02  # turns in place
    assert np.mean((v == 0) & (w == 0)) > 0.01  # stops
    for traj in trajs:
        assert np.abs(np.diff(traj.cmd_v)).max() <= 0.8 / 20 + 0.1  # ramps (plus stick noise)
        crossings = np.count_nonzero(np.diff(traj.terrain.astype(int)))
        assert crossings >= 8  # frequent terrain-class crossings in two minutes
        assert len(np.unique(traj.terrain)) == 3


# the real robots' 3 s control error: 4-12 % of the distance (a forest drive: 6.4 %); the
# terrain-transitions study site is built for large terrain effects (deep snow slows the robot
# by about 40 %), so its commands are further off
@pytest.mark.parametrize(
    ("name", "upper", "upper_m"), [("maple-grove", 0.18, 0.40), ("terrain-transitions", 0.35, 0.6)]
)
def test_control_error_is_of_the_real_robots_order(name, upper, upper_m):
    world = build_world(load_site(name))
    trajs = [simulate_drive(world, 120.0, seed=0, index=i) for i in range(2)]
    s3 = summarize([control_error(t, world, 3.0) for t in trajs], 3.0)
    s1 = summarize([control_error(t, world, 1.0) for t in trajs], 1.0)
    assert 0.03 < s3["median_relative"] < upper
    assert 0.05 < s3["median_error_m"] < upper_m
    assert s1["median_error_m"] < s3["median_error_m"]
    # a good part of it is explained by what the sensors can see
    assert s3["r2_command_perception"] > s3["r2_command"] + 0.1


def test_presets():
    names = site_names()
    assert {"maple-grove", "terrain-transitions"} <= set(names) and len(names) >= 4
    assert load_site("maple-grove").trajectories >= 8
    tt = load_site("terrain-transitions")
    # its three classes move the robot clearly differently: steady speed at 0.8 m/s commanded
    speeds = [steady(drive(flat_world(k), 0.8, 0.0))[0] for k in tt.stripe_order]
    assert len(speeds) == 3 and max(speeds) / min(speeds) > 1.3, speeds
    # every preset's world has >= 3 terrain classes, trunks, rocks and branches
    for name in names:
        world = build_world(load_site(name))
        assert len(np.unique(world.terrain)) >= 3, name
        assert len(world.trunks) > 5, name
        assert {T.ROCK, T.BRANCH} <= set(np.unique(world.obstacle).tolist()), name


def test_terrain_classes_file_matches_the_code():
    lines = T.CLASSES_FILE.read_text().split()
    assert tuple(lines) == T.TERRAIN_NAMES


def test_bad_site_files_name_the_problem(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nslopee: 3\n")
    with pytest.raises(ValueError, match="bad.yaml.*slopee"):
        load_site(bad)
    bad.write_text("name: x\nmix: {lava: 1.0}\n")
    with pytest.raises(ValueError, match="lava"):
        load_site(bad)
    with pytest.raises(ValueError, match="unknown site"):
        load_site("no-such-site")


def test_imu_reads_gravity_rates_and_vibration():
    from forestdata.simulator.simulate import imu_samples

    world = flat_world("rock", incline_deg=10.0)
    traj = drive(world, 0.5, 0.3, seconds=6.0, start=(20, 20, 0.0))
    times = np.arange(3.0, 6.0, 0.01)
    q, gyro, acc = imu_samples(traj, world, times, np.random.default_rng(0))
    assert np.linalg.norm(acc, axis=1).mean() == pytest.approx(9.81, abs=0.15)
    # on a 10 deg slope gravity shows on the body x/y axes: |f_xy| = g sin(10 deg)
    assert np.hypot(acc[:, 0], acc[:, 1]).mean() == pytest.approx(
        9.81 * np.sin(np.radians(10)), abs=0.3
    )
    true_rate = np.gradient(traj.yaw, traj.t)[(traj.t >= 3.0)].mean()
    assert gyro[:, 2].mean() == pytest.approx(true_rate, abs=0.02)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    # rough ground shakes the accelerometer
    stds = []
    for name in ("terrain-transitions", "hemlock-ridge"):
        w = build_world(load_site(name))
        tr = simulate_drive(w, 20.0, seed=1, index=0)
        t = np.arange(0.0, 20.0, 0.01)
        stds.append(imu_samples(tr, w, t, np.random.default_rng(0))[2][:, 2].std())
    assert stds[1] > 1.3 * stds[0]


def test_wheel_odometry_is_wrong_under_slip():
    from forestdata.simulator.simulate import wheel_odometry

    out = {}
    for cls in ("rock", "mud"):
        traj = drive(flat_world(cls), 0.8, 0.0, seconds=8.0)
        t = np.arange(0.0, 8.0, 0.02)
        pos, _, _, _ = wheel_odometry(traj, t, np.random.default_rng(0))
        odo = np.linalg.norm(pos[-1, :2] - pos[0, :2])
        true = np.hypot(traj.x[-1] - traj.x[0], traj.y[-1] - traj.y[0])
        out[cls] = odo / true - 1.0
    assert abs(out["rock"]) < 0.04
    assert out["mud"] > 0.08
