"""``convert``: a folder of bags -> a dataset, bags in parallel processes, resumable.

Layout while converting ``OUT_ROOT``: the work dir ``OUT_ROOT.parent/.OUT_ROOT.name.work/``
holds one finished cache folder per trajectory (``pipeline.process_trajectory``; the format is
``cache``'s); only once every trajectory has its cache is the dataset written (by the
foundation's ``DatasetWriter``, which writes into a temporary sibling and renames it into
place). So an interrupted run leaves no ``OUT_ROOT``, and ``--resume`` reuses the finished
caches (a cache is reused only if it was made from the same source files, profile and
settings). The work dir is removed after a successful write unless ``keep_work`` is set.

``convert`` runs: find the trajectories and their sites -> plan (which caches to make, which
to reuse) -> process (``process_trajectory`` per trajectory, in ``jobs`` processes) -> the
schema of the caches -> the label check (``summary``) -> report figures -> write the dataset.
"""

from __future__ import annotations

import json
import shutil
from concurrent.futures import as_completed
from dataclasses import asdict
from pathlib import Path

from forestdata.conversion.bag import BagError, find_trajectories, read_sites_file
from forestdata.conversion.cache import EPISODE_FILE, FINGERPRINT_FILE, load_cache, read_meta
from forestdata.conversion.pipeline import Options, process_trajectory
from forestdata.conversion.profile import Profile, load_profile
from forestdata.conversion.summary import check_labels, trajectory_labels

from forestdata.dataset import MAX_EPISODE_FRAMES
from forestdata.workers import worker_pool, worker_result


def work_dir_for(out_root: Path) -> Path:
    out_root = Path(out_root).absolute()
    return out_root.parent / f".{out_root.name}.work"


#: The cache folders' format: 2 since ``observation.velocity.*`` are causal and
#: ``label.velocity.*`` hold the smoothed labels (a cache of format 1 is converted again).
CACHE_FORMAT = 2


def fingerprint(traj, profile: Profile, options: Options, site: str) -> dict:
    """What a cache (or a shard) was made from: the source files (path, size, mtime), the
    profile, the options and the site; equal fingerprints, the same result."""
    files = []
    for p in traj.paths:
        st = p.stat() if p.is_file() else None
        files.append([str(p.absolute()), st.st_size if st else None, st.st_mtime if st else None])
    return {
        "format": CACHE_FORMAT,
        "files": files,
        "profile": profile.to_dict(),
        "options": asdict(options) | {"progress": None},
        "site": site,
    }


def resolve_sites(trajs, profile: Profile, sites_file: dict, site_flag: str | None) -> dict:
    """trajectory stem -> ``(site, trajectory name)``: sites.yaml beside the bags, then the
    profile's ``sites``, then ``--site``; an episode without a site is an error."""
    out = {}
    for t in trajs:
        entry, known = sites_file.get(t.name), profile.sites.get(t.name)
        if entry:
            out[t.name] = (str(entry["site"]), str(entry.get("trajectory", t.name)))
        elif known:
            out[t.name] = (known.site, known.trajectory or t.name)
        elif site_flag:
            out[t.name] = (site_flag, t.name)
        else:
            raise BagError(
                f"no site for bag '{t.name}': add it to sites.yaml beside the bags "
                f"({{{t.name}: {{site: NAME, trajectory: NAME}}}}), to the profile's 'sites', "
                "or pass --site NAME"
            )
    return out


def _select(trajs, stems: list[str] | None, bag_dir: Path) -> list:
    """The trajectories of ``stems`` (``None``: all), in their order; a stem no longer found
    (its bags moved or deleted since the run was planned) is a ``BagError`` naming it."""
    if stems is None:
        return trajs
    by_name = {t.name: t for t in trajs}
    missing = [s for s in stems if s not in by_name]
    if missing:
        raise BagError(f"{bag_dir}: the bag(s) of trajectory {', '.join(missing)} are gone")
    return [by_name[s] for s in stems]


def _run_one(args):
    traj, profile, work, site, name, options, position, fp = args
    folder = process_trajectory(traj, profile, work, site, name, options, position)
    (folder / FINGERPRINT_FILE).write_text(json.dumps(fp, default=str))
    return name, str(folder)


