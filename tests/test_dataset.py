"""The dataset contract end to end: write with lerobot's writer, read back three ways."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from synthetic import make_episode

from forestdata.dataset import DatasetValidationError, Episode, part_bounds, write_dataset
from forestdata.loader import load_episodes
from forestdata.schema import EPISODE_META_FILE, MODALITIES, Schema

SCHEMA = Schema(with_truth=True, terrain_names=("packed_soil", "moss", "ice"))
LENGTHS = (25, 18, 30)


def _availability(n: int, pattern: str) -> np.ndarray:
    av = np.ones((n, len(MODALITIES)), dtype=bool)
    if pattern == "mixed":
        av[3:9, MODALITIES.index("camera")] = False
        av[::4, MODALITIES.index("imu")] = False
        av[10:, MODALITIES.index("velocity_linear")] = False
    elif pattern == "lidar-never":
        av[:, MODALITIES.index("lidar")] = False
    return av


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, list[Episode]]:
    root = tmp_path_factory.mktemp("ds") / "forest"
    patterns = ("all", "mixed", "lidar-never")
    episodes = [
        make_episode(
            SCHEMA,
            n,
            seed=i,
            trajectory=f"traj-{i}",
            site=("a", "a", "b")[i],
            available=_availability(n, p),
        )
        for i, (n, p) in enumerate(zip(LENGTHS, patterns, strict=True))
    ]
    write_dataset(root, episodes, SCHEMA)
    return root, episodes


def _expected(ep: Episode, key: str) -> np.ndarray:
    """What the writer must store: the input, with fill values where unavailable."""
    f = SCHEMA.features[key]
    x = ep.frames[key].copy()
    if f.modality:
        off = ~ep.frames["observation.available"][:, MODALITIES.index(f.modality)]
        x[off] = np.array([1, 0, 0, 0], np.float32) if f.quaternion else 0
    if key == "observation.lidar.heightmap":
        x[np.broadcast_to(~ep.frames["observation.lidar.heightmap_mask"][:, None], x.shape)] = 0
    if f.quaternion:
        x[x[:, 0] < 0] *= -1
    return x


def test_layout_and_metadata(written):
    root, episodes = written
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 10
    assert info["total_episodes"] == 3
    assert set(SCHEMA.keys) <= set(info["features"])
    meta = json.loads((root / "meta" / EPISODE_META_FILE).read_text())
    assert [e["trajectory"] for e in meta["episodes"]] == ["traj-0", "traj-1", "traj-2"]
    assert [e["num_frames"] for e in meta["episodes"]] == list(LENGTHS)
    frac = meta["episodes"][2]["quality"]["modality_fraction"]
    assert frac["lidar"] == 0.0 and frac["camera"] == 1.0
    assert meta["episodes"][0]["quality"]["odometry_failures"] == 0
    card = (root / "README.md").read_text()
    header = card.split("---")[1]
    assert "license: apache-2.0" in header and "- robotics" in header and "- LeRobot" in header
    assert "data/*/*.parquet" in header
    assert "traj-1" in card
    assert not list(root.parent.glob(".forest.*")), "temporary sibling left behind"


def test_read_back_with_lerobot(written):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    ds = LeRobotDataset("local/forestdata", root=root)
    assert len(ds) == sum(LENGTHS) and ds.num_episodes == 3
    offset = 0
    for i, ep in enumerate(episodes):
        for t in (0, LENGTHS[i] // 2, LENGTHS[i] - 1):
            item = ds[offset + t]
            assert int(item["episode_index"]) == i and int(item["frame_index"]) == t
            assert item["task"] == f"traverse forest site {ep.meta['site']}"
            for key in SCHEMA.keys:
                got = item[key].numpy()
                want = _expected(ep, key)[t]
                if key == "observation.images.front":
                    np.testing.assert_array_equal(np.round(got * 255).astype(np.uint8), want)
                else:
                    np.testing.assert_array_equal(got.reshape(want.shape), want, err_msg=key)
        offset += LENGTHS[i]


def test_lerobot_delta_timestamps_windows(written):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    deltas = [-0.2, -0.1, 0.0, 0.1]
    ds = LeRobotDataset(
        "local/forestdata",
        root=root,
        episodes=[1],
        delta_timestamps={"observation.velocity.linear": deltas, "action": deltas},
    )
    first = ds[0]  # frame 0 of episode 1: two padded positions before it
    assert first["observation.velocity.linear"].shape == (4, 3)
    assert first["observation.velocity.linear_is_pad"].tolist() == [True, True, False, False]
    want = _expected(episodes[1], "observation.velocity.linear")
    np.testing.assert_array_equal(first["observation.velocity.linear"][2:].numpy(), want[0:2])
    last = ds[len(ds) - 1]
    assert last["action_is_pad"].tolist() == [False, False, False, True]
    np.testing.assert_array_equal(last["action"][:3].numpy(), episodes[1].frames["action"][-3:])


def test_read_back_with_datasets(written):
    import datasets

    root, episodes = written
    hf = datasets.load_dataset(
        "parquet", data_files=str(root / "data" / "*" / "*.parquet"), split="train"
    ).with_format("numpy")
    assert len(hf) == sum(LENGTHS)
    rows = hf[LENGTHS[0] : LENGTHS[0] + LENGTHS[1]]  # episode 1
    assert (rows["episode_index"] == 1).all()
    for key in SCHEMA.keys:
        if key == "observation.images.front":
            continue
        got = np.stack(list(rows[key])) if rows[key].dtype == object else rows[key]
        want = _expected(episodes[1], key)
        np.testing.assert_array_equal(got.reshape(want.shape), want, err_msg=key)


def test_read_back_with_project_loader(written):
    root, episodes = written
    fd = load_episodes(root)
    assert fd.trajectories == ["traj-0", "traj-1", "traj-2"]
    assert fd.select(sites=["a"]) == [0, 1]
    assert fd.select(sites=["a"], exclude_trajectories=["traj-0"]) == [1]
    with pytest.raises(KeyError, match="no trajectory 'nope'"):
        fd.select(trajectories=["nope"])
    for i, ep in enumerate(episodes):
        arrays = fd.arrays(i)
        for key in SCHEMA.keys:
            np.testing.assert_array_equal(arrays[key], _expected(ep, key), err_msg=key)
    windows = fd.windows([1, 2], length=8, stride=2)
    assert len(windows) == len(range(0, 18 - 8 + 1, 2)) + len(range(0, 30 - 8 + 1, 2))
    item = windows[1]  # episode 1, frames 2..9
    assert item["episode"] == 1 and item["start"] == 2
    np.testing.assert_array_equal(item["action"].numpy(), episodes[1].frames["action"][2:10])
    np.testing.assert_array_equal(
        item["available"].numpy(), episodes[1].frames["observation.available"][2:10]
    )
    np.testing.assert_allclose(
        item["camera"].numpy(), _expected(episodes[1], "observation.images.front")[2:10] / 255.0
    )
    assert item["lidar"].shape == (8, 3, 64, 64) and item["lidar_mask"].shape == (8, 64, 64)


def test_stats_use_chosen_episodes_and_available_frames_only(written):
    root, episodes = written
    fd = load_episodes(root)
    stats = fd.stats([1])
    ep = episodes[1]
    keep = ep.frames["observation.available"][:, 0]
    x = ep.frames["observation.velocity.linear"][keep]
    np.testing.assert_allclose(stats["linear_velocity"]["mean"], x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["linear_velocity"]["std"], x.std(0), rtol=1e-5)
    np.testing.assert_allclose(stats["action"]["mean"], ep.frames["action"].mean(0), rtol=1e-5)
    m = ep.frames["observation.lidar.heightmap_mask"]
    np.testing.assert_allclose(
        stats["lidar"]["mean"][0],
        ep.frames["observation.lidar.heightmap"][:, 0][m].mean(),
        rtol=1e-4,
    )
    assert not np.allclose(
        fd.stats([0])["linear_velocity"]["mean"], stats["linear_velocity"]["mean"]
    )


# ---------------------------------------------------------------- bad input


def _bad(tmp_path: Path, mutate, match: str) -> None:
    root = tmp_path / "bad"
    good = make_episode(SCHEMA, 12, seed=0, trajectory="ok")
    bad = make_episode(SCHEMA, 12, seed=1, trajectory="bad")
    mutate(bad)
    with pytest.raises(DatasetValidationError, match=match):
        write_dataset(root, [good, bad], SCHEMA)
    assert not root.exists()
    assert list(tmp_path.iterdir()) == [], "partial dataset left behind"


def test_wrong_shape(tmp_path):
    def mutate(ep):
        ep.frames["observation.velocity.linear"] = np.zeros((12, 4), np.float32)

    _bad(
        tmp_path, mutate, r"'observation.velocity.linear' expected shape \(N=12, 3\), got \(12, 4\)"
    )


def test_wrong_dtype(tmp_path):
    def mutate(ep):
        ep.frames["action"] = ep.frames["action"].astype(np.float64)

    _bad(tmp_path, mutate, "'action' expected dtype float32, got float64")


def test_missing_key(tmp_path):
    def mutate(ep):
        del ep.frames["pose.position"]

    _bad(tmp_path, mutate, r"missing key\(s\) \['pose.position'\]")


def test_nan_where_available(tmp_path):
    def mutate(ep):
        ep.frames["observation.imu.linear_acceleration"][7, 1] = np.nan

    _bad(
        tmp_path,
        mutate,
        "'observation.imu.linear_acceleration' holds a non-finite value at frame 7",
    )


def test_nan_where_unavailable_is_filled(tmp_path):
    ep = make_episode(SCHEMA, 12, seed=3, trajectory="t")
    ep.frames["observation.imu.linear_acceleration"][7] = np.nan
    ep.frames["observation.available"][7, MODALITIES.index("imu")] = False
    fd = load_episodes(write_dataset(tmp_path / "ok", [ep], SCHEMA))
    assert (fd.arrays(0)["observation.imu.linear_acceleration"][7] == 0).all()


def test_state_is_written_from_its_components(tmp_path):
    """observation.state is derived: left out, or given (any value), it is the concatenation of
    the three proprioceptive features as written (fill values included)."""
    ep = make_episode(SCHEMA, 12, seed=4, trajectory="t", available=_availability(12, "mixed"))
    ep.frames["observation.state"] = np.full((12, 10), 99, np.float32)
    fd = load_episodes(write_dataset(tmp_path / "s", [ep], SCHEMA))
    keys = ("observation.velocity.linear", "observation.velocity.angular")
    want = np.concatenate(
        [_expected(ep, k) for k in (*keys, "observation.imu.linear_acceleration")], axis=1
    )
    np.testing.assert_array_equal(fd.arrays(0)["observation.state"], want)


def test_existing_root_needs_overwrite(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, [make_episode(SCHEMA, 10, 0, "first")], SCHEMA)
    with pytest.raises(FileExistsError, match="overwrite"):
        write_dataset(root, [make_episode(SCHEMA, 10, 1, "second")], SCHEMA)
    assert load_episodes(root).trajectories == ["first"]
    # a failing overwrite keeps the old dataset whole
    bad = make_episode(SCHEMA, 10, 2, "third")
    bad.frames["action"][:] = np.inf
    with pytest.raises(DatasetValidationError):
        write_dataset(root, [bad], SCHEMA, overwrite=True)
    assert load_episodes(root).trajectories == ["first"]
    write_dataset(root, [make_episode(SCHEMA, 10, 1, "second")], SCHEMA, overwrite=True)
    assert load_episodes(root).trajectories == ["second"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_duplicate_trajectory(tmp_path):
    eps = [make_episode(SCHEMA, 10, 0, "same"), make_episode(SCHEMA, 10, 1, "same")]
    with pytest.raises(DatasetValidationError, match="trajectory 'same' is already written"):
        write_dataset(tmp_path / "ds", eps, SCHEMA)
    assert list(tmp_path.iterdir()) == []


def test_not_a_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a LeRobot dataset"):
        load_episodes(tmp_path)


def test_video_option_reads_back_with_lerobot_pyav(tmp_path):
    """Camera as AV1 video (PyAV bundles its encoder); decoded by lerobot with PyAV."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    schema = Schema()
    ep = make_episode(schema, 20, seed=0, trajectory="video")
    yy, xx = np.mgrid[0:64, 0:64]
    for t in range(20):  # smooth images: a lossy codec keeps them close
        ep.frames["observation.images.front"][t] = np.stack(
            [(xx * 4 + t) % 256, yy * 4, np.full_like(xx, 128)]
        ).astype(np.uint8)
    policy = os.sched_getscheduler(0)
    root = write_dataset(tmp_path / "v", [ep], schema, use_videos=True)
    # the encoder leaves its process under SCHED_FIFO; the writer puts the policy back
    assert os.sched_getscheduler(0) == policy
    ds = LeRobotDataset("local/forestdata", root=root, video_backend="pyav")
    got = ds[7]["observation.images.front"].numpy()
    want = ep.frames["observation.images.front"][7] / 255.0
    assert got.shape == want.shape
    assert np.abs(got - want).mean() < 0.05
    np.testing.assert_array_equal(ds[7]["action"].numpy(), ep.frames["action"][7])
    with pytest.raises(ValueError, match="camera is stored as video"):
        load_episodes(root).arrays(0)


