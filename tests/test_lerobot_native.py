"""The dataset as LeRobot users know it: ``observation.state``, statistics over real data only,
lerobot's own dataset tools (delete, split, merge) and what forestdata reads after them."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from synthetic import make_episode

from forestdata.dataset import EPISODE_COLUMNS, write_dataset
from forestdata.errors import InputError
from forestdata.loader import load_episodes
from forestdata.schema import EPISODE_META_FILE, MODALITIES, STATE_KEYS, Schema

SCHEMA = Schema(with_truth=True, terrain_names=("soil", "ice"))
IMU, CAMERA, LIDAR = (MODALITIES.index(m) for m in ("imu", "camera", "lidar"))
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def _episodes() -> list:
    """Four trajectories: IMU and camera missing for half of "half" (its fill values a
    constant), lidar never in "blind", "long" written as two parts."""
    half = make_episode(SCHEMA, 20, seed=1, trajectory="half", site="a")
    av = half.frames["observation.available"]
    av[::2, IMU] = False
    av[10:, CAMERA] = False
    half.frames["observation.imu.linear_acceleration"][~av[:, IMU]] = 7.0  # replaced by 0
    blind = make_episode(SCHEMA, 12, seed=2, trajectory="blind", site="b")
    blind.frames["observation.available"][:, LIDAR] = False
    return [
        make_episode(SCHEMA, 14, seed=0, trajectory="whole", site="a"),
        half,
        blind,
        make_episode(SCHEMA, 24, seed=3, trajectory="long", site="b"),
    ]


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, list]:
    root = tmp_path_factory.mktemp("native") / "forest"
    episodes = _episodes()
    write_dataset(root, episodes, SCHEMA, max_episode_frames=20, robot_type="clearpath husky")
    return root, episodes


def _real(ep, key: str) -> np.ndarray:
    """The frames of ``key`` that hold real data (what the statistics must be computed over)."""
    av = ep.frames["observation.available"]
    keep = np.ones(len(av), dtype=bool)
    for m in SCHEMA.modalities_of(key):
        keep &= av[:, MODALITIES.index(m)]
    if key == "observation.state":
        x = np.concatenate([ep.frames[k] for k in STATE_KEYS], axis=1)
    else:
        x = ep.frames[key]
    return x[keep]


def _assert_stats(stats: dict, values: np.ndarray) -> None:
    values = values.reshape(len(values), -1).astype(np.float64)
    np.testing.assert_allclose(stats["mean"], values.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["std"], values.std(0), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(stats["min"], values.min(0))
    np.testing.assert_allclose(stats["max"], values.max(0))
    assert np.asarray(stats["count"]).tolist() == [len(values)]


def test_state_is_the_proprioceptive_vector_with_names(written):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    info = json.loads((root / "meta" / "info.json").read_text())
    state = info["features"]["observation.state"]
    assert state["dtype"] == "float32" and tuple(state["shape"]) == (10,)
    assert state["names"][:4] == [
        "velocity.linear.x",
        "velocity.linear.y",
        "velocity.linear.z",
        "velocity.angular.w",
    ]
    assert state["names"][-1] == "imu.linear_acceleration.z"
    assert info["robot_type"] == "clearpath husky"
    ds = LeRobotDataset("local/forestdata", root=root)
    item = ds[14 + 4]  # trajectory "half", frame 4: IMU unavailable (filled with 0)
    parts = [item[k].numpy() for k in STATE_KEYS]
    np.testing.assert_array_equal(item["observation.state"].numpy(), np.concatenate(parts))
    assert (parts[2] == 0).all()
    fd = load_episodes(root)
    for i, ep in enumerate(episodes):
        arrays = fd.arrays(i)
        want = np.concatenate([arrays[k] for k in STATE_KEYS], axis=1)
        np.testing.assert_array_equal(arrays["observation.state"], want)
        np.testing.assert_array_equal(arrays["action"], ep.frames["action"])


def test_flat_heightmap_names_hold_the_shape(written):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    hm = features["observation.lidar.heightmap"]
    assert tuple(hm["shape"]) == (3 * 64 * 64,) and hm["names"]["shape"] == [3, 64, 64]
    assert features["observation.lidar.heightmap_mask"]["names"]["shape"] == [64, 64]
    assert Schema.from_lerobot_features(features) == SCHEMA
    item = LeRobotDataset("local/forestdata", root=root)[5]
    got = item["observation.lidar.heightmap"].numpy().reshape(hm["names"]["shape"])
    want = load_episodes(root).arrays(0)["observation.lidar.heightmap"][5]
    np.testing.assert_array_equal(got, want)


def test_stats_are_over_available_frames_only(written):
    """meta/stats.json, read by lerobot, equals the statistics of the frames holding real data:
    the fill values (IMU zeros, black images, the blind episode's empty heightmaps) never enter."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root, episodes = written
    stats = LeRobotDatasetMetadata("local/forestdata", root=root).stats
    for key in (
        "observation.imu.linear_acceleration",
        "observation.velocity.linear",
        "observation.state",
        "observation.lidar.heightmap",
        "action",
    ):
        _assert_stats(stats[key], np.concatenate([_real(ep, key) for ep in episodes]))
    assert stats["observation.imu.linear_acceleration"]["count"].tolist() == [70 - 10]
    assert stats["observation.lidar.heightmap"]["count"].tolist() == [70 - 12]
    # the camera per channel in [0, 1], black fill frames left out
    images = np.concatenate([_real(ep, "observation.images.front") for ep in episodes])
    camera = stats["observation.images.front"]
    assert camera["mean"].shape == (3, 1, 1)
    np.testing.assert_allclose(
        camera["mean"].ravel(), images.mean(axis=(0, 2, 3)) / 255, rtol=1e-6, atol=1e-9
    )
    np.testing.assert_allclose(camera["min"].ravel(), images.min(axis=(0, 2, 3)) / 255)


def test_episode_stats_columns_are_over_available_frames(written):
    """The per-episode statistics lerobot's tools re-aggregate (``stats/*`` of
    meta/episodes/) are over real data too, quantiles exact; no real frame: count 0."""
    import pyarrow.parquet as pq

    root, episodes = written
    rows = pq.read_table(root / "meta" / "episodes").to_pylist()
    half = next(r for r in rows if r["trajectory"] == "half")
    x = _real(episodes[1], "observation.imu.linear_acceleration").astype(np.float64)
    for name, q in QUANTILES.items():
        got = half[f"stats/observation.imu.linear_acceleration/{name}"]
        np.testing.assert_allclose(got, np.quantile(x, q, axis=0), rtol=1e-6)
    assert half["stats/observation.imu.linear_acceleration/count"] == [10]
    blind = next(r for r in rows if r["trajectory"] == "blind")
    assert blind["stats/observation.lidar.heightmap/count"] == [0]
    assert blind["stats/observation.lidar.heightmap/min"][0] == np.inf
    assert [r["episode_index"] for r in rows] == [0, 1, 2, 3, 4]
    ids = [tuple(r[c] for c in EPISODE_COLUMNS) for r in rows]
    assert ids[3:] == [("long", "b", 0, 2, 0), ("long", "b", 1, 2, 12)]


def test_lerobot_hooks_are_removed_after_writing(written):
    import lerobot.datasets.compute_stats as compute_stats
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    assert lerobot_dataset.compute_episode_stats is compute_stats.compute_episode_stats


def _same_frames(a, b, trajectory: str) -> None:
    """Trajectory ``trajectory`` holds the same arrays in the two loaded datasets."""
    ia, ib = (d.select(trajectories=[trajectory])[0] for d in (a, b))
    for key in a.schema.features:
        np.testing.assert_array_equal(a.arrays(ia)[key], b.arrays(ib)[key], err_msg=key)


def test_lerobot_tools_delete_split_merge(written, tmp_path):
    """lerobot's own tools run on a forestdata dataset; the results read back with lerobot and
    with forestdata (same arrays); lerobot's statistics stay over real data."""
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    source = LeRobotDataset("local/forestdata", root=root)
    fd = load_episodes(root)

    deleted = delete_episodes(source, [1], output_dir=tmp_path / "deleted", repo_id="local/d")
    assert deleted.meta.total_episodes == 4 and len(deleted) == len(source) - 20
    item = deleted[14]  # the first frame of "blind", now episode 1
    want = source[14 + 20]
    for key in SCHEMA.features:
        np.testing.assert_array_equal(item[key].numpy(), want[key].numpy(), err_msg=key)
    kept = [episodes[i] for i in (0, 2, 3)]
    imu = np.concatenate([_real(ep, "observation.imu.linear_acceleration") for ep in kept])
    _assert_stats(deleted.meta.stats["observation.imu.linear_acceleration"], imu)
    with pytest.warns(UserWarning, match="every LeRobot episode is read as a trajectory"):
        fd_deleted = load_episodes(tmp_path / "deleted")  # 0.4.4 drops the extra columns
    assert fd_deleted.trajectories == ["episode-000", "episode-001", "episode-002", "episode-003"]
    assert fd_deleted.sites == ["a", "b"]  # from the task text
    for key in SCHEMA.features:
        np.testing.assert_array_equal(
            fd_deleted.arrays(1)[key], fd.arrays(fd.select(trajectories=["blind"])[0])[key]
        )

    splits = split_dataset(source, {"first": [0, 1], "rest": [2, 3, 4]}, tmp_path / "split")
    assert [s.meta.total_episodes for s in splits.values()] == [2, 3]
    merged = merge_datasets(list(splits.values()), "local/m", tmp_path / "merged")
    assert merged.meta.total_episodes == 5 and len(merged) == len(source)
    for i in (0, 30, len(source) - 1):
        for key in SCHEMA.features:
            np.testing.assert_array_equal(merged[i][key].numpy(), source[i][key].numpy())

    # merging keeps lerobot's episode rows whole: the trajectory identity survives
    other = tmp_path / "other"
    extra = make_episode(SCHEMA, 12, seed=9, trajectory="extra", site="c")
    write_dataset(other, [extra], SCHEMA, robot_type="clearpath husky")  # lerobot: same robot
    both = [source, LeRobotDataset("local/forestdata", root=other)]
    merge_datasets(both, "local/both", tmp_path / "both")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no side file, but the identity is in meta/episodes
        fd_both = load_episodes(tmp_path / "both")
    assert fd_both.trajectories == ["whole", "half", "blind", "long", "extra"]
    assert fd_both.episodes[3]["lerobot_episodes"] == [3, 4]  # the parts joined again
    for key in ("modality_fraction", "heightmap_coverage"):  # from lerobot's episode stats
        assert fd_both.episodes[1]["quality"][key] == pytest.approx(fd.episodes[1]["quality"][key])
    for name in ("half", "long"):
        _same_frames(fd, fd_both, name)
    stats = LeRobotDataset("local/both", root=tmp_path / "both").meta.stats
    imu = [_real(ep, "observation.imu.linear_acceleration") for ep in (*episodes, extra)]
    imu = np.concatenate(imu)
    _assert_stats(stats["observation.imu.linear_acceleration"], imu)


def test_stale_side_file_is_detected(written, tmp_path):
    """A meta/forestdata_episodes.json that no longer matches the data: an error naming the file
    and the mismatch, or, where lerobot's episode rows carry the identity, a warning."""
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, _ = written
    source = LeRobotDataset("local/forestdata", root=root)
    out = tmp_path / "deleted"
    delete_episodes(source, [0], output_dir=out, repo_id="local/d")
    side = out / "meta" / EPISODE_META_FILE
    shutil.copy(root / "meta" / EPISODE_META_FILE, side)
    with pytest.raises(InputError, match=r"forestdata_episodes.json does not match .*lists 5 Le"):
        load_episodes(out)

    merged = tmp_path / "merged"
    merge_datasets([source, source], "local/m2", merged)  # ten rows, identity carried
    shutil.copy(root / "meta" / EPISODE_META_FILE, merged / "meta" / EPISODE_META_FILE)
    with pytest.warns(UserWarning, match="lists 5 LeRobot episodes, meta/episodes/ has 10"):
        with pytest.raises(ValueError, match="parts of trajectory 'whole' are incomplete"):
            load_episodes(merged)  # the same trajectory twice: not one trajectory

    meta = json.loads((root / "meta" / EPISODE_META_FILE).read_text())
    meta["episodes"][1]["num_frames"] = 21
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / "meta" / EPISODE_META_FILE).write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="episode 1 with 21 frames where meta/episodes/ has"):
        assert load_episodes(copy).trajectories == ["whole", "half", "blind", "long"]