def _prepare_work_dir(out_root: Path, resume: bool) -> Path:
    """The work dir of ``out_root``: emptied unless resuming."""
    work = work_dir_for(out_root)
    if work.exists() and not resume:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    return work


def _plan(trajs, names, profile, options, work: Path, resume: bool, jobs: int):
    """``(todo, done)``: the ``_run_one`` arguments of the trajectories to convert, and the
    finished caches ``--resume`` reuses (made from the same files, profile and settings)."""
    todo, done = [], {}
    for i, t in enumerate(trajs):
        s, name = names[t.name]
        fp = fingerprint(t, profile, options, s)
        folder = work / name
        if resume and (folder / EPISODE_FILE).is_file() and (folder / FINGERPRINT_FILE).is_file():
            if json.loads((folder / FINGERPRINT_FILE).read_text()) == json.loads(
                json.dumps(fp, default=str)
            ):
                done[name] = folder
                continue
        todo.append((t, profile, work, s, name, options, i + 1 if jobs > 1 else 1, fp))
    return todo, done


def _process(todo: list, jobs: int, total: int, options: Options) -> dict[str, Path]:
    """Run ``process_trajectory`` for each of ``todo``, in ``jobs`` processes; name -> cache.
    The progress bar counts ``total`` trajectories, those not in ``todo`` already done."""
    from tqdm import tqdm

    progress = tqdm(
        total=total,
        initial=total - len(todo),
        desc="bags",
        unit="bag",
        position=0,
        disable=not options.progress,
    )
    done = {}
    if jobs > 1 and len(todo) > 1:
        with worker_pool(jobs) as ex:  # spawned, the cores shared out (no oversubscription)
            futures = {ex.submit(_run_one, a): a[4] for a in todo}  # -> trajectory name
            for f in as_completed(futures):
                name, folder = worker_result(f, f"conversion of {futures[f]}")
                done[name] = Path(folder)
                progress.update(1)
    else:
        for a in todo:
            name, folder = _run_one(a)
            done[name] = Path(folder)
            progress.update(1)
    progress.close()
    return done


def _schema(caches: list[Path], profile: Profile, with_truth: bool | None):
    """The dataset schema of the caches: truth when every one has it (or as asked)."""
    from forestdata.schema import Schema

    metas = [read_meta(folder) for folder in caches]
    truth = all(m["has_truth"] for m in metas) if with_truth is None else with_truth
    if truth and not all(m["has_truth"] for m in metas):
        raise BagError("--with-truth: not every bag has a ground-truth topic")
    image_size = {m["settings"]["image_size"] for m in metas}
    if len(image_size) != 1:
        raise BagError(f"episodes were converted with different image sizes {image_size}")
    return Schema(
        image_size=image_size.pop(),
        heightmap_cells=profile.heightmap.cells,
        heightmap_size_m=profile.heightmap.size_m,
        with_truth=truth,
        terrain_names=tuple(profile.terrain_classes),
    )


def _report_figures(caches: list[tuple[str, Path]], report_dir: Path) -> None:
    """One figure per ``(trajectory name, cache folder)``: ``report_dir/<name>.png``."""
    from forestdata.conversion.report import episode_figure

    for name, folder in caches:
        episode_figure(folder, report_dir / f"{name}.png")


def _write_dataset(out_root, schema, caches: list[Path], desc, options, writer_options) -> None:
    """The dataset at ``out_root`` from the cache folders, in order (``DatasetWriter``)."""
    from tqdm import tqdm

    from forestdata.dataset import DatasetWriter

    if not options.progress:  # lerobot's save_episode runs datasets' map, with its own bars
        import datasets

        datasets.disable_progress_bars()
    with DatasetWriter(out_root, schema, description=desc, **writer_options) as writer:
        for folder in tqdm(caches, desc="writing", unit="episode", disable=not options.progress):
            writer.add_episode(load_cache(folder, schema))


