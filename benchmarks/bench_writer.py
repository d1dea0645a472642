"""Writer memory benchmark: peak memory of writing one long trajectory, whole or in parts.

The trajectory is generated once into ``.npy`` files (as the converter's cache holds it), then
written in a fresh process by ``DatasetWriter`` reading it part by part
(``conversion.pipeline.NpyFile``); prints the peak resident memory of that process, the
memory after imports, and the write time.

    .venv/bin/python benchmarks/bench_writer.py --frames 3000 12000 [--max-episode-frames 1800]
    .venv/bin/python benchmarks/bench_writer.py --frames 3000 --max-episode-frames 0   # whole
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import platform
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
    os.environ["HF_DATASETS_CACHE"] = tempfile.mkdtemp(prefix="bench-writer-hf-")
    atexit.register(shutil.rmtree, os.environ["HF_DATASETS_CACHE"], True)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def generate(folder: Path, frames: int) -> None:
    import numpy as np
    from synthetic import make_episode

    from forestdata.schema import Schema

    ep = make_episode(Schema(), frames, seed=0, trajectory="long")
    folder.mkdir(parents=True)
    for k, v in ep.frames.items():
        np.save(folder / f"{k}.npy", v)


def write(folder: Path, root: Path, max_frames: int | None) -> dict:
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (the writer imports it on first use)
    from forestdata.conversion.cache import NpyFile

    from forestdata.dataset import DatasetWriter, Episode
    from forestdata.schema import Schema

    schema = Schema()
    rss_imports = _rss_mb()
    t0 = time.perf_counter()
    frames = {k: NpyFile(folder / f"{k}.npy") for k in schema.keys}
    with DatasetWriter(root, schema, max_episode_frames=max_frames) as w:
        parts = w.add_episode(Episode(frames, {"trajectory": "long", "site": "s"}))
    return {
        "write_s": time.perf_counter() - t0,
        "parts": len(parts),
        "rss_after_imports_mb": rss_imports,
        "peak_rss_mb": _rss_mb(),
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, nargs="+", default=[3000, 12000])
    p.add_argument(
        "--max-episode-frames",
        type=int,
        default=None,
        help="0: write the trajectory whole; default: the writer's MAX_EPISODE_FRAMES",
    )
    a = p.parse_args()
    from forestdata.dataset import MAX_EPISODE_FRAMES

    max_frames = MAX_EPISODE_FRAMES if a.max_episode_frames is None else a.max_episode_frames
    print(f"command: python benchmarks/bench_writer.py {' '.join(sys.argv[1:])}")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(f"max_episode_frames: {max_frames or 'none (whole trajectory)'}")
    tmp = Path(tempfile.mkdtemp(prefix="bench-writer-"))
    for n in a.frames:
        folder = tmp / f"cache-{n}"
        subprocess.run([sys.executable, __file__, "_generate", str(folder), str(n)], check=True)
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "_write",
                str(folder),
                str(tmp / f"ds-{n}"),
                str(max_frames),
            ],
            check=True,
            capture_output=True,
            text=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"{n:6d} frames ({n / 600:.0f} min): {r['parts']} LeRobot episode(s), "
            f"write {r['write_s']:.1f} s, peak RSS {r['peak_rss_mb']:.0f} MB "
            f"(after imports {r['rss_after_imports_mb']:.0f} MB)"
        )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_generate":
        generate(Path(sys.argv[2]), int(sys.argv[3]))
    elif len(sys.argv) > 1 and sys.argv[1] == "_write":
        mf = int(sys.argv[4]) or None
        print(json.dumps(write(Path(sys.argv[2]), Path(sys.argv[3]), mf)))
    else:
        main()
