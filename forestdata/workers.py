"""Worker processes for the parallel parts (conversion of bags, leave-one-out folds).

Workers are *spawned* (never forked: a fork of a process that already runs OpenMP, Open3D or
torch threads can deadlock in the child) and limited to ``threads`` threads each, set in the
environment before the worker imports numpy, Open3D, kiss-icp or torch, so that ``jobs``
workers do not oversubscribe the cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def limit_threads(threads: int) -> None:
    """Runs first in each spawned worker: ``threads`` threads for every library it imports
    (``FORESTDATA_THREADS``: kiss-icp's registration threads)."""
    for var in THREAD_VARIABLES:
        os.environ[var] = str(threads)
    os.environ["FORESTDATA_THREADS"] = str(threads)


def worker_pool(jobs: int, threads: int | None = None) -> ProcessPoolExecutor:
    """``jobs`` spawned processes of ``threads`` threads each (default: the cores shared out)."""
    threads = threads or max(1, (os.cpu_count() or 1) // jobs)
    return ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=mp.get_context("spawn"),
        initializer=limit_threads,
        initargs=(threads,),
    )
