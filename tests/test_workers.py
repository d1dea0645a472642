"""Worker pools: a worker does not outlive a parent killed without a chance to clean up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

PARENT = """
import os, sys, time
from forestdata.workers import worker_pool
with worker_pool(1, threads=1) as pool:
    print(pool.submit(os.getpid).result(), flush=True)
    pool.submit(time.sleep, 120)
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has exited
        return f.read().split(")")[-1].split()[0] != "Z"


def test_worker_exits_when_its_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    assert _alive(worker)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    orphaned = _alive(worker)
    if orphaned:
        os.kill(worker, signal.SIGKILL)
    assert not orphaned, "the worker outlived its killed parent"


def test_a_worker_that_dies_is_a_clear_error_naming_the_task():
    """A worker killed by the system (here: it exits without a result, as under the kernel's
    OOM killer) is one ``WorkerDiedError`` line naming the task, not a bare BrokenProcessPool."""
    import pytest

    from forestdata.errors import WorkerDiedError, is_user_error
    from forestdata.workers import worker_pool, worker_result

    with worker_pool(1, threads=1) as pool:
        future = pool.submit(os._exit, 9)
        with pytest.raises(
            WorkerDiedError, match="fold 3 mrssm-newelbo: a worker process ended"
        ) as e:
            worker_result(future, "fold 3 mrssm-newelbo")
    assert is_user_error(e.value) and "fewer --jobs" in str(e.value)
