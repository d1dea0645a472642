"""One settings loader (``forestdata.settings``) for profiles, model/training configs and sites:
the same errors, naming the file, the key path, the value and the closest valid name."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from forestdata.conversion.profile import load_profile, shipped_profiles
from forestdata.models.config import PRESETS, make_config, parse_overrides
from forestdata.simulator.world import load_site, site_names

from forestdata.errors import UserError, message
from forestdata.settings import (
    SettingsError,
    UnknownKeyError,
    apply_overrides,
    bounded,
    build,
    parse_assignments,
)

LIDAR = "topics:\n  lidar: {topic: /points, types: [sensor_msgs/msg/PointCloud2]}\n"


def _error(load, *args) -> SettingsError:
    """The error ``load(*args)`` raises: a ``SettingsError``, shown as one line."""
    with pytest.raises(SettingsError) as e:
        load(*args)
    assert isinstance(e.value, UserError) and "\n" not in message(e.value)
    return e.value


def _file(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, expected",
    [
        ("heightmap: {cels: 64}", "unknown key 'heightmap.cels' (did you mean 'heightmap.cells'?)"),
        ("odometry: {voxel_size: -1}", "odometry.voxel_size: must be > 0, got -1.0"),
        ("heightmap: {cells: abc}", "heightmap.cells: expected an integer, got 'abc'"),
        (
            "refinement: {seed: kiss-icp}",
            "refinement.seed: expected one of constant_velocity, kiss_icp, got 'kiss-icp' "
            "(did you mean 'kiss_icp'?)",
        ),
    ],
)
def test_a_profile_error_names_file_key_path_and_value(tmp_path, text, expected):
    f = _file(tmp_path, "robot.yaml", LIDAR + text + "\n")
    assert str(_error(load_profile, f)) == f"{f}: {expected}"


@pytest.mark.parametrize(
    "text, expected",
    [
        (
            "model: {belif_size: 3}",
            "unknown key 'model.belif_size' (did you mean 'model.belief_size'?)",
        ),
        ("train: {lr: -0.1}", "train.lr: must be > 0, got -0.1"),
        ("train: {steps: many}", "train.steps: expected an integer, got 'many'"),
        (
            "model: {fusion: pe}",
            "model.fusion: expected one of poe, concat, got 'pe' (did you mean 'poe'?)",
        ),
    ],
)
def test_a_model_config_file_error_names_file_key_path_and_value(tmp_path, text, expected):
    f = _file(tmp_path, "train.yaml", text + "\n")
    assert str(_error(make_config, "tiny", None, f)) == f"{f}: {expected}"


@pytest.mark.parametrize(
    "item, expected",
    [
        (
            "model.belif_size=3",
            "unknown key 'model.belif_size' (did you mean 'model.belief_size'?)",
        ),
        ("train.lr=-1e-3", "train.lr: must be > 0, got -0.001"),
        ("train.steps=many", "train.steps: expected an integer, got 'many'"),
        (
            "model.kl_mode=balanced",
            "model.kl_mode: expected one of free_nats, balance, got 'balanced'",
        ),
        ("model.modalities=lidr,camera", "unknown modality 'lidr' in 'model.modalities' (did you"),
    ],
)
def test_a_set_override_error_names_set_key_path_and_value(item, expected):
    err = _error(make_config, "study", None, None, parse_overrides([item]))
    assert str(err).startswith(f"--set: {expected}"), err


def test_an_unknown_bare_key_is_a_key_error_with_the_closest_field():
    with pytest.raises(UnknownKeyError) as e:
        make_config("tiny", overrides={"stpes": 10})
    assert isinstance(e.value, KeyError) and "did you mean 'steps'?" in str(e.value)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("tree_densty: 3", "unknown key 'tree_densty' (did you mean 'tree_density'?)"),
        ("size_m: -5", "size_m: must be > 0, got -5.0"),
        ("trunk_radius_m: [0.1]", "trunk_radius_m: expected a list of 2, got [0.1]"),
        ("layout: stripe", "layout: expected one of patches, stripes, got 'stripe' (did you mean"),
        ("mix: {mos: 1}", "unknown terrain class 'mos' in 'mix' (did you mean 'moss'?)"),
    ],
)
def test_a_site_error_names_file_key_path_and_value(tmp_path, text, expected):
    f = _file(tmp_path, "site.yaml", "name: s\n" + text + "\n")
    assert str(_error(load_site, f)).startswith(f"{f}: {expected}")


def test_set_values_are_yaml_scalars_converted_by_their_field():
    items = ["train.lr=3e-4", "model.sub_kl_posterior_grad=false", "steps=1e3"]
    items += ["model.loss_weights={lidar: 2}", "modalities=lidar,camera", "train.device=cuda:0"]
    cfg = make_config("study", overrides=parse_overrides(items))
    assert cfg.train.lr == 3e-4 and cfg.model.sub_kl_posterior_grad is False
    assert cfg.train.steps == 1000 and isinstance(cfg.train.steps, int)
    # a mapping merges into the field's mapping: the preset's velocity weights stay
    assert (
        cfg.model.loss_weights["lidar"] == 2.0 and cfg.model.loss_weights["linear_velocity"] == 100
    )
    assert cfg.model.modalities == ("lidar", "camera") and cfg.train.device == "cuda:0"
    assert parse_assignments(["a.b=[1, 2]", "c= x "]) == {"a.b": [1, 2], "c": "x"}
    with pytest.raises(SettingsError, match="must be key=value"):
        parse_assignments(["nothing"])


def test_every_shipped_file_and_preset_builds_back_to_itself():
    """``apply_overrides`` with nothing to set rebuilds a tree from its plain data: what a
    shipped file loaded to is what the loader reads back."""
    trees = [load_profile(n) for n in shipped_profiles()] + [load_site(n) for n in site_names()]
    trees += [make_config(p) for p in PRESETS]
    for tree in trees:
        assert apply_overrides(tree, {}, "test") == tree
    site = apply_overrides(load_site("clearing"), {"behaviour_weights.stop": 1}, "--set")
    assert site.behaviour_weights == {"stop": 1.0} and isinstance(site.stop_seconds, tuple)
    profile = apply_overrides(load_profile("simulator"), {"odometry.voxel_size": "2"}, "--set")
    assert profile.odometry.voxel_size == 2.0 and profile.source == "shipped:simulator"
    with pytest.raises(SettingsError, match="--set: odometry.voxel_size: must be > 0, got 0.0"):
        apply_overrides(profile, {"odometry.voxel_size": 0}, "--set")


def test_a_bound_may_name_another_key_and_literals_are_checked_after_a_change():
    @dataclasses.dataclass
    class Range:
        low: float = bounded(0.0, ge=0)
        high: float = bounded(1.0, gt="low")

    assert build(Range, {"low": 0.5}, "r.yaml") == Range(0.5, 1.0)
    with pytest.raises(SettingsError, match=r"^r.yaml: high: must be > low = 2, got 1.0$"):
        build(Range, {"low": 2}, "r.yaml")
    cfg = make_config("tiny")
    cfg.model.fusion = "sum"  # set in code, past the loader
    with pytest.raises(SettingsError, match="model config: model.fusion: expected one of poe"):
        cfg.model.validate()
