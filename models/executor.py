"""``eval --loo --executor local|slurm``: the leave-one-out study's tasks on datatrove.

Two datatrove jobs, each task ``rank`` one unit of the fold scheduler (``models.folds``):

1. ``TrainTask``: the (fold, learned model) trainings still to do
   (``folds.fold_training_tasks``, costliest first), each ``folds.train_fold_model``;
2. ``FoldTask``: each fold's evaluation, ``folds.run_fold`` (its models already trained:
   it reuses their folders), after every training has ended.

``local``: ``workers`` spawned processes of one torch thread each, job 1 then job 2.
``slurm``: two job arrays, the second after the first (``--dry-run``: their scripts and
``submit.sh`` only). The results are the fold files ``OUT/folds/<fold>-<trajectory>.json``
that ``--collect`` merges, as with ``--jobs``; a rerun plans only what is left (finished model
folders and fold results of the same protocol are kept).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from datatrove.pipeline.base import PipelineStep
from forestdata.models.folds import planned_trainings, run_fold, train_fold_model

from forestdata.executors import (
    SlurmSettings,
    check_executor,
    local_executor,
    run_slurm,
    slurm_executor,
)


class TrainTask(PipelineStep):
    """datatrove step: task ``rank`` runs ``train_fold_model(**tasks[rank])``."""

    name = "forestdata fold training"
    type = "study"

    def __init__(self, tasks: list[dict[str, Any]], threads: int) -> None:
        super().__init__()
        self.tasks, self.threads = tasks, threads

    def run(self, data=None, rank: int = 0, world_size: int = 1) -> None:
        import torch

        torch.set_num_threads(self.threads)
        train_fold_model(**self.tasks[rank])


class FoldTask(PipelineStep):
    """datatrove step: task ``rank`` runs ``run_fold(fold=folds[rank], **base)``."""

    name = "forestdata fold evaluation"
    type = "study"

    def __init__(self, folds: list[int], base: dict[str, Any], threads: int) -> None:
        super().__init__()
        self.folds, self.base, self.threads = folds, base, threads

    def run(self, data=None, rank: int = 0, world_size: int = 1) -> None:
        import torch

        torch.set_num_threads(self.threads)
        run_fold(fold=self.folds[rank], **self.base)


def run_folds_on(
    executor: str,
    models: list[str],
    data_root: str | Path,
    out_dir: str | Path,
    folds: list[int],
    workers: int = 1,
    slurm: SlurmSettings | None = None,
    **kwargs: Any,
) -> Path | None:
    """``folds.run_folds`` on datatrove's ``executor``; ``kwargs``: ``run_fold``'s (``site``,
    ``preset``, ``steps``, ``overrides``, ``conditions``, ``horizons``, ``stride``). Returns
    ``seeds`` training seeds per learned model as ``run_fold`` has them. Returns
    ``None`` once the local run has ended (the fold files are written), else the SLURM run's
    ``submit.sh`` (dry run) or the logging folder of its evaluation job."""

    check_executor(executor)
    data_root, out_dir = str(Path(data_root).absolute()), Path(out_dir).absolute()
    slurm = slurm or SlurmSettings()
    threads = slurm.cpus_per_task if executor == "slurm" else 1
    overrides = {**(kwargs.get("overrides") or {}), "train.threads": threads}
    base = {**kwargs, "models": list(models), "data_root": data_root, "out_dir": out_dir}
    base |= {"overrides": overrides, "progress": False}
    tasks = planned_trainings(
        models, data_root, out_dir, folds, **{**kwargs, "overrides": overrides}
    )
    steps = [([TrainTask(tasks, threads)], len(tasks), "trainings")] if tasks else []
    steps.append(([FoldTask(list(folds), base, threads)], len(folds), "folds"))
    logs = out_dir / "executor"
    if executor == "local":
        for step, n, name in steps:
            quiet = not kwargs.get("progress", True)
            local_executor(step, n, workers, logs / name, quiet).run()
        return None
    jobs = []
    for step, n, name in steps:
        depends = jobs[-1] if jobs else None
        jobs.append(slurm_executor(step, n, logs / name, slurm, f"forestdata-{name}", depends))
    return run_slurm(jobs, logs / "submit.sh", slurm.dry_run)


def loo_on(
    executor: str,
    models: list[str],
    data_root: str | Path,
    out_dir: str | Path,
    fold: int | None,
    site: str | None,
    workers: int,
    quiet: bool,
    training: dict[str, Any],
    protocol: dict[str, Any],
) -> Path | None:
    """``eval --loo --executor``: every fold of ``site`` (or fold ``fold`` only) by
    ``run_folds_on`` with ``training`` (``preset``, ``steps``, ``overrides``, ``seeds``) and
    ``protocol`` (``conditions``, ``horizons``, ``stride``...); its return value."""
    from forestdata.models.folds import fold_trajectories

    from forestdata.loader import load_episodes

    _, trajectories = fold_trajectories(load_episodes(data_root), site)
    folds = [fold] if fold is not None else list(range(len(trajectories)))
    kwargs = {**training, **protocol, "site": site, "progress": not quiet}
    return run_folds_on(executor, models, data_root, out_dir, folds, workers, **kwargs)
