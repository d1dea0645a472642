"""Worker processes for the parallel parts (conversion of bags, leave-one-out folds).

Workers are *spawned* (never forked: a fork of a process that already runs OpenMP, Open3D or
torch threads can deadlock in the child) and limited to ``threads`` threads each, set in the
environment before the worker imports numpy, Open3D, kiss-icp or torch, so that ``jobs``
workers do not oversubscribe the cores. A worker whose parent dies (``kill``, not only Ctrl-C,
which reaches the whole process group) exits within a second: an orphan would otherwise go on
writing into the caches that a resumed run is writing too.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from forestdata.errors import WorkerDiedError

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_threads(threads: int) -> None:
    """Runs first in each spawned worker: ``threads`` threads for every library it imports
    (``FORESTDATA_THREADS``: kiss-icp's registration threads)."""
    for var in THREAD_VARIABLES:
        os.environ[var] = str(threads)
    os.environ["FORESTDATA_THREADS"] = str(threads)


def _exit_when_orphaned(parent: int, every_s: float = 0.5) -> None:
    while os.getppid() == parent:
        time.sleep(every_s)
    os._exit(3)


def watch_parent() -> None:
    """A thread that ends this (spawned) process once its parent is gone (it is then
    re-parented, so ``getppid`` changes)."""
    watcher = threading.Thread(target=_exit_when_orphaned, args=(os.getppid(),), daemon=True)
    watcher.start()


def init_worker(threads: int) -> None:
    """The pool's initializer: thread limits and ``watch_parent``."""
    limit_threads(threads)
    watch_parent()


def worker_pool(jobs: int, threads: int | None = None) -> ProcessPoolExecutor:
    """``jobs`` spawned processes of ``threads`` threads each (default: the cores shared out)."""
    threads = threads or max(1, (os.cpu_count() or 1) // jobs)
    return ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=mp.get_context("spawn"),
        initializer=init_worker,
        initargs=(threads,),
    )


def worker_result(future: Future, what: str) -> Any:
    """``future.result()``; a worker that ended without one (``BrokenProcessPool``: the kernel's
    OOM killer, a signal, a crash in native code) is a ``WorkerDiedError`` naming ``what``, the
    task it ran, and saying that finished work is kept for a rerun."""
    try:
        return future.result()
    except BrokenProcessPool as e:
        raise WorkerDiedError(
            f"{what}: a worker process ended abruptly (killed by the system, most often for lack "
            "of memory: see `dmesg`); what had finished is kept, so the same command resumes; "
            "with less memory, use fewer --jobs"
        ) from e
