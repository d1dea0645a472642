"""``convert --executor``: shards on datatrove's real executors, then lerobot's aggregate.

Three short synthetic bags are converted twice, with ``--jobs 2`` and shard by shard on the
local executor with two workers; the merged dataset must be what the ``--jobs`` conversion
gives (frames, flags, statistics, side metadata, card; labels within run-to-run noise). Then
the faults at shard level (a bad bag, a vanished bag, shards that cannot merge), the SLURM
executor in script-writing mode, and no machine path in published metadata.
"""

import json
import shutil
from dataclasses import replace

import dill
import numpy as np
import pandas as pd
import pytest
import yaml
from forestdata.conversion.convert import convert
from forestdata.conversion.fleet import (
    ShardsFailedError,
    convert_shard,
    convert_sharded,
    finish,
    fleet_dir_for,
    plan,
)
from forestdata.conversion.pipeline import Options
from forestdata.conversion.profile import load_profile
from test_conversion_faults import LABELS
from test_conversion_synthetic import Motion, write_bag

from forestdata.executors import SlurmSettings
from forestdata.info import summarize
from forestdata.loader import load_episodes
from forestdata.merge import MergeError, merge_datasets

QUIET = Options(progress=False)
NAMES = ("oak_00", "oak_01", "oak_02")
FLAGS = ("observation.available", "pose.valid", "observation.lidar.heightmap_mask")


def _profile():
    p = load_profile("simulator")
    p.topics["lidar"] = replace(p.topics["lidar"], topic="/velodyne_points")
    return p


def _bags(folder, names=NAMES):
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        motion = Motion(duration=3.0 + 0.5 * i, w=0.15 - 0.1 * i)
        write_bag(folder / f"{name}.bag", motion, t0=1_700_000_000.0 + 100 * i, with_camera=i == 0)
    sites = {n: {"site": "oak-ridge", "trajectory": n.replace("_", "-")} for n in names}
    (folder / "sites.yaml").write_text(yaml.safe_dump(sites))
    return folder


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """``(tmp, bags, --jobs 2 dataset, sharded dataset, sharded labels summary)``."""
    tmp = tmp_path_factory.mktemp("fleet")
    bags = _bags(tmp / "bags")
    jobs = convert(bags, tmp / "jobs" / "ds", _profile(), jobs=2, options=QUIET, report=False)
    summary = []
    sharded = convert_sharded(
        bags, tmp / "fleet" / "ds", _profile(), executor="local", workers=2, options=QUIET,
        report=False, keep_work=True, summary=summary,
    )  # fmt: skip
    return tmp, bags, jobs, sharded, summary


def test_sharded_conversion_equals_the_jobs_conversion(both):
    _, _, jobs, sharded, summary = both
    a, b = load_episodes(jobs), load_episodes(sharded)
    assert [e["trajectory"] for e in a.episodes] == [e["trajectory"] for e in b.episodes]
    assert [s.trajectory for s in summary] == [e["trajectory"] for e in a.episodes]
    for i, (ea, eb) in enumerate(zip(a.episodes, b.episodes, strict=True)):
        for key in ("num_frames", "sources", "site", "settings", "profile"):
            assert ea[key] == eb[key], (i, key)
        xa, xb = a.arrays(i), b.arrays(i)
        for key in FLAGS:
            np.testing.assert_array_equal(xa[key], xb[key], err_msg=f"{i} {key}")
        for key in LABELS:  # Open3D's threads: equal up to the run-to-run noise
            np.testing.assert_allclose(xa[key], xb[key], atol=2e-3, err_msg=f"{i} {key}")
        np.testing.assert_array_equal(
            xa["observation.images.front"], xb["observation.images.front"]
        )
    # lerobot sees one dataset: indices renumbered, per-episode stats and identity kept
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    la, lb = (LeRobotDataset("local/forestdata", root=r) for r in (jobs, sharded))
    assert (
        (la.num_episodes, la.num_frames) == (lb.num_episodes, lb.num_frames) == (3, la.num_frames)
    )
    assert lb.hf_dataset["index"][-1] == lb.num_frames - 1
    ea, eb = (pd.read_parquet(r / "meta" / "episodes") for r in (jobs, sharded))
    for col in ("episode_index", "trajectory", "length", "dataset_from_index", "data/file_index"):
        assert ea[col].tolist() == eb[col].tolist(), col
    for col in (
        "stats/action/count",
        "stats/action/mean",
        "stats/observation.imu.linear_acceleration/max",
    ):
        np.testing.assert_allclose(np.stack(ea[col]), np.stack(eb[col]), atol=1e-6, err_msg=col)
    sa, sb = la.meta.stats, lb.meta.stats
    assert sa.keys() == sb.keys()
    for key in ("action", "observation.velocity.linear", "observation.images.front", "pose.valid"):
        for s in ("min", "max", "mean", "std", "count"):
            np.testing.assert_allclose(sa[key][s], sb[key][s], rtol=1e-3, atol=2e-3, err_msg=key)
    # forestdata info and the card read the same (but for the dataset's path and the timings)
    assert _untimed(summarize(jobs))[1:] == _untimed(summarize(sharded))[1:]
    assert _untimed((jobs / "README.md").read_text()) == _untimed(
        (sharded / "README.md").read_text()
    )


