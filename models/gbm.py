"""``gbm`` and ``gbm-truth``: gradient-boosted trees on the residual of the commands.

The regression of ``ridge`` (``models/ridge.py``) made nonlinear, to measure how much of the
command-to-motion mismatch the data let a model predict. Same targets: for a start frame ``t``
and horizon ``H``, the residual of the velocity features of frames ``t+1..t+H`` against the
commands ``a_t..a_{t+H-1}``, ``[v_x - a_lin, v_y, yaw_rate - a_ang]`` (m/s, rad/s; ``targets``).
Same features: the commands over the horizon, the past second of commands and of
proprioception, the heightmap and camera summaries at ``t`` (``features``, every modality the
training episodes hold). Same prediction: the command plus the residual
(``command_plus_residual``).

Fit, per horizon, on every ``stride``-th start of the training episodes whose target frames are
all available (at most ``max_rows`` of them, drawn at random, when there are more):

1. ``base = "ridge"``: the ``ridge`` entry's fit of all present modalities (closed form, every
   start, its ``lam`` by leave-one-episode-out), whose residual the trees then correct;
   ``"none"``: trees alone.
2. Output basis: per channel (forward, lateral, yaw rate) the mean and the first
   ``components`` principal directions over the ``H`` steps of what is left to predict
   (the target minus the base's prediction), from the training rows.
3. One ``HistGradientBoostingRegressor`` (scikit-learn; squared error, a fixed number of
   iterations, no early stopping) per principal direction: ``3 * min(components, H)`` trees
   ensembles per horizon.

Prediction: base residual + channel mean + the predicted scores times their directions.

``gbm-truth`` (``truth = True``) is an ORACLE for that ceiling only, never a model to deploy:
it also reads the simulator's truth, the future included, and refuses a dataset without it.
Its extra features at ``t`` (``truth_features``; ``C = 5`` frames, 0.5 s, per chunk of the
horizon, ``ceil(H / C)`` chunks of frames ``t+1..t+H``):

- ``truth.terrain``: the class under the robot at ``t`` (one-hot) and, per chunk ahead, the
  fraction of the chunk's frames on each class;
- ``truth.pose.orientation``: climb (``asin`` of the base x axis' world z component, rad,
  nose up > 0) and bank (``atan2`` of the base y and z axes' world z components, rad, left
  side up > 0) at ``t`` and their mean per chunk ahead (the slope under the path);
- ``truth.velocity.*``: the true forward and lateral velocity (m/s) and yaw rate (rad/s) of
  frame ``t`` (over ``(t-1, t]``): the slip at ``t`` without the labels' noise.

The future true velocity is not a feature (it is the answer, not what explains it). What the
truth here does not hold, so no variant sees it: rocks and branches under the wheels, trunk
contacts. The truth reaches a predictor through ``window_extras`` (the evaluator adds those
keys to each episode's window).

One fit with every present modality: no ablation (evaluated under ``all`` only). Saved as
``gbm.pkl`` (the fitted regressors, pickled: load only model folders you made) and
``gbm.json``, with the base in ``ridge.npz`` / ``ridge.json`` beside them.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch
from forestdata.models.config import MODALITY_NAMES
from forestdata.models.data import episode_window
from forestdata.models.fitted import FittedModel
from forestdata.models.ridge import (
    RidgeModel,
    command_plus_residual,
    design_matrix,
    groups_for,
    rates,
    targets,
    training_starts,
)

from forestdata.errors import InputError

CHUNK = 5  # frames (0.5 s) per chunk of the horizon in the truth features
#: The truth features read by ``gbm-truth`` (dataset key -> window key).
TRUTH_KEYS = {
    "truth.terrain": "truth_terrain",
    "truth.pose.orientation": "truth_orientation",
    "truth.velocity.linear": "truth_linear_velocity",
    "truth.velocity.angular": "truth_angular_velocity",
}


@dataclass
class GBMSettings:
    """The knobs of a ``gbm`` fit (zoo entries override them by name)."""

    truth: bool = False  # the oracle: also read the simulator's truth (gbm-truth)
    base: str = "ridge"  # "ridge": trees fit what the ridge leaves; "none": trees alone
    # principal directions of the residual per channel (<= H): 3 * 4 regressors per horizon
    components: int = 4
    # every stride-th start frame is a training row (neighbouring starts share 90 % of their
    # horizon: 2 halves the fit time, about 6,300 rows per 7 trajectories of 3 min)
    stride: int = 2
    max_rows: int = 50_000  # training rows per horizon at most (a random subset beyond)
    max_iter: int = 100  # boosting iterations per regressor
    learning_rate: float = 0.1
    max_leaf_nodes: int = 15
    min_samples_leaf: int = 40
    l2_regularization: float = 1.0
    seed: int = 0  # row subset and the trees' binning subsample

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GBMSettings:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise InputError(f"gbm: unknown settings {sorted(unknown)}; known: {sorted(known)}")
        out = cls(**d)
        if out.base not in ("ridge", "none"):
            raise InputError(f"gbm: base must be 'ridge' or 'none', not {out.base!r}")
        return out


def _check_truth(ds) -> None:
    missing = [k for k in TRUTH_KEYS if k not in ds.schema.features]
    if missing:
        raise InputError(
            f"{ds.root}: gbm-truth is an oracle that reads the simulator's truth, and this "
            f"dataset has none of it ({', '.join(missing)} missing): it is for simulated data "
            "only (use gbm)"
        )


def truth_window(ds, episode: int) -> dict[str, torch.Tensor]:
    """The truth that ``gbm-truth`` reads, ``(N, ...)`` tensors keyed as in ``TRUTH_KEYS``."""
    _check_truth(ds)
    arrays = ds.arrays(episode)
    out = {w: torch.from_numpy(np.asarray(arrays[k])) for k, w in TRUTH_KEYS.items()}
    out["truth_terrain"] = out["truth_terrain"].reshape(-1).long()
    return out


def _climb_bank(q: np.ndarray) -> np.ndarray:
    """Climb and bank (rad) ``(..., 2)`` of base-to-world quaternions ``(..., 4)`` (w, x, y, z):
    the world z components of the base axes are the third row of the rotation matrix."""
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return np.stack([np.arcsin(np.clip(r20, -1, 1)), np.arctan2(r21, r22)], -1)


def _chunks(horizon: int) -> list[np.ndarray]:
    """Offsets ``1..H`` of the horizon's target frames in chunks of ``CHUNK`` frames."""
    return np.array_split(np.arange(1, horizon + 1), -(-horizon // CHUNK))


def truth_features(window: dict, starts: np.ndarray, horizon: int, classes: int) -> np.ndarray:
    """The oracle's truth features ``(S, d)`` at the starts (see the module docstring)."""
    t = np.asarray(starts, dtype=np.int64)
    terrain = window["truth_terrain"].numpy()
    if terrain.min() < 0 or terrain.max() >= classes:
        raise InputError(f"gbm-truth: truth.terrain outside the {classes} classes it was fitted on")
    onehot = np.eye(classes)[terrain]  # (N, K)
    attitude = _climb_bank(window["truth_orientation"].double().numpy())  # (N, 2)
    lin = window["truth_linear_velocity"].double().numpy()[t, :2]
    yaw_rate = rates(window["truth_angular_velocity"].double().numpy()[t])[:, 2]
    cols = [onehot[t], attitude[t]]
    for offsets in _chunks(horizon):
        frames = t[:, None] + offsets  # (S, c)
        cols += [onehot[frames].mean(1), attitude[frames].mean(1)]
    return np.concatenate([*cols, lin, yaw_rate[:, None]], 1)


class GBMModel(FittedModel):
    """The ``gbm`` / ``gbm-truth`` zoo entries: command + boosted residual (module docstring).
    ``fits``: per horizon the residual basis and its regressors; ``base``: the ridge fit whose
    residual the trees correct (``None`` with ``base = "none"``)."""

    ablation = False  # one fit with every present modality: evaluated under ``all`` only
    stem, fits_suffix = "gbm", ".pkl"

    def __init__(self, fits: dict, meta: dict, base: RidgeModel | None):
        super().__init__(fits, meta)
        self.base = base
        self.settings = GBMSettings.from_dict(meta["settings"])
        self.name = meta["name"]

    def window_extras(self, ds, episode: int) -> dict[str, torch.Tensor]:
        """What this predictor reads beyond ``episode_window``: the truth for ``gbm-truth``."""
        return truth_window(ds, episode) if self.settings.truth else {}

    def _design(self, window: dict, starts: np.ndarray, horizon: int) -> np.ndarray:
        x = design_matrix(window, starts, horizon, groups_for(set(self.modalities)))
        if self.settings.truth:
            if "truth_terrain" not in window:
                raise InputError(
                    f"{self.name}: the window holds no truth (add window_extras(ds, episode))"
                )
            x = np.concatenate(
                [x, truth_features(window, starts, horizon, self.meta["classes"])], 1
            )
        return x

    def _base(self, window: dict, starts: np.ndarray, horizon: int) -> np.ndarray:
        """The base's residual ``(S, H*3)`` (zeros without a base)."""
        if self.base is None:
            return np.zeros((len(starts), 3 * horizon))
        return self.base.residual(window, self.modalities, starts, horizon)

    @classmethod
    def fit(
        cls,
        ds,
        episodes: list[int],
        horizons: tuple[int, ...] = (10, 30),
        **settings: Any,
    ) -> GBMModel:
        """Fit on the training starts of ``episodes``; ``settings``: ``GBMSettings`` fields."""
        from sklearn.ensemble import HistGradientBoostingRegressor

        s = GBMSettings.from_dict(settings)
        name = "gbm-truth" if s.truth else "gbm"
        if not episodes:
            raise InputError(f"{name}: fit needs at least one training episode")
        if s.truth:
            _check_truth(ds)
        seen = np.any([ds.arrays(e)["observation.available"].any(0) for e in episodes], 0)
        present = tuple(m for m, ok in zip(MODALITY_NAMES, seen, strict=True) if ok)
        base = None
        if s.base == "ridge":
            # every start, as the ``ridge`` entry: the same fit as its all-modality one
            base = RidgeModel.fit(ds, episodes, horizons, {"all": present})
        meta = {
            "name": name,
            "settings": asdict(s),
            "modalities": present,
            "horizons": list(horizons),
            "classes": len(ds.schema.terrain_names) if s.truth else 0,
        }
        model = cls({}, meta, base)
        xs: dict[int, list[np.ndarray]] = {h: [] for h in horizons}
        ys: dict[int, list[np.ndarray]] = {h: [] for h in horizons}
        for e in episodes:  # one episode window in memory at a time
            window = {**episode_window(ds, e), **model.window_extras(ds, e)}
            for h in horizons:
                starts = training_starts(len(window["action"]), h, s.stride)
                y, ok = targets(window, starts, h)
                starts = starts[ok]
                xs[h].append(model._design(window, starts, h))
                ys[h].append(y[ok] - model._base(window, starts, h))
            del window
        rng = np.random.default_rng(s.seed)
        rows: dict[str, int] = {}
        explained: dict[str, list[float]] = {}
        for h in horizons:
            x, y = np.concatenate(xs[h]), np.concatenate(ys[h]).reshape(-1, h, 3)
            if len(x) < 2:
                raise InputError(f"{name}: no training rows with available targets for H={h}")
            if len(x) > s.max_rows:
                keep = np.sort(rng.choice(len(x), s.max_rows, replace=False))
                x, y = x[keep], y[keep]
            rows[str(h)] = len(x)
            k = min(s.components, h)
            fit: dict[str, Any] = {"mean": y.mean(0), "directions": np.zeros((3, k, h))}
            regressors = []
            explained[str(h)] = []
            for c in range(3):  # forward, lateral, yaw rate
                centred = y[..., c] - fit["mean"][:, c]
                _, sv, vt = np.linalg.svd(centred, full_matrices=False)
                fit["directions"][c] = vt[:k]
                total = float((sv**2).sum())
                explained[str(h)].append(float((sv[:k] ** 2).sum() / total) if total else 1.0)
                for score in (centred @ vt[:k].T).T:
                    reg = HistGradientBoostingRegressor(
                        max_iter=s.max_iter,
                        learning_rate=s.learning_rate,
                        max_leaf_nodes=s.max_leaf_nodes,
                        min_samples_leaf=s.min_samples_leaf,
                        l2_regularization=s.l2_regularization,
                        early_stopping=False,
                        random_state=s.seed,
                    )
                    regressors.append(reg.fit(x, score))
            fit["regressors"] = regressors  # channel-major: channel c, direction j at c * k + j
            model.fits[h] = fit
        meta.update(rows=rows, explained_variance=explained)
        return model

    def residual(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> np.ndarray:
        """The predicted residual ``(S, H*3)`` (the layout of ``targets``) at the starts."""
        if horizon not in self.fits:
            raise InputError(
                f"{self.name}: not fitted for horizon {horizon} (fitted: {self.horizons})"
            )
        if not set(self.modalities) <= set(condition):
            raise InputError(
                f"{self.name}: fitted with every present modality only ({list(self.modalities)}), "
                f"not under {list(condition)}"
            )
        f = self.fits[horizon]
        starts = np.asarray(starts, dtype=np.int64)
        x = self._design(window, starts, horizon)
        k = f["directions"].shape[1]
        scores = np.stack([r.predict(x) for r in f["regressors"]], 1).reshape(-1, 3, k)
        res = f["mean"] + np.einsum("sck,ckh->shc", scores, f["directions"])  # (S, H, 3)
        return res.reshape(len(starts), 3 * horizon) + self._base(window, starts, horizon)

    def predict_episode(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Velocities ``(S, H, 3)`` and rotations ``(S, H, 4)`` of frames ``t+1..t+H``."""
        res = self.residual(window, condition, starts, horizon)
        return command_plus_residual(window, starts, horizon, res)

    def save(self, folder: Path) -> Path:
        """Write the base's files, then ``folder/gbm.pkl`` and ``folder/gbm.json``, atomically."""
        if self.base is not None:
            self.base.save(folder)
        return super().save(folder)

    def write_fits(self, fh: IO[bytes]) -> None:
        """``gbm.pkl``: the fits, pickled (load only model folders you made)."""
        fh.write(pickle.dumps(self.fits))

    @classmethod
    def read_fits(cls, path: Path) -> dict:
        return {int(h): f for h, f in pickle.loads(path.read_bytes()).items()}

    @classmethod
    def from_saved(cls, folder: Path, fits: dict, meta: dict[str, Any]) -> GBMModel:
        base = RidgeModel.load(folder) if meta["settings"]["base"] == "ridge" else None
        return cls(fits, meta, base)
