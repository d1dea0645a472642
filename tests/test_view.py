"""Looking at a dataset: ``forestdata view`` (MP4 / GIF) and lerobot's own viewer (rerun)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from synthetic import make_episode
from typer.testing import CliRunner

from forestdata.cli import app
from forestdata.dataset import DatasetWriter
from forestdata.errors import InputError, UnknownNameError
from forestdata.geometry import quat_from_yaw, yaw_rate
from forestdata.schema import DT, MODALITIES, Schema
from forestdata.view import episode_series, render_episode

BIN = Path(sys.executable).parent
LENGTHS = (12, 9)


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    schema = Schema()
    av = np.ones((LENGTHS[0], len(MODALITIES)), dtype=bool)
    av[4:7, MODALITIES.index("lidar")] = False
    av[2:5, MODALITIES.index("velocity_angular")] = False
    path = tmp_path_factory.mktemp("view") / "ds"
    with DatasetWriter(path, schema) as writer:
        writer.add_episode(make_episode(schema, LENGTHS[0], 0, "traj-a", available=av))
        writer.add_episode(make_episode(schema, LENGTHS[1], 1, "traj-b"))
    return path


def test_yaw_rate_of_a_relative_rotation():
    rates = np.array([0.0, 0.3, -1.2])
    assert np.allclose(yaw_rate(quat_from_yaw(rates * DT), DT), rates)


def test_series_leave_out_missing_measurements(root):
    from forestdata.loader import load_episodes

    s = episode_series(load_episodes(root).arrays(0))
    assert len(s["t"]) == LENGTHS[0] and np.isclose(s["t"][-1], (LENGTHS[0] - 1) * DT)
    assert np.isnan(s["w"][2:5]).all() and np.isfinite(s["w"][5:]).all()
    assert np.isfinite(s["v"]).all() and np.isfinite(s["cmd_w"]).all()


def test_view_writes_mp4_and_gif_with_one_frame_per_rendered_step(root, tmp_path):
    import imageio.v2 as imageio
    from PIL import Image

    r = CliRunner().invoke(app, ["view", str(root), "0", "--out", str(tmp_path / "a.mp4")])
    assert r.exit_code == 0, r.output
    reader = imageio.get_reader(tmp_path / "a.mp4")
    assert reader.count_frames() == LENGTHS[0]
    assert reader.get_meta_data()["size"] == (1024, 576)
    reader.close()
    gif = render_episode(root, 1, tmp_path / "b.gif", every=2, progress=False)
    with Image.open(gif) as im:
        assert im.n_frames == len(range(0, LENGTHS[1], 2))
        assert im.info["duration"] == 200


def test_view_rejects_what_it_cannot_do(root, tmp_path):
    with pytest.raises(UnknownNameError, match="no episode 2"):
        render_episode(root, 2, tmp_path / "x.mp4", progress=False)
    with pytest.raises(InputError, match=r"\.mp4 or \.gif"):
        render_episode(root, 0, tmp_path / "x.avi", progress=False)


def test_lerobot_dataset_viz_saves_a_rerun_recording(root, tmp_path):
    """lerobot's own viewer (``lerobot-dataset-viz``, rerun) reads a forestdata dataset."""
    import rerun as rr

    cmd = [BIN / "lerobot-dataset-viz", "--repo-id", "local/forestdata", "--root", root]
    cmd += ["--episode-index", "1", "--save", "1", "--output-dir", tmp_path, "--num-workers", "0"]
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rrd = tmp_path / "local_forestdata_episode_1.rrd"
    table = rr.dataframe.load_recording(rrd).view(index="frame_index", contents="/**").select()
    table = table.read_all()
    assert table.num_rows == LENGTHS[1]
    columns = " ".join(table.column_names)
    assert "/observation.images.front:Image" in columns and "/action/1:Scalars" in columns
    assert "/state/9:Scalars" in columns  # observation.state: 10 values
