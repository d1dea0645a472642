"""``convert --executor local|slurm``: one shard per trajectory on datatrove, then one merge.

The engine is datatrove's (what LeRobot ports DROID and AgiBot with): ``ConvertShard``, a
``PipelineStep``, converts trajectory ``rank`` of the plan into its shard, a complete dataset
(``convert`` on that one trajectory); ``LocalPipelineExecutor`` runs the shards in worker
processes on this machine, ``SlurmPipelineExecutor`` as a SLURM job array, with the merge
(``MergeShards``: ``forestdata.merge.merge_datasets``) a second job that waits for it.

Layout, beside ``OUT_ROOT`` (shared storage on a cluster): ``.OUT_ROOT.fleet/``

- ``shards/<trajectory>/``: a finished shard (written by ``DatasetWriter``: complete or absent);
  ``shards/<trajectory>.done.json``: its fingerprint (``convert.fingerprint``: source files,
  profile, options, site) and label summary; ``shards/<trajectory>.failed.json``: the bag and
  the error of a shard that failed after its retries;
- ``logs/``: datatrove's logging folder (per-task logs, stats; on SLURM the job scripts).

Resume at shard level: a shard whose ``done.json`` holds the fingerprint of the current plan is
not converted again (its task is not even launched); a failed one is tried ``retries`` more
times in its task, then recorded, and the other shards go on. The merge runs only once every
shard is finished; otherwise the failures are one ``ShardsFailedError`` (exit status 2) and the
finished shards are kept. A killed worker loses only its own shard (its work dir
``shards/.<trajectory>.work`` lets the rerun resume it). The fleet folder is removed after a
successful merge unless ``keep_work``.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from datatrove.pipeline.base import PipelineStep
from forestdata.conversion.bag import find_trajectories, read_sites_file
from forestdata.conversion.convert import convert, fingerprint, resolve_sites
from forestdata.conversion.pipeline import Options
from forestdata.conversion.profile import Profile, load_profile
from forestdata.conversion.summary import TrajectoryLabels

from forestdata.errors import UserError
from forestdata.executors import (
    SlurmSettings,
    check_executor,
    local_executor,
    run_slurm,
    slurm_executor,
)
from forestdata.workers import limit_threads


class ShardsFailedError(UserError, RuntimeError):
    """Shards that failed after their retries: each named by its bag and error."""


@dataclass
class ShardJob:
    """What every shard task needs (pickled into each worker or SLURM task). Index ``rank``
    of ``stems`` / ``names`` / ``bags`` / ``fingerprints`` is datatrove's task ``rank``."""

    bag_dir: Path
    shards: Path
    profile: Profile
    stems: list[str]  # the trajectory's stem in bag_dir (``bag.Trajectory.name``)
    names: list[str]  # its trajectory name: the shard's folder
    bags: list[str]  # its first bag, named in a failure
    fingerprints: list[dict]
    convert_args: dict = field(default_factory=dict)  # ``convert``'s keyword arguments
    retries: int = 1
    threads: int = 1  # per task (numpy, Open3D, kiss-icp)


def fleet_dir_for(out_root: Path) -> Path:
    out_root = Path(out_root).absolute()
    return out_root.parent / f".{out_root.name}.fleet"


def _done_file(shards: Path, name: str) -> Path:
    return shards / f"{name}.done.json"


def _failed_file(shards: Path, name: str) -> Path:
    return shards / f"{name}.failed.json"


def shard_is_done(shards: Path, name: str, fp: dict) -> bool:
    """Whether shard ``name`` is finished and was made from fingerprint ``fp``."""
    done = _done_file(shards, name)
    if not done.is_file() or not (shards / name / "meta" / "info.json").is_file():
        return False
    return json.loads(done.read_text())["fingerprint"] == json.loads(json.dumps(fp, default=str))


