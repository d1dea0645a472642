"""The typed conversion profile: schema, defaults, type conversion and clear errors."""

import json
from dataclasses import asdict, replace
from pathlib import Path

import pytest
import yaml
from forestdata.conversion.profile import (
    HeightmapConfig,
    LidarConfig,
    OdometryConfig,
    Profile,
    ProfileError,
    RefinementConfig,
    TopicSpec,
    load_profile,
    shipped_profiles,
)

from forestdata.schema import HEIGHTMAP

LIDAR = "topics:\n  lidar: {topic: /points, types: [sensor_msgs/msg/PointCloud2]}\n"


def _write(tmp_path: Path, text: str, name: str = "robot.yaml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def test_shipped_profiles_load_and_hold_only_differences():
    assert {"montmorency", "simulator"} <= set(shipped_profiles())
    for name in shipped_profiles():
        p = load_profile(name)
        assert p.name == name and p.source == f"shipped:{name}"
        assert isinstance(p.topics["lidar"], TopicSpec) and p.topics["lidar"].required
        text = (Path(__file__).parents[1] / "conversion" / "profiles" / f"{name}.yaml").read_text()
        raw = yaml.safe_load(text)
        # no section restates a default value
        for section in ("frames", "lidar", "odometry", "refinement", "heightmap", "camera"):
            default = asdict(getattr(Profile("x", {}), section))
            for key, value in (raw.get(section) or {}).items():
                assert value != default[key], f"{name}.yaml: {section}.{key} is the default"
    m = load_profile("montmorency")
    assert m.lidar == LidarConfig(max_range=80.0)
    assert m.odometry == OdometryConfig(min_range=1.5)
    assert m.refinement == RefinementConfig() and m.refinement.seed == "constant_velocity"
    assert m.robot == "clearpath husky"


def test_a_yaml_with_only_differences_keeps_the_defaults_elsewhere(tmp_path):
    f = _write(tmp_path, LIDAR + "heightmap: {max_scans: 30}\ncommand_timeout: 1\n")
    p = load_profile(f)
    assert p.name == "robot" and p.heightmap.max_scans == 30
    assert p.command_timeout == 1.0 and isinstance(p.command_timeout, float)
    defaults = Profile("robot", p.topics, source=str(f))  # every default
    assert p == replace(defaults, heightmap=HeightmapConfig(max_scans=30), command_timeout=1.0)
    # the heightmap geometry is the schema's
    assert (p.heightmap.cells, p.heightmap.size_m) == (HEIGHTMAP.cells, HEIGHTMAP.size_m)
    # role defaults: only lidar required; ground truth and terrain by name only
    p = load_profile(
        _write(
            tmp_path,
            LIDAR + "  ground_truth: {topic: /gt, types: [nav_msgs/msg/Odometry]}\n"
            "  imu: {types: [sensor_msgs/msg/Imu]}\n",
        )
    )
    assert p.topics["ground_truth"] == TopicSpec("/gt", ["nav_msgs/msg/Odometry"], False, False)
    assert p.topics["imu"] == TopicSpec(None, ["sensor_msgs/msg/Imu"], False, True)


def test_values_are_converted_to_the_field_types(tmp_path):
    p = load_profile(
        _write(
            tmp_path,
            LIDAR + "heightmap: {cells: 32.0, fine_m: 1e-2}\nodometry: {deskew: 'no'}\n"
            "refinement: {seed: kiss_icp}\nlidar: {model: 32}\n"
            "extrinsics: {lidar: [0, 0, 1, 1, 0, 0, 0]}\n",
        )
    )
    assert p.heightmap.cells == 32 and isinstance(p.heightmap.cells, int)
    assert p.heightmap.fine_m == 0.01  # PyYAML reads 1e-2 as a string
    assert p.odometry.deskew is False and p.refinement.seed == "kiss_icp"
    assert p.lidar.model == "32"
    assert p.extrinsics == {"lidar": [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]}
    json.dumps(p.to_dict())  # plain data


def test_unknown_key_names_the_closest_known_one(tmp_path):
    f = _write(tmp_path, LIDAR + "heightmap: {cell: 64}\n", "profile.yaml")
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    assert str(e.value) == f"{f}: unknown key 'heightmap.cell' (did you mean 'heightmap.cells'?)"
    _write(tmp_path, LIDAR + "odometri: {}\n", "profile.yaml")
    with pytest.raises(ProfileError, match=r"unknown key 'odometri' \(did you mean 'odometry'\?\)"):
        load_profile(f)
    _write(tmp_path, LIDAR + "gravity: {zzz: 1}\n", "profile.yaml")
    with pytest.raises(ProfileError, match=r"'gravity.zzz' \(known: still_seconds, gyro_still\)"):
        load_profile(f)
    _write(tmp_path, "topics:\n  lidar: {typ: [x/msg/Y]}\n", "profile.yaml")
    with pytest.raises(ProfileError, match=r"'topics.lidar.typ' \(did you mean 'topics.lidar.t"):
        load_profile(f)
    _write(tmp_path, LIDAR + "extrinsics: {lidr: [0, 0, 0, 1, 0, 0, 0]}\n", "profile.yaml")
    with pytest.raises(ProfileError, match=r"unknown sensor 'lidr' \(did you mean 'lidar'\?\)"):
        load_profile(f)


def test_unknown_role_names_the_closest_role(tmp_path):
    f = _write(tmp_path, LIDAR + "  wheel_odom: {types: [nav_msgs/msg/Odometry]}\n")
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    assert str(e.value) == (
        f"{f}: topics: unknown topic role 'wheel_odom' (did you mean 'wheel_odometry'?)"
    )
    _write(tmp_path, LIDAR + "  sonar: {types: [x/msg/Y]}\n")
    with pytest.raises(ProfileError, match="unknown topic role 'sonar' \\(known: lidar, imu"):
        load_profile(f)


@pytest.mark.parametrize(
    "text, message",
    [
        ("heightmap: {cells: abc}", "heightmap.cells: expected an integer, got 'abc'"),
        ("heightmap: {cells: 64.5}", "heightmap.cells: expected an integer, got 64.5"),
        ("heightmap: {cells: true}", "heightmap.cells: expected an integer, got True"),
        ("odometry: {max_gap_s: soon}", "odometry.max_gap_s: expected a number, got 'soon'"),
        ("labels: {fusion: maybe}", "labels.fusion: expected true or false, got 'maybe'"),
        ("frames: {base: [a]}", "frames.base: expected a string, got ['a']"),
        ("refinement: {seed: icp}", "refinement.seed: expected one of constant_velocity, kiss_icp"),
        ("terrain_classes: rock", "terrain_classes: expected a list, got 'rock'"),
        ("terrain_classes: [rock, [x]]", "terrain_classes[1]: expected a string, got ['x']"),
        ("lidar: 60", "lidar: expected a mapping, got 60"),
        ("extrinsics: {imu: [0, 0, 0]}", "extrinsics.imu: expected [x, y, z, qw, qx, qy, qz]"),
        ("sites: {run_00: {trajectory: t}}", "sites.run_00.site: missing (required)"),
    ],
)
def test_a_wrong_type_names_the_file_key_path_and_value(tmp_path, text, message):
    f = _write(tmp_path, LIDAR + text + "\n", "montmorency.yaml")
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    assert str(e.value).startswith(f"{f}: {message}")


def test_topic_errors(tmp_path):
    f = _write(tmp_path, "topics:\n  lidar: {topic: /points}\n")
    with pytest.raises(ProfileError, match="topics.lidar: needs a 'types' list"):
        load_profile(f)
    _write(tmp_path, "topics:\n  lidar: /points\n")
    with pytest.raises(ProfileError, match="topics.lidar: expected a mapping, got '/points'"):
        load_profile(f)
    _write(tmp_path, "name: x\n")
    with pytest.raises(ProfileError, match="needs a 'topics' mapping"):
        load_profile(f)


def test_sites_and_null_sections(tmp_path):
    p = load_profile(
        _write(tmp_path, LIDAR + "odometry:\nsites: {run_00: {site: maple}, run_01: {site: oak}}\n")
    )
    assert p.odometry == OdometryConfig()
    assert p.sites["run_00"].site == "maple" and p.sites["run_00"].trajectory is None


@pytest.mark.parametrize(
    "text, message",
    [
        ("odometry: {voxel_size: -1}", "odometry.voxel_size: must be > 0, got -1.0"),
        ("odometry: {voxel_size: 0}", "odometry.voxel_size: must be > 0, got 0.0"),
        ("heightmap: {cells: 0}", "heightmap.cells: must be >= 1, got 0"),
        ("refinement: {max_iterations: 0}", "refinement.max_iterations: must be >= 1, got 0"),
        ("command_timeout: 0", "command_timeout: must be > 0, got 0.0"),
        ("lidar_timeout: -0.1", "lidar_timeout: must be > 0, got -0.1"),
        ("labels: {sigma_lidar: 0}", "labels.sigma_lidar: must be > 0, got 0.0"),
        ("lidar: {min_range: -1}", "lidar.min_range: must be >= 0, got -1.0"),
        (
            "lidar: {min_range: 10, max_range: 5}",
            "lidar.max_range: must be > lidar.min_range = 10, got 5.0",
        ),
        (
            "odometry: {min_range: 45}",  # beyond kiss-icp's max_range (40 m)
            "odometry.max_range: must be > odometry.min_range = 45, got 40.0",
        ),
        (
            "odometry: {min_range: 26}",
            "refinement.max_range: must be > odometry.min_range = 26, got 25.0",
        ),
        (
            "heightmap: {window_m: 4}",
            "heightmap.window_m: must be > 2 * heightmap.map_radius_m = 5, got 4.0",
        ),
        (
            "heightmap: {size_m: 6}",
            "heightmap.map_radius_m: must be >= 0.5 * heightmap.size_m = 3, got 2.5",
        ),
        ("odometry: {max_gap_s: 0.1}", "odometry.max_gap_s: must be >= lidar_timeout = 0.25"),
    ],
)
def test_a_value_out_of_range_names_the_file_key_path_and_bound(tmp_path, text, message):
    f = _write(tmp_path, LIDAR + text + "\n")
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    assert str(e.value).startswith(f"{f}: {message}")


def test_values_at_their_bounds_load(tmp_path):
    p = load_profile(
        _write(
            tmp_path,
            LIDAR + "lidar: {min_range: 0}\nrefinement: {keyframe_m: 0, keyframe_deg: 0}\n"
            "labels: {smooth_scans: 0, sigma_bias: 0}\nheightmap: {map_radius_m: 1.0}\n"
            "odometry: {max_gap_s: 0.25}\n",
        )
    )
    assert p.lidar.min_range == 0.0 and p.refinement.keyframe_m == 0.0
    assert p.heightmap.map_radius_m == 1.0 and p.odometry.max_gap_s == 0.25


def test_every_bound_is_declared_on_a_field_and_resolves():
    from dataclasses import fields

    from forestdata.settings import BOUND_OPS, bound_value, bounded

    default = Profile("x", {})
    n = 0
    for section in (default, *(getattr(default, f.name) for f in fields(Profile))):
        if not hasattr(section, "__dataclass_fields__"):
            continue
        for f in fields(section):
            for op, bound in f.metadata.get("bounds", {}).items():
                assert op in BOUND_OPS
                bound_value(default, bound)  # a key path that exists
                n += 1
    assert n > 30
    with pytest.raises(TypeError, match="unknown bound"):
        bounded(1.0, above=0)


@pytest.mark.parametrize(
    "pose, ok",
    [
        ("[0, 0, 1, 1, 0, 0, 0]", True),
        ("[0, 0, 1, 0.7071068, 0, 0, 0.7071068]", True),
        ("[0, 0, 1, 1.0005, 0, 0, 0]", True),  # within 1e-3
        ("[0, 0, 1, 1.002, 0, 0, 0]", False),
        ("[0, 0, 1, 0, 0, 0, 0]", False),
        ("[0, 0, 1, 1, 1, 0, 0]", False),
    ],
)
def test_extrinsic_quaternions_must_be_unit(tmp_path, pose, ok):
    f = _write(tmp_path, LIDAR + f"extrinsics: {{camera: {pose}}}\n")
    if ok:
        assert len(load_profile(f).extrinsics["camera"]) == 7
        return
    with pytest.raises(ProfileError) as e:
        load_profile(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: extrinsics.camera: the camera rotation [qw, qx, qy, qz]"), msg
    assert "has norm" in msg and "within 0.001" in msg


def test_extrinsics_must_be_finite(tmp_path):
    f = _write(tmp_path, LIDAR + "extrinsics: {imu: [.inf, 0, 0, 1, 0, 0, 0]}\n")
    with pytest.raises(ProfileError, match=r"extrinsics.imu: expected finite numbers"):
        load_profile(f)
