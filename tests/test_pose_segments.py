"""Pose validity and segments (``pose.valid``, ``pose.segment``) through the writer, the loader
and the evaluator: windows never span a break, the evaluator scores no horizon that crosses a
break or an invalid pose and says how many it skipped, and a dataset written before the two
features loads as all valid, one segment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from forestdata.models.baselines import ControlBaseline
from forestdata.models.config import CONDITIONS
from forestdata.models.data import episode_window
from forestdata.models.evaluate import evaluate_predictor
from forestdata.models.metrics import pose_errors
from synthetic import make_episode

from forestdata.dataset import write_dataset
from forestdata.loader import load_episodes
from forestdata.schema import Schema

SCHEMA = Schema(image_size=16, heightmap_cells=8)
N = 60
GAP = np.arange(20, 25)  # frames of a lidar gap: pose invalid
BREAK = 25  # first frame of segment 1 (the gap was not bridged)


def _episode(trajectory: str, with_break: bool):
    ep = make_episode(SCHEMA, N, seed=len(trajectory), trajectory=trajectory)
    valid = np.ones((N, 1), dtype=bool)
    segment = np.zeros((N, 1), dtype=np.int64)
    if with_break:
        valid[GAP] = False
        segment[BREAK:] = 1
    ep.frames["pose.valid"], ep.frames["pose.segment"] = valid, segment
    return ep


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    episodes = [_episode("broken", True), _episode("whole", False)]
    return write_dataset(tmp_path_factory.mktemp("seg") / "ds", episodes, SCHEMA)


def test_windows_never_span_a_break(root):
    fd = load_episodes(root)
    a = fd.arrays(0)
    assert a["pose.valid"].shape == (N, 1) and a["pose.valid"].dtype == bool
    np.testing.assert_array_equal(np.flatnonzero(~a["pose.valid"][:, 0]), GAP)
    np.testing.assert_array_equal(a["pose.segment"][:, 0], (np.arange(N) >= BREAK).astype(int))
    length = 10
    windows = fd.windows([0, 1], length=length)
    starts = {ep: [s for e, s in windows.index if e == ep] for ep in (0, 1)}
    # episode 0: every start whose frames stay before frame 25 or start at it or later
    assert starts[0] == [*range(0, BREAK - length + 1), *range(BREAK, N - length + 1)]
    assert starts[1] == list(range(0, N - length + 1))  # one segment: every start
    for i in range(len(windows)):
        w = windows[i]
        assert w["pose_segment"].shape == (length,)
        assert len(set(w["pose_segment"].tolist())) == 1
    # the whole episode as one window (what the evaluator reads) goes across the break
    whole = episode_window(fd, 0)
    assert whole["pose_segment"].tolist() == a["pose.segment"][:, 0].tolist()
    assert whole["pose_valid"].tolist() == a["pose.valid"][:, 0].tolist()


def test_evaluator_skips_horizons_across_breaks_and_invalid_poses(root):
    fd = load_episodes(root)
    window = episode_window(fd, 0)
    horizon = 10
    r = pose_errors(ControlBaseline(), window, CONDITIONS["all"], horizon)
    scored = set(r["starts"].tolist())
    assert scored  # some horizons stay inside one segment
    for t in range(10, N - horizon):  # start_frames: 1 s of context first
        crosses = any(t <= g <= t + horizon for g in GAP) or t < BREAK <= t + horizon
        assert (t in scored) == (not crosses), t
    assert r["skipped"] == (N - horizon - 10) - len(scored)
    res = evaluate_predictor(ControlBaseline(), fd, [0, 1], horizons={"1s": horizon})
    one = res["all"]["1s"]
    assert one["skipped_starts"] == r["skipped"]  # episode 1 is whole: nothing skipped there
    assert one["n"] == len(scored) + (N - horizon - 10)


def test_dataset_written_before_the_features_loads_as_one_valid_segment(tmp_path):
    """The two columns dropped from the data files and from ``meta/info.json``: the loader
    gives every frame a valid pose in segment 0, and windows run everywhere."""
    import pyarrow.parquet as pq

    root = write_dataset(tmp_path / "ds", [_episode("broken", True)], SCHEMA)
    for path in (root / "data").glob("*/*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table.drop(["pose.valid", "pose.segment"]), path)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    del info["features"]["pose.valid"], info["features"]["pose.segment"]
    info_path.write_text(json.dumps(info))
    fd = load_episodes(root)
    a = fd.arrays(0)
    assert a["pose.valid"].all() and (a["pose.segment"] == 0).all()
    assert len(fd.windows([0], length=10)) == N - 10 + 1