def convert_shard(job: ShardJob, rank: int) -> None:
    """Convert trajectory ``rank`` of ``job`` into its shard, up to ``1 + retries`` tries; a
    shard that still fails is recorded in its ``failed.json`` (nothing is raised: the other
    shards of the run go on)."""
    name, fp = job.names[rank], job.fingerprints[rank]
    if shard_is_done(job.shards, name, fp):
        return
    limit_threads(job.threads)
    _failed_file(job.shards, name).unlink(missing_ok=True)
    _done_file(job.shards, name).unlink(missing_ok=True)
    error = None
    for _ in range(1 + job.retries):
        labels: list[TrajectoryLabels] = []
        try:
            convert(
                job.bag_dir,
                job.shards / name,
                job.profile,
                resume=True,
                overwrite=True,
                trajectories=[job.stems[rank]],
                summary=labels,
                **job.convert_args,
            )
        except Exception as e:  # noqa: BLE001 - recorded with its bag, and retried
            error = e
            continue
        record = {"fingerprint": fp, "labels": [asdict(x) for x in labels]}
        _done_file(job.shards, name).write_text(json.dumps(record, default=str))
        return
    notes = "".join(f"; {n}" for n in getattr(error, "__notes__", ()))
    failure = {
        "trajectory": name,
        "bag": job.bags[rank],
        "error": f"{type(error).__name__}: {error}{notes}",
        "tries": 1 + job.retries,
    }
    _failed_file(job.shards, name).write_text(json.dumps(failure))


class ConvertShard(PipelineStep):
    """datatrove step: task ``rank`` converts trajectory ``rank`` of its ``ShardJob``."""

    name = "forestdata convert shard"
    type = "conversion"

    def __init__(self, job: ShardJob) -> None:
        super().__init__()
        self.job = job

    def run(self, data=None, rank: int = 0, world_size: int = 1) -> None:
        convert_shard(self.job, rank)


def finish(
    shards: Path, names: list[str], out_root: Path, merge_args: dict
) -> list[TrajectoryLabels]:
    """After the shard tasks: the failures as one ``ShardsFailedError`` (the finished shards
    are kept), else the merged dataset at ``out_root`` (``merge_datasets``, shards in
    trajectory order); returns the label summary of each trajectory."""
    from forestdata.merge import merge_datasets

    failed = [json.loads(p.read_text()) for n in names if (p := _failed_file(shards, n)).is_file()]
    failed_names = {f["trajectory"] for f in failed}
    missing = [n for n in names if not _done_file(shards, n).is_file()]
    if missing:
        what = [f"{f['trajectory']} ({f['bag']}): {f['error']}" for f in failed]
        what += [
            f"{n}: no result (its task process was killed, most often for lack of memory)"
            for n in missing
            if n not in failed_names
        ]
        raise ShardsFailedError(
            f"{len(missing)} of {len(names)} shard(s) failed: {'; '.join(what)}; the "
            f"{len(names) - len(missing)} finished shard(s) are kept in {shards}: the same "
            "command converts only the rest"
        )
    merge_datasets([shards / n for n in names], out_root, **merge_args)
    labels = []
    for n in names:
        labels += [
            TrajectoryLabels(**x) for x in json.loads(_done_file(shards, n).read_text())["labels"]
        ]
    return labels


class MergeShards(PipelineStep):
    """datatrove step (one task, after every shard task): ``finish``."""

    name = "forestdata merge shards"
    type = "conversion"

    def __init__(self, shards: Path, names: list[str], out_root: Path, merge_args: dict) -> None:
        super().__init__()
        self.shards, self.names, self.out_root, self.merge_args = (
            shards,
            names,
            out_root,
            merge_args,
        )

    def run(self, data=None, rank: int = 0, world_size: int = 1) -> None:
        finish(self.shards, self.names, self.out_root, self.merge_args)


