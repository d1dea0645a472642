"""``forestdata inspect BAG --write-profile FILE``: a starting profile from a bag's topics."""

import pytest
from forestdata.conversion.bag import TopicSummary
from forestdata.conversion.convert import convert
from forestdata.conversion.pipeline import Options
from forestdata.conversion.profile import load_profile
from forestdata.conversion.scaffold import match_roles
from reference import simulate
from test_conversion_synthetic import Motion, write_bag
from typer.testing import CliRunner

from forestdata.cli import app
from forestdata.dataset import read_episode_meta


def _topics(*pairs: tuple[str, str]) -> list[TopicSummary]:
    return [TopicSummary(topic, msgtype, 10, 0.0, 1.0) for topic, msgtype in pairs]


def _inspect(*args: str):
    return CliRunner().invoke(app, ["inspect", *map(str, args)])


@pytest.fixture(scope="module")
def sim_bags(tmp_path_factory):
    out = tmp_path_factory.mktemp("scaffold")
    simulate(out, "--minutes", "0.05")  # a 3 s trajectory
    return out


def test_the_written_profile_loads_and_converts_the_bag_it_came_from(sim_bags, tmp_path):
    f = tmp_path / "husky.yaml"
    r = _inspect(sim_bags, "--write-profile", f, "--quiet")
    assert r.exit_code == 0, r.output
    assert f"wrote {f}" in r.output and "profile 'husky'" in r.output
    text = f.read_text()
    assert 'robot: ""' in text and "CHECK" in text and "lidar model: HDL32E" in text
    assert "extrinsics.lidar: from /tf_static (base_link -> velodyne)" in text
    p = load_profile(f)
    assert p.name == "husky" and p.robot == ""
    shipped = load_profile("simulator")
    for role, spec in shipped.topics.items():  # the same topics as the shipped profile
        assert p.topics[role].topic == spec.topic, role
        assert set(spec.types) <= set(p.topics[role].types), role
    assert p.topics["lidar"].required and not p.topics["wheel_odometry"].match_by_type
    root = convert(sim_bags, tmp_path / "ds", f, options=Options(progress=False))
    (ep,) = read_episode_meta(root)["episodes"]
    assert ep["profile"] == "husky" and ep["num_frames"] >= 20
    assert ep["settings"]["roles"] == {r: s.topic for r, s in shipped.topics.items()}
    assert set(ep["settings"]["extrinsics"].values()) == {"tf_static"}


def test_an_existing_file_is_kept_unless_overwrite(sim_bags, tmp_path, forestdata_cli):
    f = tmp_path / "p.yaml"
    f.write_text("mine\n")
    code, _, err = forestdata_cli("inspect", sim_bags, "--write-profile", f, "--quiet")
    assert code == 2 and "already exists; pass --overwrite" in err
    assert f.read_text() == "mine\n"
    r = _inspect(sim_bags, "--write-profile", f, "--overwrite", "--quiet")
    assert r.exit_code == 0, r.output
    assert load_profile(f).name == "p"


def test_other_topic_names_and_frames_are_found_by_type(tmp_path):
    """A PointCloud2 bag whose lidar and IMU topics have other names: matched by type."""
    bag = write_bag(
        tmp_path / "b_00.bag",
        Motion(duration=2.0),
        with_camera=False,
        with_truth=False,
        lidar_topic="/os1/points",
        imu_topic="/vectornav/IMU",
    )
    f = tmp_path / "ouster.yaml"
    r = _inspect(bag, "--write-profile", f, "--quiet")
    assert r.exit_code == 0, r.output
    p = load_profile(f)
    assert p.topics["lidar"].topic == "/os1/points" and p.topics["imu"].topic == "/vectornav/IMU"
    assert "ground_truth" not in p.topics and "camera" not in p.topics
    assert p.lidar.model == "HDL32E"  # PointCloud2: the model is not used
    text = f.read_text()
    assert "# camera: no topic of type sensor_msgs/msg/CompressedImage or" in text
    assert "PointCloud2 points: lidar.model is not used" in text
    root = convert(tmp_path, tmp_path / "ds", f, site="s", options=Options(progress=False))
    (ep,) = read_episode_meta(root)["episodes"]
    assert ep["settings"]["roles"]["lidar"] == "/os1/points"


