"""The model zoo: named entries, each a ``Predictor`` class (``models/protocol.py``) and its
settings. Adding a model is one ``Predictor`` subclass and one ``ZooEntry`` line here; the
trainer and the evaluator only call the protocol."""

from __future__ import annotations

from forestdata.models.baselines import ConstantVelocityBaseline, ControlBaseline
from forestdata.models.gbm import GBMModel
from forestdata.models.predictor import DynamicsModel
from forestdata.models.protocol import Predictor, ZooEntry
from forestdata.models.ridge import RidgeModel

from forestdata.errors import UnknownNameError

ZOO: dict[str, ZooEntry] = {
    e.name: e
    for e in (
        ZooEntry(
            "control",
            "baseline: the robot is always at its commanded velocity",
            ControlBaseline,
        ),
        ZooEntry(
            "constant-velocity",
            "baseline: the last measured velocity, held over the horizon",
            ConstantVelocityBaseline,
        ),
        ZooEntry(
            "ridge",
            "baseline: ridge regression of the command's residual on commands, recent "
            "proprioception, heightmap and camera summaries (closed form, one fit per condition)",
            RidgeModel,
        ),
        ZooEntry(
            "gbm",
            "ceiling probe: ridge + gradient-boosted trees on what it leaves of the command's "
            "residual, same features (one fit, all modalities)",
            GBMModel,
        ),
        ZooEntry(
            "gbm-truth",
            "ORACLE for the ceiling only: gbm also fed the simulator's truth (terrain class, "
            "slope, true velocity; future terrain and slope included); needs truth.*",
            GBMModel,
            {"truth": True},
        ),
        ZooEntry(
            "rssm-concat",
            "RSSM whose posterior reads the concatenated encoders (needs all modalities), ELBO",
            DynamicsModel,
            {"model.fusion": "concat", "model.objective": "elbo"},
        ),
        ZooEntry(
            "rssm-concat-matched",
            "rssm-concat with the MRSSMs' filtering compute under the study preset: 32 windows "
            "a step, twice its 16 (the MRSSMs filter each window twice: full and sub-sampled set)",
            DynamicsModel,
            {"model.fusion": "concat", "model.objective": "elbo", "train.batch_size": 32},
        ),
        ZooEntry(
            "mrssm-mvae",
            "MRSSM (product of experts) trained with the MVAE ELBO: full set + sub-sampled set",
            DynamicsModel,
            {"model.fusion": "poe", "model.objective": "mvae"},
        ),
        ZooEntry(
            "mrssm-newelbo",
            "MRSSM (product of experts) trained with the paper's new ELBO (the paper's model)",
            DynamicsModel,
            {"model.fusion": "poe", "model.objective": "newelbo"},
        ),
        ZooEntry(
            "mrssm-newelbo-proprio",
            "mrssm-newelbo trained on proprioception alone (the simulation study's reference)",
            DynamicsModel,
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


def baseline(name: str) -> Predictor:
    """The predictor of a non-learned entry."""
    entry = get_entry(name)
    if entry.learned:
        baselines = ", ".join(n for n, e in ZOO.items() if not e.learned)
        raise UnknownNameError(f"{name!r} is not a baseline; baselines: {baselines}")
    return entry.model.load_folder(None)


def describe() -> str:
    """One line per entry, for ``forestdata zoo``."""
    width = max(len(n) for n in ZOO)
    return "\n".join(f"{e.name:<{width}}  {e.description}" for e in ZOO.values())
