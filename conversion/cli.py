"""Commands ``forestdata inspect``, ``convert`` and ``map`` (registered in ``forestdata.cli``).

Heavy imports live inside the functions so that ``forestdata --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

import typer

from forestdata.dataset import MAX_EPISODE_FRAMES

EXECUTOR_HELP = (
    "Convert shard by shard on datatrove (one complete dataset per trajectory, then one merge; "
    "finished shards are kept and skipped on rerun): 'local' (--jobs workers here) or 'slurm' "
    "(a job array, then the merge job)."
)
SLURM_HELP = (
    "With --executor slurm, KEY=VALUE (repeatable): partition, time, cpus_per_task, "
    "mem_per_cpu_gb (default cpu, 04:00:00, 2, 4); dry_run=1: write the job scripts and "
    "submit.sh, submit nothing."
)


def inspect(
    bag: Path = typer.Argument(..., help="A ROS 1 .bag, a ROS 2 bag folder, or a folder of bags."),
    profile: str = typer.Option("simulator", help="Profile name (shipped) or YAML file."),
    assume_serialization: str = typer.Option(
        None,
        help="Read ROS 2 bags whose metadata leaves the serialization format empty as this "
        "format (cdr).",
    ),
    write_profile: Path = typer.Option(
        None,
        help="Write a starting profile YAML for the bag (its first trajectory) to this file: "
        "each role filled by the topic of a matching type or name; check the lines marked "
        "CHECK. The roles are then matched with it instead of --profile.",
    ),
    overwrite: bool = typer.Option(False, help="With --write-profile: replace an existing file."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """List topics, types, counts, rates, time span, and the profile roles each topic fills."""
    from forestdata.conversion.bag import find_trajectories, read_sites_file
    from forestdata.conversion.inspect import inspect_bag
    from forestdata.conversion.profile import load_profile

    # errors (a bad bag or profile, an existing file) end in forestdata.cli.run: one line
    if write_profile is not None and write_profile.exists() and not overwrite:
        raise FileExistsError(f"{write_profile} already exists; pass --overwrite to replace it")
    trajs = find_trajectories(bag, read_sites_file(bag))
    prof = None if write_profile else load_profile(profile)
    for i, traj in enumerate(trajs):  # the first trajectory scaffolds the profile
        scaffold = write_profile if i == 0 else None
        typer.echo(inspect_bag(traj, prof, assume_serialization, not quiet, scaffold, overwrite))
        if scaffold is not None:
            prof = load_profile(scaffold)
    if write_profile is not None:
        typer.echo(f"wrote {write_profile} (from trajectory {trajs[0].name})")


def convert(
    bag_dir: Path = typer.Argument(..., help="Folder of bags (or one bag / ROS 2 folder)."),
    out_root: Path = typer.Argument(..., help="Dataset root to write (must not exist)."),
    profile: str = typer.Option("simulator", help="Profile name (shipped) or YAML file."),
    jobs: int = typer.Option(
        1, help="Bags converted in parallel processes (with --executor local: its workers)."
    ),
    executor: str = typer.Option(None, help=EXECUTOR_HELP),
    retries: int = typer.Option(1, help="With --executor: tries more for a failed shard."),
    slurm: list[str] = typer.Option(None, help=SLURM_HELP),
    resume: bool = typer.Option(
        False,
        help="Reuse the finished per-bag caches of an interrupted run (work dir beside OUT_ROOT).",
    ),
    site: str = typer.Option(
        None, help="Site name for bags that sites.yaml and the profile do not name."
    ),
    refine: bool = typer.Option(
        True,
        help="Point-to-plane refinement (needs Open3D); "
        "--no-refine uses kiss-icp alone (less accurate labels).",
    ),
    image_size: int = typer.Option(None, help="Camera image side in pixels (default: profile)."),
    max_seconds: float = typer.Option(None, help="Convert only the first seconds of each bag."),
    assume_serialization: str = typer.Option(
        None, help="Serialization format for ROS 2 bags whose metadata leaves it empty (cdr)."
    ),
    overwrite: bool = typer.Option(False, help="Replace OUT_ROOT once the new one is complete."),
    keep_work: bool = typer.Option(False, help="Keep the per-bag caches after writing."),
    report: bool = typer.Option(
        True, help="Write a report figure per episode under OUT_ROOT/reports/."
    ),
    repo_id: str = typer.Option("local/forestdata", help="LeRobot repo id of the dataset."),
    video: bool = typer.Option(
        False, help="Store the camera as AV1 video instead of PNG frames (see the README)."
    ),
    max_episode_frames: int = typer.Option(
        MAX_EPISODE_FRAMES,
        help="Write a longer trajectory as consecutive LeRobot episodes of at most this many "
        "frames (10 a second; bounds the writer's memory); 0: one episode per trajectory.",
    ),
    license: str = typer.Option(
        "apache-2.0", help="Licence of the dataset card (a hub licence id, e.g. cc-by-4.0)."
    ),
    strict: bool = typer.Option(
        False, "--strict", help="Under 90 % of a bag's velocity labels kept: an error, no warning."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Convert bags to a forestdata (LeRobot v3.0) dataset: one episode per trajectory."""
    from forestdata.conversion.convert import convert as run
    from forestdata.conversion.pipeline import Options
    from forestdata.conversion.summary import format_summary

    opts = Options(
        refine=refine,
        assume_serialization=assume_serialization,
        image_size=image_size,
        max_seconds=max_seconds,
        progress=not quiet,
    )
    # errors (a bad bag or profile, an existing OUT_ROOT) end in forestdata.cli.run: one line
    labels = []  # per trajectory, what its episode holds: the table printed at the end
    common = dict(
        site=site, options=opts, overwrite=overwrite, keep_work=keep_work, repo_id=repo_id,
        report=report, use_videos=video, max_episode_frames=max_episode_frames or None,
        license=license, strict=strict, summary=labels,
    )  # fmt: skip
    if executor is None:
        root = run(bag_dir, out_root, profile, jobs=jobs, resume=resume, **common)
    elif (
        root := _sharded(bag_dir, out_root, profile, executor, jobs, retries, slurm, common)
    ) is None:
        return
    typer.echo(format_summary(labels))
    if report:
        typer.echo(f"reports: {root / 'reports'}")
    typer.echo(f"wrote {root}")


