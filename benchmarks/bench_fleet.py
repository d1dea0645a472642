"""Sharded conversion benchmark: throughput of ``--executor local`` against ``--jobs``, and the
merge's cost (time, peak memory) by number of shards.

    .venv/bin/python benchmarks/bench_fleet.py throughput BAG_DIR [--work /tmp/fleet-bench]
    .venv/bin/python benchmarks/bench_fleet.py merge --shards 2 20 100 [--frames 300]

``throughput`` converts BAG_DIR (the simulator profile) four ways, each in a fresh process:
``--jobs 1``, ``--jobs 2``, ``--executor local`` with 1 and 2 workers; prints wall seconds and
the speed as a multiple of real time (bag seconds / wall seconds).

``merge`` writes one shard of ``--frames`` frames (a synthetic episode of the default schema:
64 x 64 heightmap, 64 px PNG camera), copies it as N shards (each its own trajectory name), and
times ``forestdata.merge.merge_datasets`` on them in a fresh process (peak RSS of that process).
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ["HF_HUB_OFFLINE"] = "1"
if "HF_DATASETS_CACHE" not in os.environ:  # a cache of its own, removed at exit
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="bench-fleet-hf-")
    atexit.register(shutil.rmtree, os.environ["HF_DATASETS_CACHE"], True)

WAYS = {
    "--jobs 1": ["--jobs", "1"],
    "--jobs 2": ["--jobs", "2"],
    "--executor local, 1 worker": ["--executor", "local", "--jobs", "1"],
    "--executor local, 2 workers": ["--executor", "local", "--jobs", "2"],
}


def throughput(bag_dir: Path, work: Path) -> list[dict]:
    rows = []
    for name, args in WAYS.items():
        out = work / f"ds-{len(rows)}"
        shutil.rmtree(out, ignore_errors=True)
        cmd = [sys.executable, "-m", "forestdata", "convert", str(bag_dir), str(out)]
        t0 = time.perf_counter()
        r = subprocess.run([*cmd, *args, "--quiet", "--no-report"], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(f"{name}: {r.stderr[-2000:]}")
        meta = json.loads((out / "meta" / "forestdata_episodes.json").read_text())
        bag_s = sum(e["duration_s"] for e in meta["episodes"])
        rows.append({"way": name, "wall_s": round(wall, 1), "x_real_time": round(bag_s / wall, 2)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _one_shard(folder: Path, frames: int) -> Path:
    from synthetic import make_episode

    from forestdata.dataset import write_dataset
    from forestdata.schema import Schema

    ep = make_episode(Schema(), frames, seed=0, trajectory="t-0000")
    return write_dataset(folder / "t-0000", [ep], Schema())


def _copy_shard(src: Path, dst: Path, trajectory: str) -> None:
    shutil.copytree(src, dst)
    side = dst / "meta" / "forestdata_episodes.json"
    meta = json.loads(side.read_text())
    for e in meta["episodes"]:
        e["trajectory"] = trajectory
    side.write_text(json.dumps(meta))


def merge_child(shards: list[str], out: str) -> None:
    """In the fresh process: merge, print time and peak RSS."""
    import lerobot.datasets.aggregate  # noqa: F401  (imports outside the timing)

    from forestdata.merge import merge_datasets

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    t0 = time.perf_counter()
    merge_datasets(shards, out, repo_id="local/bench")
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    row = {"merge_s": round(wall, 1), "peak_rss_mb": round(rss), "imports_mb": round(rss0)}
    print(json.dumps(row))


def merge(counts: list[int], frames: int, work: Path) -> list[dict]:
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    first = _one_shard(work / "shards", frames)
    rows = []
    for n in counts:
        shards = [first]
        for i in range(1, n):
            dst = work / "shards" / f"t-{i:04d}"
            if not dst.exists():
                _copy_shard(first, dst, f"t-{i:04d}")
            shards.append(dst)
        out = work / f"merged-{n}"
        code = "import sys, bench_fleet as b; b.merge_child(sys.argv[1:-1], sys.argv[-1])"
        env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent), "TQDM_DISABLE": "1"}
        r = subprocess.run(
            [sys.executable, "-c", code, *map(str, shards), str(out)],
            capture_output=True,
            text=True,
            env=env,
        )
        if r.returncode != 0:
            raise SystemExit(r.stderr[-2000:])
        size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6
        row = {"shards": n, "frames": n * frames, "dataset_mb": round(size, 1)}
        row |= json.loads(r.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(json.dumps(row), flush=True)
        shutil.rmtree(out)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("bag_dir", type=Path)
    t.add_argument("--work", type=Path, default=Path("/tmp/fleet-bench"))
    m = sub.add_parser("merge")
    m.add_argument("--shards", type=int, nargs="+", default=[2, 20, 100])
    m.add_argument("--frames", type=int, default=300)
    m.add_argument("--work", type=Path, default=Path("/tmp/fleet-bench/merge"))
    a = ap.parse_args()
    if a.cmd == "throughput":
        throughput(a.bag_dir, a.work)
    else:
        merge(a.shards, a.frames, a.work)


if __name__ == "__main__":
    main()
