"""The model zoo: named entries, each a baseline or a configuration of the one ``MRSSM`` class."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from forestdata.models.baselines import ConstantVelocityBaseline, ControlBaseline

from forestdata.errors import UnknownNameError


@dataclass(frozen=True)
class ZooEntry:
    """``learned``: fitted on training trajectories (per LOO fold). ``kind``: ``rssm`` (the one
    ``MRSSM`` class, configured by ``settings``), ``ridge`` (closed-form residual regression,
    ``models/ridge.py``) or ``baseline`` (nothing to fit)."""

    name: str
    description: str
    learned: bool
    settings: dict[str, Any] = field(default_factory=dict)  # ModelConfig overrides
    kind: str = "rssm"


ZOO: dict[str, ZooEntry] = {
    e.name: e
    for e in (
        ZooEntry(
            "control",
            "baseline: the robot is always at its commanded velocity",
            False,
            kind="baseline",
        ),
        ZooEntry(
            "constant-velocity",
            "baseline: the last measured velocity, held over the horizon",
            False,
            kind="baseline",
        ),
        ZooEntry(
            "ridge",
            "baseline: ridge regression of the command's residual on commands, recent "
            "proprioception, heightmap and camera summaries (closed form, one fit per condition)",
            True,
            kind="ridge",
        ),
        ZooEntry(
            "rssm-concat",
            "RSSM whose posterior reads the concatenated encoders (needs all modalities), ELBO",
            True,
            {"model.fusion": "concat", "model.objective": "elbo"},
        ),
        ZooEntry(
            "mrssm-mvae",
            "MRSSM (product of experts) trained with the MVAE ELBO: full set + sub-sampled set",
            True,
            {"model.fusion": "poe", "model.objective": "mvae"},
        ),
        ZooEntry(
            "mrssm-newelbo",
            "MRSSM (product of experts) trained with the paper's new ELBO (the paper's model)",
            True,
            {"model.fusion": "poe", "model.objective": "newelbo"},
        ),
    )
}


def get_entry(name: str) -> ZooEntry:
    if name not in ZOO:
        raise UnknownNameError(f"unknown model {name!r}; the zoo has {sorted(ZOO)}")
    return ZOO[name]


def baseline(name: str) -> ControlBaseline | ConstantVelocityBaseline:
    """The predictor of a non-learned entry."""
    if name == "control":
        return ControlBaseline()
    if name == "constant-velocity":
        return ConstantVelocityBaseline()
    raise UnknownNameError(f"{name!r} is not a baseline; baselines: control, constant-velocity")


def describe() -> str:
    """One line per entry, for ``forestdata zoo``."""
    width = max(len(n) for n in ZOO)
    return "\n".join(f"{e.name:<{width}}  {e.description}" for e in ZOO.values())
