"""Test-wide settings: no hub access, a private datasets cache, small thread counts."""

import os
import tempfile

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_DATASETS_CACHE", tempfile.mkdtemp(prefix="forestdata-hf-cache-"))
os.environ.setdefault("HF_LEROBOT_HOME", tempfile.mkdtemp(prefix="forestdata-lerobot-home-"))
os.environ.setdefault("MPLBACKEND", "Agg")