def test_lerobot_edit_dataset_cli_deletes_an_episode(written, tmp_path):
    """The command of the bug report: lerobot's editor on a forestdata dataset."""
    root, _ = written
    work = tmp_path / "root"
    shutil.copytree(root, work)
    cli = Path(sys.executable).with_name("lerobot-edit-dataset")
    cmd = [str(cli), "--repo_id", "local/forestdata", "--root", str(work)]
    cmd += ["--operation.type", "delete_episodes", "--operation.episode_indices", "[1]"]
    cmd += ["--new_repo_id", "local/edited"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    with pytest.warns(UserWarning):
        assert len(load_episodes(work / "local" / "edited").episodes) == 4


def test_card_has_lerobots_fields(written):
    """Our card holds what lerobot's own card helper writes, and the robot and licence given."""
    from huggingface_hub import DatasetCard
    from lerobot.datasets.utils import create_lerobot_dataset_card

    from forestdata.card import dataset_card

    root, _ = written
    ours = DatasetCard.load(root / "README.md")
    info = json.loads((root / "meta" / "info.json").read_text())
    theirs = create_lerobot_dataset_card(dataset_info=info, license="apache-2.0")
    assert set(theirs.data.to_dict()) <= set(ours.data.to_dict())
    assert ours.data.to_dict()["configs"] == theirs.data.to_dict()["configs"]
    for line in theirs.text.splitlines():
        if line.startswith(("## ", "- **", "This dataset was created using")):
            assert line.split(":")[0] in ours.text, line
    assert "- Robot: clearpath husky" in ours.text
    assert '"robot_type": "clearpath husky"' in ours.text  # meta/info.json, as lerobot shows it
    meta = json.loads((root / "meta" / EPISODE_META_FILE).read_text())
    card = dataset_card(meta, license="cc-by-4.0", robot_type="montmorency husky")
    assert card.startswith("---\nlicense: cc-by-4.0\n") and "- Robot: montmorency husky" in card


def test_stats_without_real_data_stay_finite_and_neutral():
    """An episode with no real frame of a feature adds nothing to the dataset's statistics; a
    feature never available gets its fill value, never NaN."""
    from forestdata.dataset import (
        _check_structure,
        _validated_frames,
        accumulate_stats,
        episode_stats,
        finished_stats,
    )

    eps = _episodes()
    for i, ep in enumerate(eps):  # what the writer does first (defaults of newer features)
        _check_structure(ep, SCHEMA, f"episode {i}")
    whole = eps[0]
    stats = [episode_stats(_validated_frames(whole, SCHEMA, "w", 0, 14), SCHEMA)]
    stats.append(episode_stats(_validated_frames(eps[2], SCHEMA, "b", 0, 12), SCHEMA))  # blind
    key = "observation.lidar.heightmap"
    total = finished_stats(accumulate_stats(stats[1], stats[0]))
    for name, value in stats[0][key].items():
        np.testing.assert_allclose(total[key][name], value, err_msg=name)
    blind = finished_stats(accumulate_stats(stats[1], stats[1]))[key]
    assert blind["count"].tolist() == [0]
    assert all(np.isfinite(v).all() and (v == 0).all() for v in blind.values())
    quaternion = finished_stats(stats[1])["observation.velocity.angular"]
    assert quaternion["count"].tolist() == [12]
