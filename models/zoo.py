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
    ``models/ridge.py``), ``gbm`` (gradient-boosted residual regression, ``models/gbm.py``,
    configured by ``settings``) or ``baseline`` (nothing to fit)."""

    name: str
    description: str
    learned: bool
    # rssm: ModelConfig / TrainConfig overrides; gbm: GBMSettings fields
    settings: dict[str, Any] = field(default_factory=dict)
    kind: str = "rssm"


#: Kinds fitted by ``regression_class(kind).fit(ds, episodes, **settings)`` (no training loop)
#: and read back by its ``load(folder)``.
REGRESSION_KINDS = ("ridge", "gbm")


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
            "gbm",
            "ceiling probe: ridge + gradient-boosted trees on what it leaves of the command's "
            "residual, same features (one fit, all modalities)",
            True,
            kind="gbm",
        ),
        ZooEntry(
            "gbm-truth",
            "ORACLE for the ceiling only: gbm also fed the simulator's truth (terrain class, "
            "slope, true velocity; future terrain and slope included); needs truth.*",
            True,
            {"truth": True},
            kind="gbm",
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
        ZooEntry(
            "mrssm-newelbo-proprio",
            "mrssm-newelbo trained on proprioception alone (the simulation study's reference)",
            True,
            {
                "model.fusion": "poe",
                "model.objective": "newelbo",
                "model.modalities": "linear_velocity,angular_velocity,accelerometer",
            },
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


def regression_class(kind: str):
    """The model class of a ``REGRESSION_KINDS`` entry (``RidgeModel``, ``GBMModel``)."""
    if kind == "ridge":
        from forestdata.models.ridge import RidgeModel

        return RidgeModel
    if kind == "gbm":
        from forestdata.models.gbm import GBMModel

        return GBMModel
    raise UnknownNameError(f"{kind!r} is not a regression kind; those are {REGRESSION_KINDS}")


def describe() -> str:
    """One line per entry, for ``forestdata zoo``."""
    width = max(len(n) for n in ZOO)
    return "\n".join(f"{e.name:<{width}}  {e.description}" for e in ZOO.values())
