"""The per-trajectory cache folder: what ``process_trajectory`` writes and ``convert`` reads.

``WORK/<trajectory>/`` holds

- ``<feature>.npy`` for every dataset feature (``forestdata.schema``), N frames each;
- ``episode.json``: trajectory, site, sources, profile, settings, quality figures;
- ``scan_stamps.npy`` (K,) s and ``scan_poses.npy`` (K, 4, 4) ``T_map_base``: the lidar
  odometry at the scan stamps;
- ``fingerprint.json``, written by ``convert`` once the folder is complete (what ``--resume``
  compares).

``CacheWriter`` writes it into ``WORK/.<trajectory>.partial`` and renames it when complete, so
a cache folder that exists is finished. Large per-frame arrays are never held in memory: the
heightmaps are appended record by record (``Appender``), the camera frames go to a memory map,
and ``NpyFile`` reads a feature slice by slice.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from forestdata.errors import InputError
from forestdata.schema import Schema

EPISODE_FILE = "episode.json"
FINGERPRINT_FILE = "fingerprint.json"
SCAN_STAMPS_FILE = "scan_stamps.npy"
SCAN_POSES_FILE = "scan_poses.npy"
#: the metadata of ``episode.json`` that goes into the dataset's episode metadata
EPISODE_META_KEYS = (
    "trajectory",
    "site",
    "sources",
    "start_time",
    "profile",
    "settings",
    "quality",
)


def feature_path(folder: Path, key: str) -> Path:
    """The ``.npy`` file of dataset feature ``key`` in a cache folder."""
    return Path(folder) / f"{key}.npy"


def read_meta(folder: Path) -> dict:
    """The ``episode.json`` of a cache folder."""
    return json.loads((Path(folder) / EPISODE_FILE).read_text())


class Appender:
    """Append fixed-shape arrays to a raw file; read back as a memory map."""

    def __init__(self, path: Path, shape: tuple, dtype) -> None:
        self.path, self.shape, self.dtype, self.n = path, shape, np.dtype(dtype), 0
        self.fh = open(path, "wb")

    def append(self, a: np.ndarray) -> None:
        self.fh.write(np.ascontiguousarray(a, dtype=self.dtype).tobytes())
        self.n += 1

    def to_npy(self, out: Path, n: int) -> None:
        """Write the first ``n`` records as a ``.npy`` file (streamed in chunks; the raw file
        is removed): memory stays bounded whatever the number of records."""
        self.fh.close()
        n = min(n, self.n)
        record = int(np.prod(self.shape)) * self.dtype.itemsize
        with open(out, "wb") as fo, open(self.path, "rb") as fi:
            header = {
                "descr": np.lib.format.dtype_to_descr(self.dtype),
                "fortran_order": False,
                "shape": (n, *self.shape),
            }
            np.lib.format.write_array_header_1_0(fo, header)
            left = n * record
            while left > 0:
                chunk = fi.read(min(left, 1 << 24))
                fo.write(chunk)
                left -= len(chunk)
        self.path.unlink()


class CacheWriter:
    """One trajectory's cache folder while it is written (``work_dir/.<trajectory>.partial``);
    ``commit`` completes it and renames it to ``work_dir/<trajectory>``."""

    def __init__(self, work_dir: Path, trajectory: str) -> None:
        self.final = Path(work_dir) / trajectory
        self.tmp = Path(work_dir) / f".{trajectory}.partial"
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True)
        self.appenders: dict[str, Appender] = {}

    def path(self, key: str) -> Path:
        """Where feature ``key`` is written (for a memory map filled in place)."""
        return feature_path(self.tmp, key)

    def appender(self, key: str, shape: tuple, dtype) -> Appender:
        """An ``Appender`` for feature ``key`` (one record per frame), made ``.npy`` on commit."""
        self.appenders[key] = Appender(self.tmp / f"{key}.raw", shape, dtype)
        return self.appenders[key]

    def commit(
        self,
        frames: dict[str, np.ndarray],
        num_frames: int,
        meta: dict,
        scan_stamps: np.ndarray,
        scan_poses: np.ndarray,
    ) -> Path:
        """Write ``frames``, the first ``num_frames`` records of every appender, ``meta``
        (``episode.json``) and the scan poses; rename the folder into place and return it."""
        for key, a in frames.items():
            np.save(self.path(key), a)
        for key, appender in self.appenders.items():
            appender.to_npy(self.path(key), num_frames)
        (self.tmp / EPISODE_FILE).write_text(json.dumps(meta, indent=1))
        np.save(self.tmp / SCAN_POSES_FILE, scan_poses)
        np.save(self.tmp / SCAN_STAMPS_FILE, scan_stamps)
        shutil.rmtree(self.final, ignore_errors=True)
        self.tmp.rename(self.final)
        return self.final


class NpyFile:
    """A ``.npy`` file read slice by slice: each ``[a:b]`` maps the file, copies the slice and
    unmaps it again, so that the pages of a long episode read once by the writer do not stay
    in this process's memory (as they would through one long-lived ``np.load(mmap_mode)``)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            m = np.load(self.path, mmap_mode="r")
        except (EOFError, ValueError) as e:  # empty, truncated, or not an .npy file
            raise InputError(
                f"conversion cache file {self.path} is truncated or corrupt ({e}); delete "
                f"{self.path.parent} and convert again with --resume (that trajectory only is "
                "redone)"
            ) from e
        self.shape, self.dtype = m.shape, m.dtype
        del m

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key) -> np.ndarray:
        m = np.load(self.path, mmap_mode="r")
        out = np.array(m[key])
        del m
        return out


def load_cache(folder: Path, schema: Schema):
    """The ``Episode`` of a finished cache folder (arrays read part by part: ``NpyFile``)."""
    from forestdata.dataset import Episode

    meta = read_meta(folder)
    # a cache written before a feature with a default (``pose.valid``, ``pose.segment``): the
    # writer fills in the default
    frames = {
        k: NpyFile(feature_path(folder, k))
        for k in schema.keys
        if feature_path(folder, k).is_file()
        or (schema.features[k].default is None and schema.features[k].stand_in is None)
    }
    if not schema.with_truth:
        frames = {k: v for k, v in frames.items() if not k.startswith("truth.")}
    return Episode(frames=frames, meta={k: meta[k] for k in EPISODE_META_KEYS})