def _untimed(text: str) -> list[str]:
    return [line for line in text.splitlines() if "timing_s" not in line]


def test_rerun_skips_finished_shards(both):
    tmp, bags, _, sharded, _ = both
    shards = fleet_dir_for(sharded) / "shards"
    stamps = {p: p.stat().st_mtime_ns for p in shards.glob("*/meta/info.json")}
    assert len(stamps) == 3
    _, job = plan(bags, sharded, _profile(), None, QUIET, {})
    again = convert_sharded(
        bags, sharded, _profile(), executor="local", workers=2, options=QUIET, report=False,
        overwrite=True, keep_work=True,
    )  # fmt: skip
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # nothing converted again
    assert load_episodes(again).episodes[2]["trajectory"] == "oak-02"
    assert len(job.names) == 3  # another profile or option (here: none) plans all of them


def test_a_failed_shard_is_reported_the_others_kept_and_resumed(tmp_path, forestdata_cli):
    bags = _bags(tmp_path / "bags", NAMES[:2])
    (bags / "oak_01.bag").write_bytes(b"garbage: an interrupted copy")
    prof = tmp_path / "robot.yaml"
    prof.write_text(yaml.safe_dump(_profile().to_dict()))
    out = tmp_path / "ds"
    code, _, err = forestdata_cli(
        "convert", bags, out, "--profile", prof, "--executor", "local", "--retries", "0",
        "--quiet", "--no-report",
    )  # fmt: skip
    lines = err.strip().splitlines()
    assert code == 2 and lines[-1].startswith("error: 1 of 2 shard(s) failed: oak-01 ("), err
    assert "oak_01.bag" in lines[-1] and "finished shard(s) are kept" in lines[-1]
    assert not out.exists()
    good = fleet_dir_for(out) / "shards" / "oak-00" / "meta" / "info.json"
    stamp = good.stat().st_mtime_ns
    write_bag(bags / "oak_01.tmp.bag", Motion(duration=3.5), with_camera=False).rename(
        bags / "oak_01.bag"
    )
    again = ("convert", bags, out, "--profile", prof, "--executor", "local", "--quiet")
    code, text, err = forestdata_cli(*again, "--no-report", "--keep-work")
    assert code == 0, err
    assert good.stat().st_mtime_ns == stamp and len(load_episodes(out).episodes) == 2
    assert "oak-01" in text and f"wrote {out}" in text  # the label table, then the root
    code, _, err = forestdata_cli(*again, "--no-report", "--overwrite")  # merge only
    assert code == 0, err
    assert not fleet_dir_for(out).exists()  # removed after the merge


def test_bags_gone_mid_run_name_the_bag_and_keep_the_finished_shards(tmp_path):
    bags = _bags(tmp_path / "bags", NAMES[:2])
    out = tmp_path / "ds"
    names, job = plan(bags, out, _profile(), None, QUIET, {"options": QUIET, "report": False})
    job.retries = 0
    convert_shard(job, 0)
    (bags / "oak_01.bag").unlink()  # the second trajectory's bag is gone before its task runs
    convert_shard(job, 1)
    with pytest.raises(ShardsFailedError, match=r"1 of 2 shard\(s\) failed: oak-01 \(.*oak_01"):
        finish(job.shards, names, out, {"repo_id": "local/forestdata"})
    assert (job.shards / "oak-00" / "meta" / "info.json").is_file()


