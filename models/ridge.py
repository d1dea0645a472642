"""``ridge``: a linear model of the residual of the commands, fitted in closed form.

For a start frame ``t`` and horizon ``H`` the model predicts, for every step ``k = 0..H-1``,
the residual of the velocity features of frame ``t+k+1`` against the command ``a_{t+k}``:
``[v_x - a_lin, v_y, yaw_rate - a_ang]`` (m/s in the base frame, rad/s; ``yaw_rate =
2 atan2(q_z, q_w) / DT`` of the relative-rotation quaternion over ``(t+k, t+k+1]``). The
prediction is the command plus the residual: linear velocity ``(v_x, v_y, 0)`` and rotation
``yaw_quaternion(yaw_rate * DT)``, the same interface as ``models/baselines.py``.

Features at ``t``, in groups so that a condition drops the groups of its missing modalities:

- ``commands`` (always): ``a_t .. a_{t+H-1}`` (``H x 2``); the bias is the unpenalised intercept.
- ``past_commands`` (with any proprioceptive modality): ``a_{t-10} .. a_{t-1}`` (``10 x 2``).
- ``linear_velocity``: frames ``t-9 .. t`` (``10 x 3``); ``angular_velocity``: roll, pitch and
  yaw rates ``2 atan2(q_{x,y,z}, q_w) / DT`` of frames ``t-9 .. t`` (``10 x 3``);
  ``accelerometer``: frames ``t-9 .. t`` (``10 x 3``). Frames before the episode or not
  available are 0; each group adds the fraction of its 10 frames that are available.
- ``lidar`` at ``t``: per channel (mean_z, std_z, intensity) the mean over the masked cells of
  the whole map, front / back half (row 0 = front), left / right half (col 0 = left) and the
  centre third, and the spatial std over the whole map; the mask coverage; availability.
- ``camera`` at ``t``: per channel the mean and std of the whole image and of its lower half,
  the mean of each 2x2 grid cell; availability. Unavailable lidar / camera give zeros.

Only observations at frames ``<= t`` and actions ``a_{t-10} .. a_{t+H-1}`` are read.
Fit: one regression per horizon and per feature-group subset (``set(condition) &
modalities``, plus commands only), on standardised features (mean and std of the training
rows), ``W = (X^T X + lam I)^-1 X^T Y`` in float64 with an unpenalised intercept, from
per-episode sums (``[1, X, Y]^T [1, X, Y]``) so the training set never has to be held in memory.
Rows with any unavailable target frame (linear or angular velocity) are dropped. ``lam`` is
picked per regression by leave-one-episode-out validation (mean squared residual) over
``n_rows * {1e-5 .. 1}``, or ``n_rows / 1000`` with a single training episode, unless given.

The rows (``training_starts``, ``design_matrix``, ``targets``) and the prediction from a
residual (``command_plus_residual``) are shared with the nonlinear ``gbm`` (``models/gbm.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

import numpy as np
import torch
from forestdata.models.config import CONDITIONS, MODALITY_NAMES
from forestdata.models.data import episode_window, label_of
from forestdata.models.distributions import yaw_quaternion
from forestdata.models.fitted import FittedModel
from forestdata.models.protocol import OnlineModel, RecentFrames

from forestdata.errors import InputError
from forestdata.schema import DT

HISTORY = 10  # frames of proprioceptive history (1 s)
PROPRIO = ("linear_velocity", "angular_velocity", "accelerometer")
LAM_GRID = 10.0 ** np.arange(-5, 1)  # times the number of rows
_REGIONS = ("all", "front", "back", "left", "right", "centre")


def rates(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw rates (rad/s) of relative-rotation quaternions ``(..., 4)`` over DT."""
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return 2.0 * np.arctan2(q[..., 1:], q[..., :1]) / DT


