"""Configuration of the zoo's models and of training: typed settings with defaults in one place.

A configuration is a ``ModelConfig`` (network sizes, fusion, objective, loss weights) plus a
``TrainConfig`` (optimiser, batch, sequence length, schedule). Presets fill both; a YAML/JSON
file or ``key=value`` overrides change single fields (``model.belief_size=100``,
``train.steps=500``, or an unqualified field name when it is unambiguous).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from forestdata.errors import InputError, UnknownNameError
from forestdata.schema import MODEL_MODALITIES, Schema

#: The five model modalities, in the order of ``observation.available`` (from the schema).
MODALITY_NAMES: tuple[str, ...] = tuple(MODEL_MODALITIES)
#: Sizes of the vector modalities (from the schema's feature shapes).
_FEATURES = Schema().features
VECTOR_SIZES: dict[str, int] = {
    name: _FEATURES[key].shape[0]
    for name, (key, _) in MODEL_MODALITIES.items()
    if len(_FEATURES[key].shape) == 1
}
IMAGE_MODALITIES: tuple[str, ...] = ("lidar", "camera")
#: How an image decoder layer doubles the side (``models/networks.py``, ``upsample_layer``).
UPSAMPLE_KINDS: tuple[str, ...] = ("transpose", "subpixel")
#: The evaluation's modality conditions (the paper's): the modalities a model may filter with.
CONDITIONS: dict[str, tuple[str, ...]] = {
    "all": MODALITY_NAMES,
    "vision": ("camera",),
    "proprioception": ("linear_velocity", "angular_velocity", "accelerometer"),
    "lidar": ("lidar",),
    "no-camera": ("linear_velocity", "angular_velocity", "accelerometer", "lidar"),
    "exteroception": ("camera", "lidar"),
}


@dataclass
class ModelConfig:
    """The network and objective of one RSSM / MRSSM.

    ``fusion``: ``poe`` (product of Gaussian experts, the MRSSM) or ``concat`` (one posterior
    network reading the concatenated encoder outputs, the ``rssm-concat`` baseline).
    ``objective``: ``elbo`` (full set only), ``mvae`` (full set + sub-sampled set, each with its
    own reconstruction and KL), ``newelbo`` (the paper's eq. "newelbo").
    """

    belief_size: int = 200  # deterministic GRU state h
    state_size: int = 30  # stochastic state s
    hidden_size: int = 200  # MLP widths of the transition, experts and vector decoders
    embedding_size: int = 1024  # image encoder output before its expert head
    conv_depth: int = 32  # channels of the first conv layer (doubles per layer, PlaNet)
    image_size: int = 64  # side of the camera and heightmap inputs inside the model (avg-pooled)
    # how the image decoders double the side per layer: "subpixel" (3x3 conv + PixelShuffle,
    # a superset of PlaNet's layer, half the time on a CPU thread) or "transpose" (PlaNet's
    # ConvTranspose2d; model folders written before this setting existed)
    decoder_upsample: str = "subpixel"
    min_std: float = 0.1  # floor of the prior's and the concat posterior's std
    # floor of each modality expert's std: below the prior's floor, so that one expert can
    # outweigh the prior (with equal floors a single modality holds at most half the precision)
    expert_min_std: float = 0.01
    modalities: tuple[str, ...] = MODALITY_NAMES
    fusion: str = "poe"
    objective: str = "newelbo"
    # KL: "free_nats" (PlaNet: max(KL, free_nats) per step) or "balance" (DreamerV2/3)
    kl_mode: str = "free_nats"
    free_nats: float = 3.0
    kl_balance: float = 0.8  # weight of the prior-training side when kl_mode == "balance"
    kl_scale: float = 1.0  # beta
    # lambda_i of the reconstruction terms, per modality
    loss_weights: dict[str, float] = field(
        default_factory=lambda: {
            "linear_velocity": 1.0,
            "angular_velocity": 1.0,
            "accelerometer": 1.0,
            "lidar": 1.0,
            "camera": 1.0,
        }
    )
    kendall_norm: int = 1  # norm of the quaternion error (Kendall & Cipolla 2017 use L1)
    # initial Kendall log-weight s of the quaternion loss; its optimum is log E|q - q_hat|,
    # about -3 to -5 for 0.1 s rotations (a 0 start under-weights yaw for a whole short run)
    kendall_init: float = -4.0
    # reconstruction log-densities: "sum" over an observation's elements (PlaNet: one image is
    # worth its pixels) or "mean" (one image weighs like one vector)
    recon_reduction: str = "sum"
    # vector likelihoods N(x; mu, sigma_i^2 I) with a learned per-modality sigma_i (a proper
    # log-density whose scale follows the residual), instead of unit variance
    learn_obs_std: bool = True
    obs_min_std: float = 0.05  # floor of a learned sigma_i, normalised units
    # vector modalities scaled by one std per modality (its components' RMS std), so that a
    # near-constant component (lateral, vertical velocity) does not weigh like the forward speed
    isotropic_vectors: bool = True
    # multi-step open-loop velocity term: from the posterior at every frame t of the window,
    # roll the prior with a_t..a_{t+K-1} and score the decoded velocities of t+1..t+K (what the
    # evaluator does at 1 s and 3 s); 0 disables it
    openloop_steps: int = 30
    openloop_weight: float = 1.0
    openloop_stride: int = 4  # every k-th start frame of a window enters the term
    # the velocity decoders also read the action that entered the step, p(v_t | h_t, s_t,
    # a_{t-1}) (the command that drove the robot over (t-1, t]): h_t holds a_{t-1} already,
    # through the GRU; the direct input makes slip (velocity as a function of command and
    # state) a product the decoder can form
    decoder_action: bool = False
    # newelbo only: the sub-sampled series' KL, KL(q(s_t | O) || p(s_t | s~_{t-1}, a_{t-1})),
    # also trains the full-set posterior q (True, the paper's estimator) or holds it fixed
    # (False: stop-gradient on q, so the term trains only the sub-sampled chain to predict the
    # most informed posterior, and q is not pulled toward what a subset can predict)
    sub_kl_posterior_grad: bool = True

    def validate(self) -> None:
        if self.fusion not in ("poe", "concat"):
            raise InputError(f"model.fusion must be 'poe' or 'concat', not {self.fusion!r}")
        if self.objective not in ("elbo", "mvae", "newelbo"):
            raise InputError(
                f"model.objective must be 'elbo', 'mvae' or 'newelbo', not {self.objective!r}"
            )
        if self.fusion == "concat" and self.objective != "elbo":
            raise InputError("fusion 'concat' needs all modalities: only objective 'elbo' fits")
        if self.kl_mode not in ("free_nats", "balance"):
            raise InputError(f"model.kl_mode must be 'free_nats' or 'balance': {self.kl_mode!r}")
        unknown = set(self.modalities) - set(MODALITY_NAMES)
        if unknown:
            raise InputError(f"unknown modalities {sorted(unknown)}; known: {MODALITY_NAMES}")
        if self.recon_reduction not in ("sum", "mean"):
            raise InputError(
                f"model.recon_reduction must be 'sum' or 'mean': {self.recon_reduction!r}"
            )
        if self.openloop_steps < 0 or self.openloop_stride < 1:
            raise InputError("model.openloop_steps must be >= 0 and model.openloop_stride >= 1")
        if self.decoder_upsample not in UPSAMPLE_KINDS:
            raise InputError(
                f"model.decoder_upsample must be one of {UPSAMPLE_KINDS}: {self.decoder_upsample!r}"
            )
        if self.image_size < 8 or self.image_size & (self.image_size - 1):
            raise InputError(f"model.image_size must be a power of two >= 8: {self.image_size}")


@dataclass
class TrainConfig:
    """Optimisation settings. Units: steps are gradient steps; lengths are frames (0.1 s)."""

    steps: int = 100_000
    batch_size: int = 50
    seq_len: int = 50
    lr: float = 1e-3
    # learning rate over the run: "constant", or "cosine" (linear warm-up over warmup_steps,
    # then a cosine decay to lr_final_fraction * lr at the last step)
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    lr_final_fraction: float = 0.05
    adam_eps: float = 1e-4
    grad_clip: float = 1000.0  # max global gradient norm (PlaNet)
    seed: int = 0
    log_every: int = 50
    # the last fraction of every training trajectory is kept out of training and gives the
    # held-out batch of the diagnostics (open-loop velocity error at 1 s and 3 s in curves.csv)
    holdout_fraction: float = 0.0
    checkpoint_every: int = 1000
    device: str = "auto"  # "auto": CUDA when present, CPU otherwise
    threads: int = 0  # torch CPU threads; 0 leaves torch's default

    def validate(self) -> None:
        if self.lr_schedule not in ("constant", "cosine"):
            raise InputError(
                f"train.lr_schedule must be 'constant' or 'cosine', not {self.lr_schedule!r}"
            )
        if self.warmup_steps < 0 or not 0 <= self.lr_final_fraction <= 1:
            raise InputError("train.warmup_steps must be >= 0, train.lr_final_fraction in [0, 1]")


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"]["modalities"] = list(self.model.modalities)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Config:
        model = dict(d.get("model", {}))
        # folders written before the setting existed were trained with transposed convolutions
        model.setdefault("decoder_upsample", "transpose")
        if "modalities" in model:
            model["modalities"] = tuple(model["modalities"])
        cfg = cls(ModelConfig(**model), TrainConfig(**d.get("train", {})))
        cfg.model.validate()
        cfg.train.validate()
        return cfg


PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    # unit and learning tests: seconds per step on 2 cores
    "tiny": {
        "model": {
            "belief_size": 32,
            "state_size": 8,
            "hidden_size": 32,
            "embedding_size": 64,
            "conv_depth": 4,
            "image_size": 16,
            "free_nats": 1.0,
            "openloop_steps": 10,
        },
        "train": {
            "batch_size": 8,
            "seq_len": 30,
            "steps": 300,
            "lr": 3e-3,
            "log_every": 10,
            "checkpoint_every": 100,
        },
    },
    # leave-one-trajectory-out studies on a 2-core machine: one fold's three learned models in
    # about 11 min with --jobs 2 (each training on one thread, side by side), so 8 folds in about
    # 1 h 15 min (BENCHMARKS.md "One fold with `--jobs 2`, the two filters in one pass"; "Model
    # zoo" measures each setting)
    "study": {
        "model": {
            "belief_size": 64,
            "state_size": 16,
            "hidden_size": 64,
            "embedding_size": 64,
            "conv_depth": 8,
            "image_size": 16,
            "free_nats": 1.0,
            # lambda_i: an image's log-density sums 768 pixels, a velocity's 3 or 4 elements;
            # without these weights the state spends its nats on the images (fold 0 of the
            # maple-grove study: 3 s error 0.160 m at weight 1, 0.120 m at 50 / 10)
            # 8 folds x 2 seeds of mrssm-newelbo (BENCHMARKS.md "The study preset of
            # 2026-12-17"): velocity weights 100 (50 before), accelerometer 20 (10), open-loop
            # weight 10 (5) and the sub-sampled KL holding the full-set posterior fixed take
            # the 3 s error from 0.63x to 0.56-0.58x control, proprioception only from
            # 0.74x to 0.66-0.68x (the three knobs were changed together)
            "loss_weights": {
                "linear_velocity": 100.0,
                "angular_velocity": 100.0,
                "accelerometer": 20.0,
            },
            "openloop_weight": 10.0,
            "sub_kl_posterior_grad": False,
        },
        "train": {
            "batch_size": 16,
            "seq_len": 50,
            "steps": 800,
            # fold 0, 800 steps, constant rates: 3 s error 0.120 m at 1e-3, 0.107 m at 2e-3; a
            # cosine decay from 3e-3 (50 warm-up steps): 0.106 m, proprioception only 0.113 m
            # instead of 0.138 m, held-out 3 s velocity error 0.051 m/s instead of 0.063
            # (BENCHMARKS.md "What makes the MRSSM learn")
            "lr": 3e-3,
            "lr_schedule": "cosine",
            "warmup_steps": 50,
            "log_every": 25,
            "checkpoint_every": 250,
            "holdout_fraction": 0.1,
        },
    },
    # PlaNet sizes
    "paper": {"model": {}, "train": {}},
}


def _set_field(obj: Any, name: str, value: Any) -> None:
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if name not in fields:
        raise UnknownNameError(
            f"{type(obj).__name__} has no field {name!r}; fields: {sorted(fields)}"
        )
    current = getattr(obj, name)
    if isinstance(value, str) and not isinstance(current, str):
        value = _parse_value(value)
    if isinstance(current, tuple) and isinstance(value, str | list):
        value = tuple(value.split(",")) if isinstance(value, str) else tuple(value)
    if isinstance(current, dict) and isinstance(value, dict):
        value = {**current, **value}
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    setattr(obj, name, value)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """Apply ``{"model.belief_size": 100, "steps": 10, ...}`` to ``cfg`` in place.

    A key is ``section.field`` or a bare field name that exists in exactly one section.
    """
    for key, value in overrides.items():
        if "." in key:
            section, name = key.split(".", 1)
            if section not in ("model", "train"):
                raise UnknownNameError(f"override {key!r}: section must be 'model' or 'train'")
            _set_field(getattr(cfg, section), name, value)
            continue
        owners = [s for s in ("model", "train") if hasattr(getattr(cfg, s), key)]
        if len(owners) != 1:
            raise UnknownNameError(
                f"override {key!r}: no such field (or ambiguous); use model./train."
            )
        _set_field(getattr(cfg, owners[0]), key, value)
    cfg.model.validate()
    cfg.train.validate()
    return cfg


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and k in ("model", "train"):
            out.update(flatten(v, f"{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML or JSON override file: ``{model: {...}, train: {...}}`` or flat keys."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text) or {}
        except yaml.YAMLError as e:
            raise InputError(f"config file {path}: not valid YAML: {e}") from e
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"config file {path}: not valid JSON: {e}") from e
    if not isinstance(data, dict):
        raise InputError(f"config file {path}: expected a mapping at the top level")
    return flatten(data)


def make_config(
    preset: str = "paper",
    entry_overrides: dict[str, Any] | None = None,
    config_file: Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> Config:
    """Preset, then the zoo entry's settings, then a config file, then ``key=value`` overrides."""
    if preset not in PRESETS:
        raise UnknownNameError(f"unknown preset {preset!r}; presets: {sorted(PRESETS)}")
    cfg = Config()
    apply_overrides(cfg, flatten(PRESETS[preset]))
    apply_overrides(cfg, entry_overrides or {})
    if config_file is not None:
        apply_overrides(cfg, load_config_file(config_file))
    apply_overrides(cfg, overrides or {})
    return cfg


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["model.belief_size=64", "steps=10"]`` -> dict (values parsed as JSON when possible)."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"override {item!r} must be key=value")
        key, value = item.split("=", 1)
        out[key.strip()] = _parse_value(value.strip())
    return out
