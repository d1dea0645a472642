"""The schema in code agrees with the prose contract (shared/design/dataset.md)."""

from __future__ import annotations

import re
from pathlib import Path

from forestdata.schema import MODALITIES, Schema

DATASET_MD = Path(__file__).resolve().parents[2] / "shared" / "design" / "dataset.md"


def _contract_rows() -> dict[str, tuple[str, str]]:
    rows = {}
    for line in DATASET_MD.read_text().splitlines():
        m = re.match(r"\| `([\w.]+)` \| ([^|]+) \| ([^|]+) \|", line)
        if m:
            rows[m.group(1)] = (m.group(2).strip(), m.group(3).strip())
    return rows


def test_features_match_dataset_md():
    rows = _contract_rows()
    schema = Schema(with_truth=True, terrain_names=("a", "b", "c"))
    assert rows, "no feature table found in dataset.md"
    for key, (dtype, shape) in rows.items():
        assert key in schema.features, f"dataset.md lists {key}, the schema does not"
        f = schema.features[key]
        want_shape = tuple(int(x) for x in re.findall(r"\d+", shape.split("`")[0]))
        assert f.shape == want_shape, (key, f.shape, shape)
        assert (f.dtype if f.dtype != "image" else "image") in dtype, (key, f.dtype, dtype)
    truth = [k for k in schema.features if k.startswith("truth.")]
    text = DATASET_MD.read_text()
    for k in truth:
        assert f"`{k}`" in text, k
    assert (
        "`velocity_linear, velocity_angular, imu, lidar, camera`"
        in text.replace("[", "`").replace("]", "`")
        or ", ".join(MODALITIES) in text
    )


def test_schema_roundtrip_and_flags():
    s = Schema(image_size=32, with_truth=True, terrain_names=("x", "y"))
    assert Schema.from_dict(s.to_dict()) == s
    assert s.features["observation.images.front"].shape == (3, 32, 32)
    assert s.features["truth.terrain"].names == ["x", "y"]
    assert "truth.terrain" not in Schema().features
    assert s.features["observation.available"].names == list(MODALITIES)
    for f in s.features.values():
        assert f.modality is None or f.modality in MODALITIES
        assert "image" not in f.key or f.dtype == "image"  # lerobot pitfall: see dataset.md
        assert f.shape != (1,) or f.dtype == "int64"


def test_model_modalities_follow_the_availability_order():
    from forestdata.schema import MODEL_MODALITIES

    assert [flag for _, flag in MODEL_MODALITIES.values()] == list(MODALITIES)
    features = Schema().features
    for key, flag in MODEL_MODALITIES.values():
        assert features[key].modality == flag
