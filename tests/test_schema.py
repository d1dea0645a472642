"""The schema in code agrees with the prose contract (shared/design/dataset.md)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from forestdata.schema import MODALITIES, STATE_KEYS, Schema

DATASET_MD = Path(__file__).resolve().parents[2] / "shared" / "design" / "dataset.md"
#: the dataset contract sits in the workspace's shared/ beside the project (CI's clone has it)
needs_contract = pytest.mark.skipif(not DATASET_MD.is_file(), reason=f"no {DATASET_MD}")


def _contract_rows() -> dict[str, tuple[str, str]]:
    rows = {}
    for line in DATASET_MD.read_text().splitlines():
        m = re.match(r"\| `([\w.]+)` \| ([^|]+) \| ([^|]+) \|", line)
        if m:
            rows[m.group(1)] = (m.group(2).strip(), m.group(3).strip())
    return rows


@needs_contract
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
        # a float (1,) feature breaks lerobot's save_episode (dataset.md); int64, bool do not
        assert f.shape != (1,) or f.dtype in ("int64", "bool")


def test_model_modalities_follow_the_availability_order():
    from forestdata.schema import MODEL_MODALITIES

    assert [flag for _, flag in MODEL_MODALITIES.values()] == list(MODALITIES)
    features = Schema().features
    for key, flag in MODEL_MODALITIES.values():
        assert features[key].modality == flag


def _card_meta(schema: Schema) -> dict:
    entry = {
        "episode_index": 0,
        "trajectory": "t-0",
        "site": "s",
        "num_frames": 20,
        "duration_s": 2.0,
        "quality": {"heightmap_coverage": 0.5, "modality_fraction": dict.fromkeys(MODALITIES, 1.0)},
    }
    return {
        "episodes": [entry],
        "schema": schema.to_dict(),
        "repo_id": "local/test",
        "codebase_version": "v3.0",
    }


def test_heightmap_geometry_is_the_schemas_and_the_card_reads_it():
    from forestdata.card import dataset_card
    from forestdata.schema import HEIGHTMAP, HeightmapGeometry

    assert (HEIGHTMAP.cells, HEIGHTMAP.size_m) == (64, 2.0)
    assert Schema().heightmap == HEIGHTMAP and Schema().heightmap_cells == HEIGHTMAP.cells
    grid = Schema(heightmap_cells=16).heightmap
    assert grid.size_m == HEIGHTMAP.size_m and grid.cell_m == HEIGHTMAP.size_m / 16
    card = dataset_card(_card_meta(Schema(heightmap_cells=16)))
    assert "Heightmap: 16 x 16 cells of 12.5 cm over a 2 m square" in card
    assert "per cell of a 2 m square centred on the robot" in card  # the feature's text
    # a dataset's own side (the profile's heightmap.size_m) goes to the feature text and the card
    s = Schema(heightmap_size_m=3.2)
    assert s.heightmap == HeightmapGeometry(cells=64, size_m=3.2)
    assert Schema.from_dict(s.to_dict()) == s
    assert "of a 3.2 m square" in s.features["observation.lidar.heightmap"].description
    card = dataset_card(_card_meta(s))
    assert "Heightmap: 64 x 64 cells of 5 cm over a 3.2 m square" in card
    assert " 2 m square" not in card


def test_state_is_derived_and_multi_axis_features_are_stored_flat():
    s = Schema(heightmap_cells=16, with_truth=True, terrain_names=("a",))
    state = s.features["observation.state"]
    assert state.components == STATE_KEYS and state.dtype == "float32" and state.shape == (10,)
    assert len(set(state.names)) == 10 and state.names[3] == "velocity.angular.w"
    assert "observation.state" not in s.keys and [f.key for f in s.derived] == [state.key]
    assert s.modalities_of("observation.state") == ("velocity_linear", "velocity_angular", "imu")
    assert s.modalities_of("observation.lidar.heightmap") == ("lidar",)
    assert s.modalities_of("action") == ()
    features = s.lerobot_features()
    assert features["observation.lidar.heightmap"]["shape"] == (3 * 16 * 16,)
    assert features["observation.lidar.heightmap"]["names"]["shape"] == [3, 16, 16]
    assert features["observation.lidar.heightmap_mask"]["shape"] == (16 * 16,)
    for key, f in features.items():  # lerobot's tools (pandas) take no Array2D-5D column
        assert len(f["shape"]) == 1 or f["dtype"] == "image", key
    assert Schema.from_lerobot_features(features) == s


def test_card_names_a_stream_shifted_onto_the_reference_clock():
    from forestdata.card import dataset_card

    meta = _card_meta(Schema())
    clock = {"reference": "imu", "max_offset_s": 1.0, "topics": {}}
    clock["topics"]["/imu/data"] = {"role": "imu", "offset_s": 0.0, "shift_s": 0.0}
    meta["episodes"][0]["quality"]["input"] = {"clock": clock}
    assert "| intact |" in dataset_card(meta)
    clock["topics"]["/camera"] = {"role": "camera", "offset_s": 3.5, "shift_s": -3.5}
    assert "| intact; clock shifted: camera -3.50 s |" in dataset_card(meta)
