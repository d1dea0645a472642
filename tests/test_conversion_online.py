"""The online front end (``conversion/online.py``) on a 6 s simulated ROS 1 bag: its frames
agree with the converted dataset of the same bag, frames from a prefix of the messages equal
those from the whole stream, and bad input is an ``InputError`` naming the topic and time."""

from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.online import (
    OnlineFrontEnd,
    RawMessage,
    bag_messages,
    causal_velocities,
    replay,
)
from reference import simulate

from forestdata.errors import InputError


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """``(bag path, dataset arrays of episode 0, the front end's frames of the whole bag)``."""
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options

    from forestdata.loader import load_episodes

    tmp = tmp_path_factory.mktemp("online")
    simulate(tmp / "bags", "--seed", "11")
    root = convert(tmp / "bags", tmp / "ds", "simulator", options=Options(progress=False))
    bag = next((tmp / "bags").glob("*.bag"))
    frames, front = replay([bag])
    return bag, load_episodes(root).arrays(0), frames, front


def _stack(frames, key):
    return np.stack([f[key] for f in frames])


def test_frames_agree_with_the_converted_dataset(sim):
    """Flags, IMU, command, images, pose validity equal; heightmaps within the tolerance of a
    map levelled from the past IMU only; the causal velocity close to the smoothed label and
    to the dataset's own (causal) velocity."""
    _, ds, frames, front = sim
    n = len(ds["action"])
    assert len(frames) == n and front.counts["scans"] == n
    for key in ("observation.available", "action", "observation.imu.linear_acceleration"):
        np.testing.assert_array_equal(_stack(frames, key), ds[key], err_msg=key)
    for key in ("observation.images.front", "pose.valid", "pose.segment"):
        np.testing.assert_array_equal(_stack(frames, key), np.asarray(ds[key]), err_msg=key)
    for key, f in frames[0].items():  # the converter's dtypes and shapes
        assert f.dtype == np.asarray(ds[key]).dtype and f.shape == ds[key].shape[1:], key
    mask = _stack(frames, "observation.lidar.heightmap_mask")
    ref_mask = ds["observation.lidar.heightmap_mask"]
    assert (mask == ref_mask).mean() >= 0.99  # 0.995 measured
    both = mask & ref_mask
    heightmap = _stack(frames, "observation.lidar.heightmap")
    for c, atol in enumerate((0.01, 0.005, 2.0)):  # 3.6 mm, 1.2 mm, 0.75 measured
        assert np.abs(heightmap[:, c] - ds["observation.lidar.heightmap"][:, c])[both].mean() < atol
    ok = ds["observation.available"][:, 0]
    v = _stack(frames, "observation.velocity.linear")
    for ref in (ds["label.velocity.linear"], ds["truth.velocity.linear"]):
        rmse = np.sqrt(((v - ref)[ok] ** 2).sum(axis=1).mean())
        assert rmse < 0.08, rmse  # m/s: 0.045 to the label, 0.044 to the truth measured
    # the dataset's inputs are the causal velocities the robot computes online, up to the
    # registration's differences (the map levelled from the past IMU only)
    for key, atol in (
        ("observation.velocity.linear", 0.03),
        ("observation.velocity.angular", 2e-3),
    ):
        rmse = np.sqrt(((_stack(frames, key) - ds[key])[ok] ** 2).sum(axis=1).mean())
        print(key, rmse)
        assert rmse < atol, (key, rmse)
    position, orientation = front.pose
    np.testing.assert_allclose(position, frames[-1]["pose.position"], atol=0.05)
    assert orientation.shape == (4,)


def test_a_prefix_of_the_messages_gives_the_same_frames(sim):
    """Feeding more (future) messages never changes an emitted frame: equal up to the
    registration's run-to-run differences (Open3D's multi-threaded ICP moves a pose by ~1e-8
    m between two runs, which can move a point across a fine cell)."""
    bag, _, frames, _ = sim
    front = OnlineFrontEnd("simulator")
    messages = list(bag_messages([bag]))
    prefix = []
    for msg in messages[: len(messages) // 2]:
        front.push(msg)
        prefix += front.frames()
    assert 10 < len(prefix) < len(frames)
    for a, b in zip(prefix, frames, strict=False):
        for key in a:
            if key == "observation.lidar.heightmap_mask":
                assert (a[key] == b[key]).mean() >= 0.999, key
            elif key == "observation.lidar.heightmap":
                both = a[key + "_mask"] & b[key + "_mask"]
                far = np.abs(a[key][:, both] - b[key][:, both]) > 1e-4
                assert far.mean() <= 0.01, far.mean()  # 0.2 % measured (intensity cells)
            elif a[key].dtype.kind == "f":
                # 1e-4 (m/s, m/s^2, rad/s): the ICP's run-to-run differences moved a velocity
                # by 1.6e-5 m/s on a loaded machine (a clean-clone run beside other work)
                np.testing.assert_allclose(a[key], b[key], atol=1e-4, err_msg=key)
            else:
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_causal_velocities_follow_the_frames(sim):
    bag, ds, frames, _ = sim
    v = causal_velocities([bag], "simulator")
    assert v["observation.velocity.linear"].shape == (len(ds["action"]), 3)
    np.testing.assert_allclose(  # up to the registration's run-to-run differences
        v["observation.velocity.angular"], _stack(frames, "observation.velocity.angular"), atol=1e-4
    )


def _first(bag: Path, topic: str, n: int = 1) -> list[RawMessage]:
    return [m for m in bag_messages([bag]) if m.topic == topic][:n]


def test_bad_input_is_an_input_error(sim):
    bag = sim[0]
    imu = _first(bag, "/imu/data", 2)
    front = OnlineFrontEnd("simulator")
    front.push(imu[1])
    with pytest.raises(InputError, match="/imu/data.*time order"):
        front.push(imu[0])
    bad_type = RawMessage("/imu/data", imu[1].stamp_ns, "std_msgs/msg/String", imu[1].data)
    with pytest.raises(InputError, match="/imu/data at .*std_msgs/msg/String"):
        OnlineFrontEnd("simulator").push(bad_type)
    garbage = RawMessage("/imu/data", imu[1].stamp_ns, imu[1].msgtype, b"\x01\x02")
    with pytest.raises(InputError, match="/imu/data at .*cannot decode"):
        OnlineFrontEnd("simulator").push(garbage)
    front = OnlineFrontEnd("simulator")
    with pytest.raises(InputError, match="/velodyne_packets: no lidar scan"):
        for msg in _first(bag, "/imu/data", 200):  # 2 s of IMU, no lidar
            front.push(msg)