def _sharded(bag_dir, out_root, profile, executor, jobs, retries, slurm, common) -> Path | None:
    """``convert --executor``: the merged dataset's root, or ``None`` once the SLURM jobs are
    submitted (or, with ``dry_run=1``, written)."""
    from forestdata.conversion.fleet import convert_sharded

    from forestdata.executors import slurm_settings

    settings = slurm_settings(slurm or [])
    root = convert_sharded(
        bag_dir, out_root, profile, executor=executor, workers=jobs, retries=retries,
        slurm=settings, **common,
    )  # fmt: skip
    if executor == "local":
        return root
    typer.echo(f"SLURM jobs {'written' if settings.dry_run else 'submitted'}: {root}")
    return None


def map(  # noqa: A001 - the command's name
    root: Path = typer.Argument(..., help="Dataset root written by `forestdata convert`."),
    episode: int = typer.Argument(..., help="Episode index."),
    out: Path = typer.Argument(..., help="Point cloud file (.ply, .pcd, .xyz)."),
    bag_dir: Path = typer.Option(None, help="Folder of the source bags (default: recorded)."),
    voxel: float = typer.Option(0.1, help="Voxel size of the exported map, m."),
    profile: str = typer.Option(None, help="Profile (default: the one the episode used)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Export an episode's registered lidar map (gravity-aligned map frame) as a point cloud."""
    from forestdata.conversion.mapping import export_map

    n = export_map(
        root, episode, out, bag_dir=bag_dir, voxel=voxel, profile=profile, progress=not quiet
    )
    typer.echo(f"wrote {out} ({n} points)")
