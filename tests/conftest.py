"""Test-wide settings: no hub access, a private datasets cache, small thread counts.

The private cache folders are removed when the test session ends."""

import atexit
import os
import shutil
import tempfile

os.environ["HF_HUB_OFFLINE"] = "1"
for _var, _prefix in (
    ("HF_DATASETS_CACHE", "forestdata-hf-cache-"),
    ("HF_LEROBOT_HOME", "forestdata-lerobot-home-"),
):
    if _var not in os.environ:
        os.environ[_var] = tempfile.mkdtemp(prefix=_prefix)
        atexit.register(shutil.rmtree, os.environ[_var], True)
os.environ.setdefault("MPLBACKEND", "Agg")
