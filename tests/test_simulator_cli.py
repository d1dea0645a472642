"""The ``forestdata simulate`` command."""

from __future__ import annotations

import yaml
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from forestdata.cli import app


def test_simulate_command_writes_bags_and_index(tmp_path):
    out = tmp_path / "bags"
    args = ["simulate", str(out), "--site", "spruce-bog", "--trajectories", "2"]
    args += ["--minutes", "0.02", "--seed", "4", "--lidar-column-step", "16"]
    args += ["--dropout", "imu:0.2:0.4", "--jobs", "2"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [
        "sites.yaml",
        "spruce-bog_00.bag",
        "spruce-bog_01.bag",
    ]
    entries = yaml.safe_load((out / "sites.yaml").read_text())
    assert entries["spruce-bog_01"] == {"site": "spruce-bog", "trajectory": "spruce-bog-01"}
    # parallel processes write the same bags as one process
    seq = tmp_path / "seq"
    args_seq = [seq if a == str(out) else a for a in args[:-2]] + ["--jobs", "1"]
    assert CliRunner().invoke(app, [str(a) for a in args_seq]).exit_code == 0
    for name in ("spruce-bog_00.bag", "spruce-bog_01.bag"):
        assert (seq / name).read_bytes() == (out / name).read_bytes()
    with AnyReader([out / "spruce-bog_00.bag"]) as reader:
        assert reader.topics["/imu/data"].msgcount == 120 - 20  # 1.2 s at 100 Hz minus 0.2 s
        assert reader.topics["/velodyne_packets"].msgcount == 11


def test_simulate_command_reports_bad_input(tmp_path, forestdata_cli):
    code, _, err = forestdata_cli("simulate", tmp_path, "--site", "atlantis")
    assert code == 2 and err.startswith("error: unknown site 'atlantis'"), err
    code, _, err = forestdata_cli("simulate", tmp_path, "--dropout", "radar:1:2", "--minutes", 0.01)
    assert code == 2 and "radar" in err and "Traceback" not in err, err
    result = CliRunner().invoke(app, ["simulate", str(tmp_path), "--night", "5:1"])
    assert result.exit_code != 0 and "END must be after START" in result.output
