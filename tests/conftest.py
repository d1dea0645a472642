"""Test-wide settings: no hub access, a private datasets cache, small thread counts; the
``forestdata_cli`` fixture.

The private cache folders are removed when the test session ends."""

import atexit
import os
import shutil
import tempfile

import pytest

os.environ["HF_HUB_OFFLINE"] = "1"
for _var, _prefix in (
    ("HF_DATASETS_CACHE", "forestdata-hf-cache-"),
    ("HF_LEROBOT_HOME", "forestdata-lerobot-home-"),
):
    if _var not in os.environ:
        os.environ[_var] = tempfile.mkdtemp(prefix=_prefix)
        atexit.register(shutil.rmtree, os.environ[_var], True)
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def forestdata_cli(capsys):
    """``forestdata ARGS`` in this process, ended as the console entry point ends it
    (``forestdata.cli.run``: a user error is one line and exit status 2): returns
    ``(exit status, stdout, stderr)``. ``CliRunner`` invokes the typer app, below ``run``."""
    from forestdata.cli import run

    def invoke(*args) -> tuple[int, str, str]:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            run([str(a) for a in args])
        out, err = capsys.readouterr()
        return exit_.value.code, out, err

    return invoke