def _keep_or_remove_work(work: Path, err: Exception) -> None:
    """After a failed conversion: a work dir holding finished caches is kept for
    ``--resume``, which the error's one line then says (``errors.message`` shows its notes);
    one holding none is removed."""
    from forestdata.errors import is_user_error

    finished = sorted(p.name for p in work.iterdir() if (p / FINGERPRINT_FILE).is_file())
    if not finished:
        shutil.rmtree(work, ignore_errors=True)
    elif is_user_error(err):
        err.add_note(
            f"the conversion cache {work} is kept ({len(finished)} finished "
            "trajectory cache(s)): run again with --resume to reuse them"
        )


def convert(
    bag_dir: Path,
    out_root: Path,
    profile: str | Path | Profile = "simulator",
    jobs: int = 1,
    resume: bool = False,
    site: str | None = None,
    options: Options | None = None,
    overwrite: bool = False,
    keep_work: bool = False,
    repo_id: str = "local/forestdata",
    with_truth: bool | None = None,
    report: bool = False,
    timings: dict | None = None,
    use_videos: bool = False,
    max_episode_frames: int | None = MAX_EPISODE_FRAMES,
    license: str = "apache-2.0",
    strict: bool = False,
    summary: list | None = None,
    trajectories: list[str] | None = None,
) -> Path:
    """Convert every trajectory in ``bag_dir`` and write the dataset at ``out_root``.

    ``max_episode_frames``: a longer trajectory is written as consecutive LeRobot episodes
    (``forestdata.dataset.MAX_EPISODE_FRAMES``; ``None``: never split).
    ``timings``, when given, receives the wall seconds of the per-bag stage (``process_s``)
    and of the dataset writing (``write_s``). Before writing, each trajectory's labels are
    checked (``summary.check_labels``): under 90 % of its velocity labels kept is a
    ``LabelLossWarning``, with ``strict`` a ``LabelLossError`` (nothing written); ``summary``,
    when given, receives one ``summary.TrajectoryLabels`` per trajectory. ``trajectories``:
    convert only the trajectories of these stems (``bag.Trajectory.name``; a shard of
    ``conversion.fleet``); one that is not in ``bag_dir`` is a ``BagError``."""
    import time

    options = options or Options()
    profile = profile if isinstance(profile, Profile) else load_profile(profile)
    out_root = Path(out_root).absolute()
    if out_root.exists() and not overwrite:
        raise FileExistsError(f"{out_root} already exists; pass --overwrite to replace it")
    sites_file = read_sites_file(Path(bag_dir))
    trajs = _select(find_trajectories(Path(bag_dir), sites_file), trajectories, Path(bag_dir))
    names = resolve_sites(trajs, profile, sites_file, site)
    work = _prepare_work_dir(out_root, resume)
    try:
        todo, done = _plan(trajs, names, profile, options, work, resume, jobs)
        t_start = time.perf_counter()
        done.update(_process(todo, jobs, len(trajs), options))
        t_processed = time.perf_counter()
        caches = [(names[t.name][1], done[names[t.name][1]]) for t in trajs]  # trajectory order
        schema = _schema([folder for _, folder in caches], profile, with_truth)
        # the episode records its bags relative to BAG_DIR; a warning names the file itself
        labels = [trajectory_labels(read_meta(folder), Path(bag_dir)) for _, folder in caches]
        check_labels(labels, profile, strict)
        report_dir = work / "reports"
        if report:
            _report_figures(caches, report_dir)
        writer_options = {
            "repo_id": repo_id,
            "overwrite": overwrite,
            "use_videos": use_videos,
            "max_episode_frames": max_episode_frames,
            "robot_type": profile.robot,  # the card's and lerobot's robot_type
            "license": license,  # a hub licence id, in the card
        }
        desc = f"Converted from {len(trajs)} bag(s) with profile '{profile.name}'."
        _write_dataset(out_root, schema, [f for _, f in caches], desc, options, writer_options)
        if timings is not None:
            timings.update(
                process_s=t_processed - t_start, write_s=time.perf_counter() - t_processed
            )
        if summary is not None:
            summary.extend(labels)
        if report:
            shutil.move(str(report_dir), str(out_root / "reports"))
        if not keep_work:
            shutil.rmtree(work, ignore_errors=True)
        return out_root
    except Exception as err:
        _keep_or_remove_work(work, err)
        raise