def test_match_roles_prefers_types_then_names_and_takes_some_roles_by_name_only():
    m = match_roles(
        _topics(
            ("/velodyne_points", "sensor_msgs/msg/PointCloud2"),
            ("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan"),
            ("/tf", "tf2_msgs/msg/TFMessage"),
            ("/odometry/filtered", "nav_msgs/msg/Odometry"),
            ("/gt/odom", "nav_msgs/msg/Odometry"),
            ("/cam/image_raw", "sensor_msgs/msg/Image"),
            ("/cam/image_raw/compressed", "sensor_msgs/msg/CompressedImage"),
            ("/status", "std_msgs/msg/String"),
        )
    )
    assert m["lidar"].topic == "/velodyne_packets" and m["lidar"].others == ["/velodyne_points"]
    assert m["camera"].topic == "/cam/image_raw/compressed"
    assert m["ground_truth"].topic == "/gt/odom"
    assert m["wheel_odometry"].topic == "/odometry/filtered"
    assert "tf_static" not in m and "terrain" not in m  # /tf and /status: not by type
    assert "imu" not in m and "command" not in m


def test_a_bag_without_a_lidar_topic_is_an_error(tmp_path, forestdata_cli):
    bag = write_bag(tmp_path / "n.bag", Motion(duration=1.0), drop_topics=("/velodyne_points",))
    f = tmp_path / "p.yaml"
    code, _, err = forestdata_cli("inspect", bag, "--write-profile", f, "--quiet")
    assert code == 2 and "no lidar topic" in err and not f.exists()


def test_inspect_topic_spans_count_every_message(sim_bags):
    r = _inspect(sim_bags, "--quiet")
    assert r.exit_code == 0, r.output
    rows = {line.split()[0]: line.split() for line in r.output.splitlines() if line[:1] == "/"}
    assert int(rows["/tf_static"][2]) == 1 and int(rows["/imu/data"][2]) > 200


@pytest.mark.parametrize("command", ["inspect", "convert", "map"])
def test_the_conversion_commands_take_quiet(command):
    r = CliRunner().invoke(app, [command, "--help"])
    assert r.exit_code == 0 and "--quiet" in r.output


def test_reading_a_bag_shows_progress_on_stderr_unless_quiet(sim_bags, capsys, monkeypatch):
    """The bar appears once reading has run 2 s (tqdm's delay): a slow clock shows it here."""
    import itertools

    from forestdata.conversion.bag import BagSet, find_trajectories

    clock = itertools.count(0.0, 3.0)  # every reading of tqdm's clock: 3 s later
    monkeypatch.setattr("tqdm.std.time", lambda: next(clock))
    (traj,) = find_trajectories(sim_bags)
    with BagSet(traj.paths) as bag:
        bag.topic_spans(progress=False)
        assert capsys.readouterr().err == ""
        bag.topic_spans(progress=True)
    assert "reading" in capsys.readouterr().err


def test_frames_come_from_the_headers_and_tf_static(monkeypatch):
    """Other frame names: the base is the parent of the static transforms, a sensor's frame
    its header's; a sensor without a static transform gets an extrinsics line to fill in."""
    from types import SimpleNamespace

    import numpy as np
    import yaml
    from forestdata.conversion import scaffold
    from forestdata.conversion.profile import profile_from_dict

    tf = {("base_footprint", "os_sensor"): np.eye(4), ("base_footprint", "imu_link"): np.eye(4)}
    heads = {"/points": "os_sensor", "/imu": "/imu_link", "/cam": "cam_optical"}
    monkeypatch.setattr(scaffold, "static_transforms", lambda bag, topic: tf)
    monkeypatch.setattr(
        scaffold,
        "_first_message",
        lambda bag, topic: SimpleNamespace(header=SimpleNamespace(frame_id=heads[topic])),
    )
    matches = {
        "lidar": scaffold.RoleMatch("/points", "sensor_msgs/msg/PointCloud2", 10, []),
        "imu": scaffold.RoleMatch("/imu", "sensor_msgs/msg/Imu", 10, []),
        "camera": scaffold.RoleMatch("/cam", "sensor_msgs/msg/Image", 10, []),
        "tf_static": scaffold.RoleMatch("/tf_static", "tf2_msgs/msg/TFMessage", 1, []),
    }
    found = scaffold.find_frames(None, matches)
    assert found.base == "base_footprint"
    assert found.frames == {"lidar": "os_sensor", "camera": "cam_optical"}
    assert set(found.linked) == {"lidar", "imu"}
    lines = scaffold._frames_lines(found)
    assert "frames: {base: base_footprint, lidar: os_sensor, camera: cam_optical}" in lines
    assert "#   camera: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]" in lines
    text = "\n".join([*scaffold._topics_lines(matches), *lines])
    p = profile_from_dict(yaml.safe_load(text), "x.yaml", "x")
    assert (p.frames.base, p.frames.lidar, p.frames.imu) == (
        "base_footprint",
        "os_sensor",
        "imu_link",
    )
