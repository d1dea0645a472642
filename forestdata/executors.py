"""datatrove's executors for forestdata's batch work (conversion shards, leave-one-out tasks).

One place builds them: ``local_executor`` (``TaskProcessExecutor``: datatrove's
``LocalPipelineExecutor`` with one spawned process per task, on this machine) and
``slurm_executor`` (``SlurmPipelineExecutor``: a SLURM job array), from a list of
``PipelineStep`` and a ``SlurmSettings``. Each task ``rank`` of a step does one unit of
work; the callers skip finished units themselves (by their files), so datatrove's own
completion marks are off (``skip_completed=False``): a rank is a position in a plan that
changes between runs, not a stable identity.

``write_slurm_scripts`` is datatrove's ``launch_job`` without ``sbatch`` (``--dry-run``):
the pickled executor, the ranks and the job script; ``submit_script`` chains the jobs.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: How a ``--slurm KEY=VALUE`` value is read, by its field's annotation.
PARSE = {"str": str, "int": int}
#: The ``--executor`` values.
EXECUTORS = ("local", "slurm")


@dataclass
class SlurmSettings:
    """The SLURM job of each task (``sbatch`` options) and whether to submit it."""

    partition: str = "cpu"
    time: str = "04:00:00"  # a task's limit, HH:MM:SS
    cpus_per_task: int = 2
    mem_per_cpu_gb: int = 4
    dry_run: bool = False  # write the job scripts, submit nothing


def slurm_settings(pairs: list[str]) -> SlurmSettings:
    """``SlurmSettings`` from ``KEY=VALUE`` strings (``--slurm``): an unknown key or a value
    of the wrong type is an ``InputError`` naming it."""
    from dataclasses import fields

    from forestdata.errors import InputError

    types = {f.name: f.type for f in fields(SlurmSettings)}
    values: dict[str, Any] = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key not in types or not value:
            raise InputError(f"--slurm {pair!r}: expected KEY=VALUE, KEY one of {', '.join(types)}")
        try:  # the fields' annotations are strings (postponed evaluation)
            kind = types[key]
            values[key] = value in ("1", "true", "yes") if kind == "bool" else PARSE[kind](value)
        except ValueError as e:
            raise InputError(f"--slurm {pair!r}: {key} must be {types[key]}") from e
    return SlurmSettings(**values)


def check_executor(name: str) -> None:
    from forestdata.errors import InputError

    if name not in EXECUTORS:
        raise InputError(f"--executor: unknown executor '{name}' (one of {', '.join(EXECUTORS)})")


def local_executor(steps: list, tasks: int, workers: int, logs: Path, quiet: bool = False):
    """``tasks`` tasks, at most ``workers`` at a time, each in its own spawned process
    (``TaskProcessExecutor``); ``workers`` 1 runs them one after the other in this process.
    ``quiet``: datatrove's log lines go to the task logs only (errors still on stderr)."""
    from forestdata.task_processes import TaskProcessExecutor

    executor = TaskProcessExecutor(
        steps,
        tasks=tasks,
        workers=max(1, min(workers, tasks)),
        logging_dir=str(logs),
        skip_completed=False,
    )
    executor.quiet = quiet
    return executor


def slurm_executor(
    steps: list,
    tasks: int,
    logs: Path,
    slurm: SlurmSettings,
    name: str,
    depends: Any = None,
    **overrides: Any,
):
    """A job array of ``tasks`` tasks named ``name``, after ``depends`` (another
    ``SlurmPipelineExecutor``; ``afterany``: the later job reports the earlier one's failures)
    when given; ``overrides``: ``SlurmPipelineExecutor`` arguments (``cpus_per_task`` ...)."""
    from datatrove.executor import SlurmPipelineExecutor

    activate = Path(sys.prefix) / "bin" / "activate"
    args = {
        "tasks": tasks,
        "time": slurm.time,
        "partition": slurm.partition,
        "cpus_per_task": slurm.cpus_per_task,
        "mem_per_cpu_gb": slurm.mem_per_cpu_gb,
        "job_name": name,
        "logging_dir": str(logs),
        "venv_path": str(activate) if activate.is_file() else None,
        "skip_completed": False,
        "depends": depends,
        "run_on_dependency_fail": True,
        **overrides,
    }
    return SlurmPipelineExecutor(steps, **args)


def write_slurm_scripts(executor: Any) -> Path:
    """What ``SlurmPipelineExecutor.launch_job`` writes, without ``sbatch``: the pickled
    executor, the ranks to run and the job script; returns the script's path."""
    import dill

    logs = Path(executor.logging_dir.path)
    logs.mkdir(parents=True, exist_ok=True)
    with open(logs / "executor.pik", "wb") as f:
        dill.dump(executor, f, fmode=dill.CONTENTS_FMODE)
    (logs / "ranks_to_run.json").write_text(json.dumps(list(range(executor.world_size))))
    script = executor.get_launch_file_contents(
        executor.get_sbatch_args(max(1, executor.world_size)),
        f"srun -l -n 1 launch_pickled_pipeline {logs / 'executor.pik'}",
    )
    (logs / "launch_script.slurm").write_text(script)
    return logs / "launch_script.slurm"


def submit_script(path: Path, scripts: list[Path]) -> Path:
    """``path`` (``submit.sh``): ``sbatch`` of each job script, each after the one before it
    has ended (``afterany``)."""
    lines = ["#!/bin/bash", "set -e"]
    for i, script in enumerate(scripts):
        after = " --dependency=afterany:$jid" if i else ""
        lines.append(f"jid=$(sbatch --parsable{after} --export=ALL,RUN_OFFSET=0 {script})")
    lines.append('echo "submitted; the last job: $jid"')
    path.write_text("\n".join(lines) + "\n")
    path.chmod(0o755)
    return path


def run_slurm(executors: list, submit: Path, dry_run: bool) -> Path:
    """Submit the chained ``executors`` (each after the one before: its ``depends``), or with
    ``dry_run`` write their scripts and ``submit``; returns ``submit`` (dry run) or the
    logging folder of the last job."""
    if not dry_run:
        executors[-1].run()  # datatrove submits the jobs it depends on first
        return Path(executors[-1].logging_dir.path)
    for e in executors:
        e.depends = None  # the dependency is submit.sh's
    return submit_script(submit, [write_slurm_scripts(e) for e in executors])