def plan(
    bag_dir: Path,
    out_root: Path,
    profile: Profile,
    site: str | None,
    options: Options,
    convert_args: dict,
) -> tuple[list[str], ShardJob]:
    """``(every trajectory name in order, the job of the shards still to convert)``."""
    sites_file = read_sites_file(bag_dir)
    trajs = find_trajectories(bag_dir, sites_file)
    names = resolve_sites(trajs, profile, sites_file, site)
    shards = fleet_dir_for(out_root) / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    job = ShardJob(bag_dir, shards, profile, [], [], [], [], convert_args)
    for t in trajs:
        s, name = names[t.name]
        fp = fingerprint(t, profile, options, s) | {"convert": convert_args}
        if not shard_is_done(shards, name, fp):
            job.stems.append(t.name)
            job.names.append(name)
            job.bags.append(str(t.paths[0]))
            job.fingerprints.append(json.loads(json.dumps(fp, default=str)))
    return [names[t.name][1] for t in trajs], job


def _on_slurm(job: ShardJob, merge: MergeShards, fleet: Path, slurm: SlurmSettings) -> Path:
    """The shard array (``slurm.cpus_per_task`` cores a task), then the one-task merge job
    after it; ``slurm.dry_run``: their scripts and ``fleet/submit.sh`` only (its path)."""
    job.threads = slurm.cpus_per_task
    logs, jobs = fleet / "logs", []
    if job.names:
        step = ConvertShard(job)
        jobs.append(
            slurm_executor([step], len(job.names), logs / "shards", slurm, "forestdata-shards")
        )
    depends = jobs[-1] if jobs else None
    merge_job = {"cpus_per_task": 1, "mem_per_cpu_gb": 8}
    jobs.append(
        slurm_executor([merge], 1, logs / "merge", slurm, "forestdata-merge", depends, **merge_job)
    )
    return run_slurm(jobs, fleet / "submit.sh", slurm.dry_run)


def convert_sharded(
    bag_dir: Path,
    out_root: Path,
    profile: str | Path | Profile = "simulator",
    *,
    executor: str = "local",
    workers: int = 1,
    retries: int = 1,
    slurm: SlurmSettings | None = None,
    site: str | None = None,
    options: Options | None = None,
    overwrite: bool = False,
    keep_work: bool = False,
    repo_id: str = "local/forestdata",
    license: str = "apache-2.0",
    summary: list | None = None,
    **convert_args,
) -> Path:
    """Convert ``bag_dir`` to the dataset ``out_root`` shard by shard on datatrove's
    ``executor`` (``local``: ``workers`` processes here; ``slurm``: a job array, and the
    merge job after it), resuming from the finished shards of an earlier run. Returns
    ``out_root``; with ``slurm.dry_run`` nothing is submitted and the returned path is the
    ``submit.sh`` that would submit the jobs. ``convert_args``: ``convert``'s options
    (``report``, ``use_videos``, ``max_episode_frames``, ``strict``, ...), given to every
    shard. ``summary``, when given, receives the label summary of each trajectory."""
    check_executor(executor)
    options = options or Options()
    profile = profile if isinstance(profile, Profile) else load_profile(profile)
    bag_dir, out_root = Path(bag_dir).absolute(), Path(out_root).absolute()
    if out_root.exists() and not overwrite:
        raise FileExistsError(f"{out_root} already exists; pass --overwrite to replace it")
    shard_args = {"options": replace(options, progress=False), "site": site}
    shard_args |= {"repo_id": repo_id, "license": license, **convert_args}
    names, job = plan(bag_dir, out_root, profile, site, options, shard_args)
    job.retries = retries
    merge_args = {
        "repo_id": repo_id,
        "license": license,
        "overwrite": overwrite,
        "description": f"Converted from {len(names)} bag(s) with profile '{profile.name}'.",
    }
    fleet = fleet_dir_for(out_root)
    merge = MergeShards(job.shards, names, out_root, merge_args)
    if executor == "slurm":
        return _on_slurm(job, merge, fleet, slurm or SlurmSettings())
    if job.names:
        job.threads = max(1, (os.cpu_count() or 1) // max(1, workers))
        quiet = not options.progress
        local_executor([ConvertShard(job)], len(job.names), workers, fleet / "logs", quiet).run()
    labels = finish(job.shards, names, out_root, merge_args)
    if summary is not None:
        summary.extend(labels)
    if not keep_work:
        shutil.rmtree(fleet, ignore_errors=True)
    return out_root
