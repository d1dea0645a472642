"""The local executor: datatrove tasks, one spawned process each; a killed task is only that
task lost (datatrove's own pool waits for it forever)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from forestdata.executors import local_executor


class WriteRank(PipelineStep):
    """Task ``rank`` writes ``rank.json`` with its process id; the task ``killed`` is killed
    by a signal first (as the OOM killer does)."""

    name = "write rank"

    def __init__(self, out: Path, killed: int | None = None) -> None:
        super().__init__()
        self.out, self.killed = out, killed

    def run(self, data=None, rank: int = 0, world_size: int = 1) -> None:
        if rank == self.killed:
            os.kill(os.getpid(), signal.SIGKILL)
        (self.out / f"{rank}.json").write_text(json.dumps({"pid": os.getpid()}))


def test_each_task_runs_in_its_own_process(tmp_path):
    executor = local_executor([WriteRank(tmp_path)], tasks=3, workers=2, logs=tmp_path / "logs")
    executor.run()
    pids = {json.loads((tmp_path / f"{r}.json").read_text())["pid"] for r in range(3)}
    assert len(pids) == 3 and os.getpid() not in pids
    assert executor.lost == {}
    assert (tmp_path / "logs" / "stats.json").is_file()
    assert sorted(p.name for p in (tmp_path / "logs" / "stats").iterdir()) == [
        "00000.json",
        "00001.json",
        "00002.json",
    ]


def test_a_killed_task_is_lost_alone_and_the_run_ends(tmp_path):
    executor = local_executor(
        [WriteRank(tmp_path, killed=1)], tasks=4, workers=2, logs=tmp_path / "logs"
    )
    executor.run()
    assert executor.lost == {1: -signal.SIGKILL}
    assert sorted(p.name for p in tmp_path.glob("*.json")) == ["0.json", "2.json", "3.json"]


def test_one_worker_runs_the_tasks_here(tmp_path):
    executor = local_executor([WriteRank(tmp_path)], tasks=2, workers=1, logs=tmp_path / "logs")
    executor.run()
    pids = {json.loads((tmp_path / f"{r}.json").read_text())["pid"] for r in range(2)}
    assert pids == {os.getpid()}
