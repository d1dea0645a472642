"""The fixed simulated dataset that pins what the converter produces.

``build_sim_dataset`` writes two short simulated trajectories with the public CLI (a ROS 1 bag
of raw HDL-32E packets, seed 11, and a ROS 2 MCAP bag of PointCloud2, seed 12) and converts
them into one dataset; ``summary`` reduces that dataset to the arrays the reference keeps
(``tests/data/conversion_reference.npz``): every label, pose, flag, IMU and command value, the
heightmaps and masks of every 3rd frame, and per-frame image means.

Regenerate the reference only for an intended change of the converter's output:
``.venv/bin/python tests/reference.py`` (and say why in the commit).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

REFERENCE = Path(__file__).parent / "data" / "conversion_reference.npz"
HEIGHTMAP_EVERY = 3  # frames kept of the heightmaps in the reference


def simulate(out: Path, *args: str) -> None:
    """One 6 s trajectory of the simulator, every 4th lidar firing column (fast)."""
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(out)]
    cmd += ["--trajectories", "1", "--minutes", "0.1", "--lidar-column-step", "4", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")


def build_sim_dataset(tmp: Path) -> Path:
    """Simulate the two reference bags into ``tmp/bags`` and convert them to ``tmp/ds``."""
    from forestdata.conversion.convert import convert
    from forestdata.conversion.pipeline import Options

    bags, other = tmp / "bags", tmp / "bags2"
    bags.mkdir(parents=True)
    other.mkdir(parents=True)
    simulate(bags, "--seed", "11")  # ROS 1, packets
    simulate(
        other, "--seed", "12", "--format", "ros2", "--lidar", "pointcloud2", "--first-index", "1"
    )
    sites = yaml.safe_load((bags / "sites.yaml").read_text())
    sites.update(yaml.safe_load((other / "sites.yaml").read_text()))
    for p in other.iterdir():
        if p.name != "sites.yaml":
            shutil.move(str(p), str(bags / p.name))
    (bags / "sites.yaml").write_text(yaml.safe_dump(sites))
    return convert(bags, tmp / "ds", "simulator", jobs=2, options=Options(progress=False))


def summary(root: Path) -> dict[str, np.ndarray]:
    """The reference arrays of the dataset at ``root`` (keys ``<episode>/<feature>``)."""
    from forestdata.loader import load_episodes

    fd = load_episodes(root)
    out: dict[str, np.ndarray] = {}
    for ep in range(len(fd.episodes)):
        for key, a in fd.arrays(ep).items():
            if key == "observation.state":  # derived: the three pinned proprioceptive keys
                continue
            if key == "observation.images.front":
                out[f"{ep}/{key}.mean"] = a.reshape(len(a), -1).mean(axis=1)
            elif key.startswith("observation.lidar."):
                out[f"{ep}/{key}"] = a[::HEIGHTMAP_EVERY]
            else:
                out[f"{ep}/{key}"] = np.asarray(a)
    return out


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        arrays = summary(build_sim_dataset(Path(d)))
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size / 1e6:.2f} MB, {len(arrays)} arrays)")