def _history(x: np.ndarray, ok: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x[idx]`` ``(S, L, d)`` with frames outside the episode or unavailable set to 0."""
    valid = (idx >= 0) & ok[np.maximum(idx, 0)]
    return x[np.maximum(idx, 0)] * valid[..., None], valid


def _lidar(hm: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Heightmap summaries ``(S, 22)`` from ``(S, 3, n, n)`` channels and ``(S, n, n)`` mask."""
    s, n = len(hm), hm.shape[-1]
    r = np.zeros((len(_REGIONS), n, n), dtype=np.float32)
    r[0] = 1
    r[1, : n // 2], r[2, n // 2 :], r[3, :, : n // 2], r[4, :, n // 2 :] = 1, 1, 1, 1
    r[5, n // 3 : n - n // 3, n // 3 : n - n // 3] = 1
    r = r.reshape(-1, n * n).T
    m = mask.reshape(s, 1, n * n).astype(np.float32)
    x = hm.reshape(s, 3, n * n) * m
    count = np.maximum((m[:, 0] @ r).astype(np.float64), 1)  # (S, regions)
    means = (x @ r).astype(np.float64) / count[:, None]
    sq = np.einsum("scj,scj->sc", x, x, dtype=np.float64) / count[:, :1]
    spread = np.sqrt(np.maximum(sq - means[..., 0] ** 2, 0))
    coverage = m[:, 0].mean(1, keepdims=True, dtype=np.float64)
    return np.concatenate([means.reshape(s, -1), spread, coverage], 1)


def _camera(img: np.ndarray) -> np.ndarray:
    """Image summaries ``(S, 24)`` from ``(S, 3, H, W)`` in [0, 1]: from the sums of ``x`` and
    ``x^2`` over the 2x2 grid cells (an odd last row / column is left out)."""
    s, h, w = len(img), img.shape[-2] // 2, img.shape[-1] // 2
    cells = img[..., : 2 * h, : 2 * w].reshape(s, 3, 2, h, 2, w)
    s1 = cells.sum((3, 5), dtype=np.float64) / (h * w)  # (S, 3, 2, 2) cell means
    s2 = np.einsum("scihjw,scihjw->scij", cells, cells, dtype=np.float64) / (h * w)

    def mean_std(m1: np.ndarray, m2: np.ndarray) -> list[np.ndarray]:
        return [m1, np.sqrt(np.maximum(m2 - m1**2, 0))]

    whole = mean_std(s1.mean((2, 3)), s2.mean((2, 3)))
    lower = mean_std(s1[:, :, 1].mean(2), s2[:, :, 1].mean(2))
    grid = s1.transpose(0, 2, 3, 1).reshape(s, 12)  # cell-major, then r, g, b
    return np.concatenate(whole + lower + [grid], 1)


def feature_names(horizon: int) -> dict[str, list[str]]:
    """Column names of each feature group, in the order of ``features``."""
    hist = [f"t-{HISTORY - 1 - i}" for i in range(HISTORY)]
    xyz = ("x", "y", "z")
    names = {
        "commands": [f"a{c}_t+{k}" for k in range(horizon) for c in ("lin", "ang")],
        "past_commands": [f"a{c}_t-{HISTORY - i}" for i in range(HISTORY) for c in ("lin", "ang")],
    }
    for mod, tag in zip(PROPRIO, ("v", "w", "acc"), strict=True):
        names[mod] = [f"{tag}{c}_{s}" for s in hist for c in xyz] + [f"{mod}_available"]
    chans = ("mean_z", "std_z", "intensity")
    names["lidar"] = [f"{c}_{r}" for c in chans for r in _REGIONS]
    names["lidar"] += [f"{c}_spatial_std" for c in chans] + ["coverage", "lidar_available"]
    grid = [f"{ch}_cell{i}" for i in range(4) for ch in "rgb"]
    stats = ("mean", "std", "lower_mean", "lower_std")
    names["camera"] = [f"{s}_{ch}" for s in stats for ch in "rgb"] + grid + ["camera_available"]
    return names


def features(window: dict, starts: np.ndarray, horizon: int, groups: tuple[str, ...]) -> dict:
    """Feature groups ``{name: (S, d)}`` float64 at the start frames (see the module docstring)."""
    t = np.asarray(starts, dtype=np.int64)
    act = window["action"].double().numpy()
    avail = window["available"].bool().numpy()
    out = {"commands": act[t[:, None] + np.arange(horizon)].reshape(len(t), 2 * horizon)}
    hist = t[:, None] + np.arange(-HISTORY + 1, 1)
    for g in groups:
        if g == "past_commands":
            x, _ = _history(act, np.ones(len(act), bool), hist - 1)
            out[g] = x.reshape(len(t), 2 * HISTORY)
        elif g in PROPRIO:
            x = window[g].double().numpy()
            x = rates(x) if g == "angular_velocity" else x
            x, valid = _history(x, avail[:, MODALITY_NAMES.index(g)], hist)
            out[g] = np.concatenate([x.reshape(len(t), 3 * HISTORY), valid.mean(1)[:, None]], 1)
        elif g in ("lidar", "camera"):
            ok = avail[t, MODALITY_NAMES.index(g)][:, None].astype(np.float64)
            if g == "lidar":
                mask = window["lidar_mask"][t].bool().numpy()
                x = _lidar(window["lidar"][t].float().numpy(), mask)
            else:
                x = _camera(window["camera"][t].float().numpy())
            out[g] = np.concatenate([x * ok, ok], 1)
    return out


def design_matrix(
    window: dict, starts: np.ndarray, horizon: int, groups: tuple[str, ...]
) -> np.ndarray:
    """The ``features`` groups side by side, ``(S, d)`` float64, in ``feature_names`` order."""
    return np.concatenate(list(features(window, starts, horizon, groups).values()), 1)


def targets(window: dict, starts: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Residuals ``(S, H*3)`` of frames ``t+1..t+H`` against the commands, and the rows whose
    target frames all have both velocity features available ``(S,)``."""
    t = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(horizon)
    act = window["action"].double().numpy()[t]
    lin = label_of(window, "linear_velocity").double().numpy()[t + 1]  # the labels
    yaw = rates(label_of(window, "angular_velocity").double().numpy()[t + 1])[..., 2]
    res = np.stack([lin[..., 0] - act[..., 0], lin[..., 1], yaw - act[..., 1]], -1)
    avail = window["available"].bool().numpy()[t + 1]
    ok = avail[..., MODALITY_NAMES.index("linear_velocity")]
    ok &= avail[..., MODALITY_NAMES.index("angular_velocity")]
    return res.reshape(len(res), 3 * horizon), ok.all(1)


def groups_for(modalities: frozenset | set) -> tuple[str, ...]:
    """The feature groups (besides ``commands``) read under a set of modalities."""
    past = ("past_commands",) if set(modalities) & set(PROPRIO) else ()
    return past + tuple(m for m in MODALITY_NAMES if m in modalities)


def _solve(gram: np.ndarray, nx: int, lam: float) -> dict[str, np.ndarray]:
    """Ridge on standardised features from the sums ``Z^T Z`` of ``Z = [1, X, Y]``."""
    n = gram[0, 0]
    s = gram[0, 1:] / n
    c = gram[1:, 1:] - n * np.outer(s, s)  # centred sums of products
    mean_x, mean_y = s[:nx], s[nx:]
    std = np.sqrt(np.maximum(np.diag(c)[:nx] / n, 0.0))
    std = np.where(std > 1e-8, std, 1.0)
    a = c[:nx, :nx] / np.outer(std, std)
    b = c[:nx, nx:] / std[:, None]
    w = np.linalg.solve(a + lam * np.eye(nx), b)
    return {"mean": mean_x, "std": std, "weight": w, "bias": mean_y}


def _error_moments(gram: np.ndarray, nx: int, fit: dict[str, np.ndarray]) -> np.ndarray:
    """``sum e e^T`` over the rows summarised by ``gram``, ``e`` = prediction - target
    ``(3H,)`` (the layout of ``targets``)."""
    scaled = fit["weight"] / fit["std"][:, None]
    intercept = fit["bias"] - fit["mean"] @ scaled
    w = np.vstack([intercept, scaled, -np.eye(gram.shape[0] - 1 - nx)])  # maps [1, x, y] to error
    return w.T @ gram @ w


def _sse(gram: np.ndarray, nx: int, fit: dict[str, np.ndarray]) -> float:
    """Sum of squared residuals of ``fit`` on the rows summarised by ``gram``."""
    return float(np.trace(_error_moments(gram, nx, fit)))


def training_starts(n_frames: int, horizon: int, stride: int = 1) -> np.ndarray:
    """The training start frames of an episode of ``n_frames``: every ``stride``-th ``t`` with
    ``t+H`` inside the episode (``targets`` says which of them have all their target frames)."""
    return np.arange(0, n_frames - horizon, stride)


def _rows(window: dict, horizon: int, stride: int, groups: tuple[str, ...]) -> np.ndarray:
    """``Z = [1, X, Y]`` of one episode's training rows (``training_starts`` with all their
    target frames available), X all ``groups`` + commands."""
    starts = training_starts(len(window["action"]), horizon, stride)
    feats = features(window, starts, horizon, groups)
    y, ok = targets(window, starts, horizon)
    return np.concatenate([np.ones((len(y), 1)), *feats.values(), y], 1)[ok]


def command_plus_residual(
    window: dict, starts: np.ndarray, horizon: int, residual: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """The prediction of a residual model: velocities ``(S, H, 3)`` (m/s, base frame) and
    rotations ``(S, H, 4)`` of frames ``t+1..t+H`` from the commands ``a_t..a_{t+H-1}`` plus
    ``residual`` ``(S, H*3)`` in the layout of ``targets`` (forward, lateral, yaw rate)."""
    act = window["action"].double().numpy()[np.asarray(starts)[:, None] + np.arange(horizon)]
    return commands_plus_residual(act, residual)


def commands_plus_residual(
    actions: np.ndarray, residual: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """``command_plus_residual`` of the commands ``actions`` ``(S, H, 2)`` themselves."""
    s, horizon = actions.shape[:2]
    res = np.asarray(residual, dtype=np.float64).reshape(s, horizon, 3)
    lin = np.zeros((s, horizon, 3))
    lin[..., 0] = actions[..., 0] + res[..., 0]
    lin[..., 1] = res[..., 1]
    yaw_rate = torch.as_tensor(actions[..., 1] + res[..., 2], dtype=torch.float32)
    return torch.as_tensor(lin, dtype=torch.float32), yaw_quaternion(yaw_rate * DT)


def _columns(horizon: int, all_groups: tuple[str, ...], groups: tuple[str, ...]) -> np.ndarray:
    """Indices into ``[1, X(all_groups), Y]`` of ``[1, X(groups), Y]``."""
    names = feature_names(horizon)
    sizes = [len(names[g]) for g in ("commands", *all_groups)]
    start = dict(zip(("commands", *all_groups), np.cumsum([1] + sizes[:-1]), strict=True))
    cols = [np.arange(start[g], start[g] + len(names[g])) for g in ("commands", *groups)]
    first_y = 1 + sum(sizes)
    return np.concatenate([[0], *cols, np.arange(first_y, first_y + 3 * horizon)])


def _choose_lam(grams: list[np.ndarray], nx: int) -> float:
    """``lam`` by leave-one-episode-out squared error over ``n_rows * LAM_GRID``
    (``n_rows / 1000`` with one episode)."""
    total = sum(grams)
    if len(grams) < 2:
        return 1e-3 * total[0, 0]
    errs = []
    for alpha in LAM_GRID:
        folds = [(total - g, g) for g in grams if total[0, 0] - g[0, 0] > 1]
        errs.append(sum(_sse(g, nx, _solve(tr, nx, alpha * tr[0, 0])) for tr, g in folds))
    return float(LAM_GRID[int(np.argmin(errs))] * total[0, 0])


def _subset_key(horizon: int, subset: frozenset) -> str:
    return f"h{horizon}:" + ("+".join(m for m in MODALITY_NAMES if m in subset) or "commands")


class RidgeModel(FittedModel):
    """The ``ridge`` zoo baseline: command + linear residual (see the module docstring).
    ``fits``: per ``_subset_key`` the standardisation and weights of one regression."""

    name = "ridge"
    ablation = True
    can_sample = True  # a Gaussian of its training residuals (sample_episode)
    stem, fits_suffix = "ridge", ".npz"

    @classmethod
    def fit(
        cls,
        ds,
        episodes: list[int],
        horizons: tuple[int, ...] = (10, 30),
        conditions: dict[str, tuple[str, ...]] | None = None,
        stride: int = 1,
        lam: float | None = None,
    ) -> RidgeModel:
        """Fit on every start ``t`` (every ``stride``-th) of the episodes with ``t+H`` inside."""
        if not episodes:
            raise InputError("ridge: fit needs at least one training episode")
        conditions = CONDITIONS if conditions is None else conditions
        seen = np.any([ds.arrays(e)["observation.available"].any(0) for e in episodes], 0)
        present = tuple(m for m, s in zip(MODALITY_NAMES, seen, strict=True) if s)
        subsets = {frozenset(set(c) & set(present)) for c in conditions.values()} | {frozenset()}
        all_groups = groups_for(set(present))
        # per horizon and episode, Z^T Z of the rows shifted by the first episode's means (so
        # that the centring in _solve does not cancel); one episode window in memory at a time
        grams: dict[int, list[np.ndarray]] = {h: [] for h in horizons}
        shifts: dict[int, np.ndarray] = {}
        for e in episodes:
            window = episode_window(ds, e)
            for h in horizons:
                z = _rows(window, h, stride, all_groups)
                if len(z):
                    z = z - shifts.setdefault(h, np.r_[0.0, z[:, 1:].mean(0)])
                    grams[h].append(z.T @ z)
            del window
        fits, lams, rows = {}, {}, {}
        for h in horizons:
            rows[str(h)] = int(sum(g[0, 0] for g in grams[h]))
            if rows[str(h)] <= 1:
                raise InputError(f"ridge: no training rows with available targets for H={h}")
            total = sum(grams[h])
            for sub in subsets:
                keep = _columns(h, all_groups, groups_for(sub))
                nx = len(keep) - 1 - 3 * h
                key = _subset_key(h, sub)
                if lam is None:
                    lams[key] = _choose_lam([g[np.ix_(keep, keep)] for g in grams[h]], nx)
                else:
                    lams[key] = float(lam)
                fit = _solve(total[np.ix_(keep, keep)], nx, lams[key])
                # the covariance of the training residuals (their mean is 0: the unpenalised
                # intercept), (3H, 3H) in the layout of ``targets``: sample_episode's Gaussian
                err = _error_moments(total[np.ix_(keep, keep)], nx, fit)
                fit["residual_cov"] = err / total[0, 0]
                fit["mean"] = fit["mean"] + shifts[h][keep[1 : nx + 1]]
                fit["bias"] = fit["bias"] + shifts[h][keep[nx + 1 :]]
                fits[key] = fit
        meta = {
            "modalities": present,
            "horizons": list(horizons),
            "lam": lams,
            "rows": rows,
            "stride": stride,
            "groups": {_subset_key(h, s): groups_for(s) for h in horizons for s in subsets},
            "feature_names": {str(h): feature_names(h) for h in horizons},
        }
        return cls(fits, meta)

    def predict_episode(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Velocities ``(S, H, 3)`` and rotations ``(S, H, 4)`` of frames ``t+1..t+H`` from the
        regression of ``set(condition) & self.modalities`` for this horizon."""
        res = self.residual(window, condition, starts, horizon)
        return command_plus_residual(window, starts, horizon, res)

    def sample_episode(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        samples: int,
        seed: int = 0,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``samples`` draws ``K`` of the residual from ``N(residual, C)``, ``C`` the covariance
        of the fit's training residuals over all ``3H`` outputs (steps correlated), as
        ``predict_episode``'s outputs: ``(K, S, H, 3)`` and ``(K, S, H, 4)``; ``seed`` fixes
        the draws (numpy)."""
        fit, key = self._fit(condition, horizon)
        if "residual_cov" not in fit:
            where = getattr(self, "folder", None) or "this ridge model"
            raise InputError(
                f"{where}: fit {key} has no residual covariance (fitted before ridge stored one "
                "in ridge.npz): retrain it (forestdata train ridge / eval --loo) to sample it"
            )
        res = self.residual(window, condition, starts, horizon)  # (S, 3H)
        vals, vecs = np.linalg.eigh(fit["residual_cov"])
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))  # root @ root.T = C
        z = np.random.default_rng(seed).standard_normal((samples, *res.shape))
        draws = (res[None] + z @ root.T).reshape(-1, res.shape[1])
        lin, rot = command_plus_residual(window, np.tile(starts, samples), horizon, draws)
        return lin.view(samples, len(starts), horizon, 3), rot.view(
            samples, len(starts), horizon, 4
        )

    @classmethod
    def from_saved(cls, folder: Path, fits: dict, meta: dict) -> RidgeModel:
        model = cls(fits, meta)
        model.folder = folder
        return model

    def _fit(self, condition: tuple[str, ...], horizon: int) -> tuple[dict[str, np.ndarray], str]:
        """The fit of ``set(condition) & self.modalities`` for this horizon, and its key."""
        if horizon not in self.horizons:
            raise InputError(f"ridge: not fitted for horizon {horizon} (fitted: {self.horizons})")
        sub = frozenset(set(condition) & set(self.modalities))
        key = _subset_key(horizon, sub)
        if key not in self.fits:
            raise InputError(
                f"ridge: no fit for modalities {sorted(sub)} (fitted: {list(self.fits)})"
            )
        return self.fits[key], key

    def residual(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        commands: np.ndarray | None = None,
    ) -> np.ndarray:
        """The predicted residual ``(S, H*3)`` (the layout of ``targets``) at the starts;
        ``commands`` ``(C, H, 2)``, when given, replace the window's ``a_t..a_{t+H-1}``
        (one start and ``C`` candidates: ``(C, H*3)``)."""
        f, _ = self._fit(condition, horizon)
        sub = frozenset(set(condition) & set(self.modalities))
        x = design_matrix(window, starts, horizon, groups_for(sub))
        if commands is not None:  # the ``commands`` group comes first (feature_names)
            commands = np.asarray(commands, dtype=np.float64)
            x = np.repeat(x, len(commands), 0) if len(x) == 1 else x
            x[:, : 2 * horizon] = commands.reshape(len(x), -1)
        return f["bias"] + ((x - f["mean"]) / f["std"]) @ f["weight"]

    def online(self, condition: tuple[str, ...]) -> OnlineModel:
        return RidgeOnline(self, condition)

    def write_fits(self, fh: IO[bytes]) -> None:
        """``ridge.npz``: one array per ``<subset key>/<part>``."""
        np.savez(fh, **{f"{k}/{p}": v for k, fit in self.fits.items() for p, v in fit.items()})

    @classmethod
    def read_fits(cls, path: Path) -> dict[str, dict[str, np.ndarray]]:
        fits: dict[str, dict[str, np.ndarray]] = {}
        with np.load(path) as z:
            for name in z.files:
                key, part = name.rsplit("/", 1)
                fits.setdefault(key, {})[part] = z[name]
        return fits


class RidgeOnline(RecentFrames):
    """``ridge`` online: the last ``HISTORY`` + 1 frames, one design row per candidate."""

    def __init__(self, model: RidgeModel, condition: tuple[str, ...]) -> None:
        super().__init__(keep=HISTORY + 1)
        self.model, self.condition = model, condition

    def rollout(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        actions = np.asarray(actions, dtype=np.float64)
        horizon = actions.shape[1]
        t = len(self.window["action"]) - 1
        future = torch.zeros(horizon, 2, dtype=self.window["action"].dtype)
        window = {**self.window, "action": torch.cat([self.window["action"], future])}
        residual = self.model.residual(window, self.condition, np.array([t]), horizon, actions)
        return commands_plus_residual(actions, residual)
