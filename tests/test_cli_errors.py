"""How the command line ends: a user error is one line and exit 2, a bug exit 1 with its
traceback, ``--debug`` shows the traceback of a user error too."""

from __future__ import annotations

import subprocess
import sys

import pytest

from forestdata import cli
from forestdata.errors import InputError, UnknownNameError, UserError, is_user_error


def _forestdata(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "forestdata", *args], capture_output=True, text=True, timeout=120
    )


def test_a_missing_path_is_one_line_and_exit_2(tmp_path):
    r = _forestdata("view", str(tmp_path / "nowhere"), "0")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "nowhere" in lines[0]


def test_debug_shows_the_traceback_of_a_user_error(tmp_path):
    r = _forestdata("--debug", "info", str(tmp_path / "nowhere"))
    assert r.returncode == 2
    assert "Traceback (most recent call last)" in r.stderr and "FileNotFoundError" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


@pytest.mark.parametrize("bug", [ZeroDivisionError("division by zero"), KeyError("x"), ValueError])
def test_an_internal_error_exits_1_with_its_traceback(monkeypatch, capsys, tmp_path, bug):
    def broken(root):
        raise bug

    monkeypatch.setattr("forestdata.info.summarize", broken)
    with pytest.raises(SystemExit) as exit_:
        cli.run(["info", str(tmp_path)])
    assert exit_.value.code == 1
    err = capsys.readouterr().err
    name = bug.__name__ if isinstance(bug, type) else type(bug).__name__
    assert "Traceback (most recent call last)" in err and "broken" in err
    assert err.strip().splitlines()[-1].startswith(f"internal error: {name}")


def test_project_errors_are_user_errors_and_keep_their_builtin_base(monkeypatch, capsys, tmp_path):
    assert isinstance(InputError("bad"), ValueError) and isinstance(UnknownNameError("x"), KeyError)
    assert is_user_error(InputError("bad")) and is_user_error(FileExistsError("here"))
    assert not is_user_error(ValueError("bad")) and not is_user_error(KeyError("x"))

    def unknown(root):
        raise UnknownNameError(f"{root}: no trajectory 'x'")

    monkeypatch.setattr("forestdata.info.summarize", unknown)
    with pytest.raises(SystemExit) as exit_:
        cli.run(["info", str(tmp_path)])
    assert exit_.value.code == 2
    assert capsys.readouterr().err == f"error: {tmp_path}: no trajectory 'x'\n"  # not quoted
    assert issubclass(InputError, UserError)


def _one_line(r: subprocess.CompletedProcess) -> str:
    """The single ``error: ...`` line of a user error (exit status 2, no traceback)."""
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def test_an_unknown_zoo_model_is_one_line_naming_the_known_ones(tmp_path):
    r = _forestdata("train", "--model", "bogus", "--data", str(tmp_path), "--out", str(tmp_path))
    line = _one_line(r)
    assert "'bogus'" in line and "mrssm-newelbo" in line and "ridge" in line


def test_an_unknown_site_is_one_line(tmp_path):
    line = _one_line(_forestdata("simulate", str(tmp_path / "out"), "--site", "atlantis"))
    assert "'atlantis'" in line and "maple-grove" in line
    assert not (tmp_path / "out").exists()


def _junk_bag(folder):
    folder.mkdir()
    (folder / "a.bag").write_bytes(b"not a bag\n")
    return folder


def test_convert_of_a_file_that_is_not_a_bag_is_one_line(tmp_path):
    bags = _junk_bag(tmp_path / "bags")
    r = _forestdata("convert", str(bags), str(tmp_path / "ds"), "--site", "s", "--quiet")
    line = _one_line(r)
    assert "a.bag" in line and "cannot open bag" in line
    assert not (tmp_path / "ds").exists()


def test_convert_of_a_bag_missing_a_required_topic_exits_2_without_a_traceback(tmp_path):
    from test_conversion_synthetic import Motion, write_bag

    (tmp_path / "bags").mkdir()
    write_bag(tmp_path / "bags" / "n_00.bag", Motion(duration=1.0), drop_topics=("/imu/data",))
    r = _forestdata(
        "convert", str(tmp_path / "bags"), str(tmp_path / "ds"), "--site", "s", "--quiet"
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "internal error" not in r.stderr
    # the message lists the bag's topics and the profile's roles below its first line
    assert r.stderr.startswith("error: ") and "required role(s) ['imu']" in r.stderr


def test_debug_shows_the_traceback_of_a_conversion_error(tmp_path):
    bags = _junk_bag(tmp_path / "bags")
    r = _forestdata("--debug", "convert", str(bags), str(tmp_path / "ds"), "--site", "s", "--quiet")
    assert r.returncode == 2
    assert "Traceback (most recent call last)" in r.stderr and "BagError" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: ")


@pytest.mark.parametrize(
    "args, words",
    [
        (["--model", "rssm-concat", "--preset", "huge"], ["unknown preset 'huge'", "study"]),
        (["--model", "mrssm-newelbo", "--set", "model.bogus=1"], ["unknown key 'model.bogus'"]),
        (["--model", "mrssm-newelbo", "--set", "model.fusion=sum"], ["model.fusion", "'sum'"]),
        (["--model", "control"], ["baseline with nothing to train"]),
    ],
)
def test_bad_training_settings_are_user_errors(tmp_path, forestdata_cli, args, words):
    code, _, err = forestdata_cli("train", "--data", tmp_path / "nowhere", "--out", tmp_path, *args)
    assert code == 2 and err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert all(w in err for w in words), err
