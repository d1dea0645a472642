"""datatrove's local executor with one spawned process per task (``TaskProcessExecutor``).

datatrove's ``LocalPipelineExecutor.run`` forks a ``multiprocess`` manager and hands the tasks
to a process pool. A pool worker that is killed (the OOM killer, a signal) takes its task with
it and the pool waits for that task forever; and a fork of a process already running OpenMP or
torch threads can deadlock. ``TaskProcessExecutor`` keeps datatrove's tasks (``_run_for_rank``:
the task log, the pipeline, ``stats/RANK.json``) and replaces only the dispatch: the parent
starts one spawned process per task, at most ``workers`` at a time, and waits on their exits.
A task whose process dies is logged with its exit code and recorded in ``lost``; only that task
is lost (its caller finds its result missing) and the others run on.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from copy import deepcopy
from multiprocessing.connection import wait

from datatrove.executor import LocalPipelineExecutor
from datatrove.utils.logging import logger
from datatrove.utils.stats import PipelineStats

from forestdata.workers import watch_parent


def _run_task(payload: bytes, rank: int, slot: int) -> None:
    """A spawned task process: the executor (dill), then its task ``rank``."""
    import dill

    watch_parent()
    dill.loads(payload)._run_for_rank(rank, slot)


class TaskProcessExecutor(LocalPipelineExecutor):
    """``LocalPipelineExecutor`` whose tasks each run in a spawned process (module docstring);
    ``workers`` 1 runs them one after the other in this process. ``quiet``: every task logs
    as a non-first local rank does in datatrove (errors only on stderr; its log file holds
    everything)."""

    quiet: bool = False

    def run(self) -> PipelineStats:
        self._launched = True
        self.save_executor_as_json()
        ranks = self.get_incomplete_ranks(range(self.local_tasks))
        self.lost: dict[int, int] = {}  # task rank -> exit code of its process
        if self.workers == 1:
            pipeline = self.pipeline
            for rank in ranks:
                self.pipeline = deepcopy(pipeline)  # as datatrove: each task a fresh pipeline
                self._run_for_rank(rank, int(self.quiet))
            self.pipeline = pipeline
        else:
            self._run_in_processes(ranks)
        return self._collect_stats(ranks)

    def _run_in_processes(self, ranks: list[int]) -> None:
        import dill

        payload = dill.dumps(self)
        ctx = mp.get_context("spawn")
        pending, free, running = list(ranks), list(range(self.workers)), {}
        try:
            while pending or running:
                while pending and free:
                    rank, slot = pending.pop(0), free.pop(0)
                    log_rank = slot + int(self.quiet)  # datatrove: rank 0 logs INFO to stderr
                    task = ctx.Process(target=_run_task, args=(payload, rank, log_rank))
                    task.start()
                    running[task.sentinel] = (task, rank, slot)
                for sentinel in wait(list(running)):
                    task, rank, slot = running.pop(sentinel)
                    task.join()
                    free.append(slot)
                    if task.exitcode:
                        self.lost[rank] = task.exitcode
                        logger.warning(f"task {rank} ended with exit code {task.exitcode}")
        finally:  # Ctrl-C or an error here: no task outlives the run
            for task, _, _ in running.values():
                task.kill()
                task.join()

    def _collect_stats(self, ranks: list[int]) -> PipelineStats:
        stats = PipelineStats()
        for rank in ranks:
            path = f"stats/{rank:05d}.json"
            if rank not in self.lost and self.logging_dir.exists(path):
                with self.logging_dir.open(path) as f:
                    stats += PipelineStats.from_json(json.load(f))
        with self.logging_dir.open("stats.json", "wt") as f:
            stats.save_to_disk(f)
        return stats
