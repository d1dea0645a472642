"""End to end on the simulator's bags (written by the public CLI `forestdata simulate`; the
converter never imports the simulator): a ROS 1 bag of raw HDL-32E packets and a ROS 2 MCAP
bag of PointCloud2, converted into one dataset, loaded by LeRobot and by the project loader,
labels compared with the simulator's ground truth (loose bounds; BENCHMARKS.md has figures).
"""

import numpy as np
import pytest
from reference import REFERENCE, build_sim_dataset, summary

from forestdata.schema import MODALITIES


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    return build_sim_dataset(tmp_path_factory.mktemp("sim"))


def test_conversion_output_matches_the_reference(sim_dataset):
    """The converted dataset of the fixed simulated bags equals the stored reference (labels,
    poses, flags, IMU, commands, truth exactly up to float tolerance; heightmaps of every 3rd
    frame; image means). A change here is a change of what the converter produces.

    The features added after the reference was made (``pose.valid``, ``pose.segment``) are
    checked on their own: the clean bags have no lidar gap, so every pose is valid and in
    segment 0."""
    ref = np.load(REFERENCE)
    got = summary(sim_dataset)
    added = {"pose.valid", "pose.segment"}
    newer = sorted(k for k in got if k not in ref.files)
    assert newer == sorted(f"{ep}/{k}" for ep in range(2) for k in added), newer
    for key in newer:
        if key.endswith("pose.valid"):
            assert got[key].all(), key
        else:
            assert (got[key] == 0).all(), key
    got = {k: v for k, v in got.items() if k not in newer}
    assert sorted(got) == sorted(ref.files)
    for key in ref.files:
        a, b = got[key], ref[key]
        assert a.shape == b.shape and a.dtype == b.dtype, key
        if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:  # two runs of the same code differ by ~1e-8 (multi-threaded registration)
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5, err_msg=key)


def test_simulator_bags_convert_and_load(sim_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from forestdata.dataset import read_episode_meta
    from forestdata.loader import load_episodes

    ds = LeRobotDataset("local/forestdata", root=sim_dataset)
    assert ds.num_episodes == 2
    meta = read_episode_meta(sim_dataset)
    lidar_types = [e["settings"]["roles"]["lidar"] for e in meta["episodes"]]
    assert lidar_types == ["/velodyne_packets", "/velodyne_points"]
    fd = load_episodes(sim_dataset)
    for ep in range(2):
        a = fd.arrays(ep)
        n = len(a["action"])
        assert n >= 50
        avail = a["observation.available"]
        for i, m in enumerate(MODALITIES):
            assert avail[:, i].mean() > 0.9, m
        assert np.isfinite(a["observation.lidar.heightmap"]).all()
        # every 4th firing column only (fast test bags): sparse; full resolution in BENCHMARKS.md
        assert a["observation.lidar.heightmap_mask"][avail[:, 3]].mean() > 0.3
        terrain = a["truth.terrain"]
        assert ((terrain >= 0) & (terrain < 5)).all()
        q = a["observation.velocity.angular"]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    w = fd.windows([0, 1], length=10)
    item = w[0]
    assert item["lidar"].shape[0] == 10 and item["camera"].shape[1:] == (3, 64, 64)
    # the card and lerobot's info name the profile's robot and the licence convert was given
    assert ds.meta.info["robot_type"] == "husky (simulated)"
    card = (sim_dataset / "README.md").read_text()
    assert "license: apache-2.0" in card and "husky (simulated)" in card


def test_simulator_label_accuracy_loose(sim_dataset):
    from forestdata.dataset import read_episode_meta

    for ep in read_episode_meta(sim_dataset)["episodes"]:
        t = ep["quality"]["truth"]
        assert t["forward_velocity_rmse"] < 0.06, t
        assert t["yaw_rate_rmse"] < 0.02, t
        assert t["endpoint_drift_pct"] < 4.0, t
        assert ep["quality"]["heightmap_coverage"] > 0.3
