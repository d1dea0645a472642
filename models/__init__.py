"""The forestdata model zoo: RSSM / MRSSM dynamics models, baselines, training, evaluation.

    from forestdata.models import ZOO, load_model, train_model
    train_model("mrssm-newelbo", "data/", "runs/newelbo", preset="study")
    model = load_model("runs/newelbo")

Imports are lazy so that ``forestdata --help`` does not load torch.
"""

from __future__ import annotations

_EXPORTS = {
    "ZOO": ("forestdata.models.zoo", "ZOO"),
    "MRSSM": ("forestdata.models.rssm", "MRSSM"),
    "DynamicsModel": ("forestdata.models.predictor", "DynamicsModel"),
    "load_model": ("forestdata.models.predictor", "load_model"),
    "train_model": ("forestdata.models.train", "train"),
    "make_config": ("forestdata.models.config", "make_config"),
    "PRESETS": ("forestdata.models.config", "PRESETS"),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        import importlib

        module, attr = _EXPORTS[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(name)