def test_part_bounds():
    assert part_bounds(50, None) == [(0, 50)]
    assert part_bounds(20, 20) == [(0, 20)]
    assert part_bounds(50, 20) == [(0, 17), (17, 33), (33, 50)]
    assert part_bounds(3000, 1800) == [(0, 1500), (1500, 3000)]
    with pytest.raises(ValueError, match=">= 2"):
        part_bounds(10, 1)


def test_long_trajectory_written_in_parts_and_joined_by_the_loader(tmp_path):
    """A trajectory over max_episode_frames is several consecutive LeRobot episodes; lerobot
    reads the parts, the project's loader gives back the one trajectory, windows included."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "parts"
    long = make_episode(SCHEMA, 50, seed=3, trajectory="long", available=_availability(50, "mixed"))
    short = make_episode(SCHEMA, 12, seed=4, trajectory="short", site="b")
    write_dataset(root, [long, short], SCHEMA, max_episode_frames=20)

    meta = json.loads((root / "meta" / EPISODE_META_FILE).read_text())
    rows = [
        (e["episode_index"], e["trajectory"], e["part_index"], e["part_count"])
        for e in meta["episodes"]
    ]
    assert rows == [(0, "long", 0, 3), (1, "long", 1, 3), (2, "long", 2, 3), (3, "short", 0, 1)]
    assert [e["trajectory_frame_offset"] for e in meta["episodes"]] == [0, 17, 33, 0]
    assert [e["num_frames"] for e in meta["episodes"]] == [17, 16, 17, 12]
    assert meta["max_episode_frames"] == 20
    assert "written as consecutive LeRobot episodes" in (root / "README.md").read_text()
    from forestdata.info import summarize

    text = summarize(root)
    assert "trajectories 2 (4 LeRobot episodes)" in text and " 3/3 " in text

    lr = LeRobotDataset("local/forestdata", root=root)
    assert lr.meta.total_episodes == 4 and len(lr) == 62
    np.testing.assert_array_equal(lr[17]["action"].numpy(), long.frames["action"][17])
    assert int(lr[17]["episode_index"]) == 1 and int(lr[17]["frame_index"]) == 0

    fd = load_episodes(root)
    assert fd.trajectories == ["long", "short"]
    assert [e["lerobot_episodes"] for e in fd.episodes] == [[0, 1, 2], [3]]
    assert [e["num_frames"] for e in fd.episodes] == [50, 12]
    camera = MODALITIES.index("camera")
    assert fd.episodes[0]["quality"]["modality_fraction"]["camera"] == pytest.approx(
        long.frames["observation.available"][:, camera].mean()
    )
    for i, ep in enumerate((long, short)):
        for key in SCHEMA.keys:
            np.testing.assert_array_equal(fd.arrays(i)[key], _expected(ep, key), err_msg=key)
    windows = fd.windows([0], length=30)
    assert len(windows) == 21  # windows run across the part boundaries
    np.testing.assert_array_equal(windows[10]["action"].numpy(), long.frames["action"][10:40])


def test_parts_checked_whole_before_writing(tmp_path):
    """A bad value in the last part stops the trajectory before its first part is written."""
    from forestdata.dataset import DatasetWriter

    bad = make_episode(SCHEMA, 50, seed=5, trajectory="bad")
    bad.frames["observation.imu.linear_acceleration"][45, 1] = np.nan
    writer = DatasetWriter(tmp_path / "ds", SCHEMA, max_episode_frames=20)
    with pytest.raises(DatasetValidationError, match="non-finite value at frame 45"):
        writer.add_episode(bad)
    writer.add_episode(make_episode(SCHEMA, 12, seed=6, trajectory="good"))
    root = writer.finalize()
    fd = load_episodes(root)
    assert fd.trajectories == ["good"] and fd.lerobot.meta.total_episodes == 1


def test_missing_part_is_an_error(tmp_path):
    from forestdata.loader import join_parts

    root = tmp_path / "parts"
    write_dataset(
        root, [make_episode(SCHEMA, 30, seed=7, trajectory="t")], SCHEMA, max_episode_frames=10
    )
    entries = json.loads((root / "meta" / EPISODE_META_FILE).read_text())["episodes"]
    with pytest.raises(ValueError, match="parts of trajectory 't' are incomplete"):
        join_parts([entries[0], entries[2]], root)


def test_labels_stand_in_and_a_dataset_before_them_is_recognised(tmp_path):
    """An episode without ``label.velocity.*`` is written with its velocities as the labels
    (``Feature.stand_in``); a dataset whose ``meta/info.json`` has no label features (written
    before the causal velocities) is recognised, and loads with its velocities as the labels."""
    import pyarrow.parquet as pq

    from forestdata.loader import written_before_causal_inputs

    ep = make_episode(SCHEMA, 12, seed=5, trajectory="t")
    for key in ("label.velocity.linear", "label.velocity.angular"):
        ep.frames.pop(key, None)
    root = write_dataset(tmp_path / "new", [ep], SCHEMA)
    a = load_episodes(root).arrays(0)
    np.testing.assert_array_equal(a["label.velocity.linear"], a["observation.velocity.linear"])
    assert not written_before_causal_inputs(root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    for key in ("label.velocity.linear", "label.velocity.angular"):
        del info["features"][key]
    info_path.write_text(json.dumps(info))
    for f in (root / "data").rglob("*.parquet"):  # the columns of an older writer
        table = pq.read_table(f)
        pq.write_table(table.drop(["label.velocity.linear", "label.velocity.angular"]), f)
    assert written_before_causal_inputs(root)
    assert not written_before_causal_inputs(tmp_path / "nothing written")
    old = load_episodes(root).arrays(0)
    np.testing.assert_array_equal(old["label.velocity.angular"], a["observation.velocity.angular"])