def test_merge_refuses_what_is_not_a_shard_and_other_profiles(both, tmp_path):
    _, _, _, sharded, _ = both
    shards = fleet_dir_for(sharded) / "shards"
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(MergeError, match=r"empty/meta/info.json not found: shard .* not a"):
        merge_datasets([shards / "oak-00", empty], tmp_path / "m", repo_id="local/x")
    other = tmp_path / "other"  # the same shard, as if converted with another profile
    shutil.copytree(shards / "oak-01", other)
    side = other / "meta" / "forestdata_episodes.json"
    meta = json.loads(side.read_text())
    for e in meta["episodes"]:
        e["profile"], e["trajectory"] = "montmorency", "elsewhere"
    side.write_text(json.dumps(meta))
    with pytest.raises(MergeError, match=r"different profiles \(simulator vs montmorency\)"):
        merge_datasets([shards / "oak-00", other], tmp_path / "m", repo_id="local/x")
    with pytest.raises(MergeError, match="trajectory 'oak-00' is in both shards"):
        merge_datasets([shards / "oak-00", shards / "oak-00"], tmp_path / "m", repo_id="local/x")
    assert not (tmp_path / "m").exists()


def test_slurm_executor_writes_its_job_scripts(both, tmp_path):
    _, bags, _, _, _ = both
    out = tmp_path / "ds"
    slurm = SlurmSettings(partition="forest", time="01:30:00", cpus_per_task=3, dry_run=True)
    submit = convert_sharded(
        bags, out, _profile(), executor="slurm", slurm=slurm, options=QUIET, report=False
    )
    logs = fleet_dir_for(out) / "logs"
    text = (logs / "shards" / "launch_script.slurm").read_text()
    for line in ("--array=0-2", "--partition=forest", "--time=01:30:00", "--cpus-per-task=3"):
        assert f"#SBATCH {line}" in text, text
    assert f"launch_pickled_pipeline {logs / 'shards' / 'executor.pik'}" in text
    merge = (logs / "merge" / "launch_script.slurm").read_text()
    assert "#SBATCH --array=0-0" in merge and "--cpus-per-task=1" in merge
    assert "--dependency=afterany:$jid" in submit.read_text()
    with open(logs / "shards" / "executor.pik", "rb") as f:  # what each array task loads
        executor = dill.load(f)
    (step,) = executor.pipeline
    assert step.job.names == ["oak-00", "oak-01", "oak-02"] and executor.world_size == 3
    assert not out.exists()


def test_no_machine_path_in_published_metadata(both, tmp_path):
    from forestdata.models.train import train

    tmp, _, jobs, sharded, _ = both
    for root in (jobs, sharded):
        meta = json.loads((root / "meta" / "forestdata_episodes.json").read_text())
        assert meta["episodes"][0]["settings"]["source_paths"] == ["oak_00.bag"]
        for path in [*root.glob("meta/*.json"), root / "README.md"]:
            assert str(tmp) not in path.read_text(), path
    fast = {"train.batch_size": 2, "train.seq_len": 8, "train.threads": 1, "train.log_every": 1}
    model = train(
        "mrssm-newelbo",
        sharded,
        tmp_path / "m",
        steps=2,
        preset="tiny",
        overrides=fast,
        progress=False,
    )
    meta = json.loads((model / "meta.json").read_text())
    assert meta["data_root"] == "ds"
    assert str(tmp) not in (model / "meta.json").read_text()


def test_a_shard_whose_task_was_killed_is_named_and_the_finished_ones_kept(tmp_path):
    """A task process killed by the system leaves neither done.json nor failed.json: the run's
    end names the shard (the local executor goes on: tests/test_task_processes.py)."""
    shards = tmp_path / "shards"
    (shards / "oak-00" / "meta").mkdir(parents=True)
    (shards / "oak-00" / "meta" / "info.json").write_text("{}")
    (shards / "oak-00.done.json").write_text(json.dumps({"fingerprint": {}, "labels": []}))
    with pytest.raises(ShardsFailedError, match=r"1 of 2 shard\(s\) failed: oak-01: no result"):
        finish(shards, ["oak-00", "oak-01"], tmp_path / "out", {})
    assert (shards / "oak-00" / "meta" / "info.json").is_file()
    assert not (tmp_path / "out").exists()
