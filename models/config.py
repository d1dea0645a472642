"""Configuration of the zoo's models and of training: typed settings with defaults in one place.

A configuration is a ``ModelConfig`` (network sizes, fusion, objective, loss weights) plus a
``TrainConfig`` (optimiser, batch, sequence length, schedule). Presets fill both; a YAML/JSON
file or ``key=value`` overrides change single fields (``model.belief_size=100``,
``train.steps=500``, or an unqualified field name when it is unambiguous). Every one of them goes
through ``forestdata.settings`` (the loader of profiles and sites too): each value converted to
its field's type and checked against the range next to its default (``bounded``) or its
``Literal`` choices; an error names the source (the preset, the file, ``--set``), the key path,
the value and the closest valid name. What each preset value was chosen on: ``docs/presets.md``.
"""

from __future__ import annotations

import typing
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from forestdata.errors import UnknownNameError
from forestdata.schema import MODEL_MODALITIES, Schema
from forestdata.settings import (
    Invalid,
    bounded,
    build,
    check,
    check_names,
    hint,
    load_mapping,
    parse_assignments,
    reported,
)
from forestdata.settings import apply_overrides as override_fields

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
UpsampleKind = Literal["transpose", "subpixel"]
UPSAMPLE_KINDS: tuple[str, ...] = typing.get_args(UpsampleKind)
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

    belief_size: int = bounded(200, ge=1)  # deterministic GRU state h
    state_size: int = bounded(30, ge=1)  # stochastic state s
    hidden_size: int = bounded(200, ge=1)  # MLP widths of the transition, experts, vector decoders
    embedding_size: int = bounded(1024, ge=1)  # image encoder output before its expert head
    conv_depth: int = bounded(32, ge=1)  # channels of the first conv layer (doubles per layer)
    # px, side of the camera and heightmap inputs inside the model (avg-pooled); a power of two
    image_size: int = bounded(64, ge=8)
    # how the image decoders double the side per layer: "subpixel" (3x3 conv + PixelShuffle,
    # a superset of PlaNet's layer, half the time on a CPU thread) or "transpose" (PlaNet's
    # ConvTranspose2d; model folders written before this setting existed)
    decoder_upsample: UpsampleKind = "subpixel"
    min_std: float = bounded(0.1, gt=0)  # floor of the prior's and the concat posterior's std
    # floor of each modality expert's std: below the prior's floor, so that one expert can
    # outweigh the prior (with equal floors a single modality holds at most half the precision)
    expert_min_std: float = bounded(0.01, gt=0)
    modalities: tuple[str, ...] = MODALITY_NAMES  # of MODALITY_NAMES
    fusion: Literal["poe", "concat"] = "poe"
    objective: Literal["elbo", "mvae", "newelbo"] = "newelbo"
    # KL: "free_nats" (PlaNet: max(KL, free_nats) per step) or "balance" (DreamerV2/3)
    kl_mode: Literal["free_nats", "balance"] = "free_nats"
    free_nats: float = bounded(3.0, ge=0)  # nats per step
    # weight of the prior-training side when kl_mode == "balance"
    kl_balance: float = bounded(0.8, ge=0, le=1)
    kl_scale: float = bounded(1.0, ge=0)  # beta
    # lambda_i of the reconstruction terms, per modality (a modality left out: weight 1)
    loss_weights: dict[str, float] = field(
        default_factory=lambda: {
            "linear_velocity": 1.0,
            "angular_velocity": 1.0,
            "accelerometer": 1.0,
            "lidar": 1.0,
            "camera": 1.0,
        }
    )
    # likelihood of the per-frame rotation quaternion: "kendall" (Kendall & Cipolla's loss with
    # a learned weight, below) or "gaussian" (the unit quaternion as a vector modality:
    # N(q; q_hat / |q_hat|, sigma^2 I) in units of the quaternion's RMS std, sigma learned or
    # optimal_obs_std's, so that the rotation's pull grows with its error as the linear
    # velocity's does; L1's stays constant)
    rotation_likelihood: Literal["kendall", "gaussian"] = "kendall"
    kendall_norm: int = bounded(1, ge=1)  # norm of the quaternion error (Kendall & Cipolla: L1)
    # initial Kendall log-weight s of the quaternion loss; its optimum is log E|q - q_hat|,
    # about -3 to -5 for 0.1 s rotations (a 0 start under-weights yaw for a whole short run)
    kendall_init: float = -4.0
    # reconstruction log-densities: "sum" over an observation's elements (PlaNet: one image is
    # worth its pixels) or "mean" (one image weighs like one vector)
    recon_reduction: Literal["sum", "mean"] = "sum"
    # vector likelihoods N(x; mu, sigma_i^2 I) with a learned per-modality sigma_i (a proper
    # log-density whose scale follows the residual), instead of unit variance
    learn_obs_std: bool = True
    obs_min_std: float = bounded(0.05, gt=0)  # floor of a learned sigma_i, normalised units
    # sigma_i of those vector likelihoods is the maximum-likelihood one of each batch, the RMS
    # of its scored residuals (detached; Rybkin et al. 2021, "calibrated decoders"), one per
    # term (one-step reconstruction, open loop) instead of a learned parameter: Adam moves a
    # learned log sigma about lr per step, so in a short run it stays near its start and the
    # velocity terms weigh too little against the KL (BENCHMARKS.md "Why the MRSSM loses to
    # `ridge` at 1 s"). The reconstruction's sigma is kept in obs_log_std (not trained) for
    # the predictor's observation noise. Needs learn_obs_std.
    optimal_obs_std: bool = False
    # vector modalities scaled by one std per modality (its components' RMS std), so that a
    # near-constant component (lateral, vertical velocity) does not weigh like the forward speed
    isotropic_vectors: bool = True
    # multi-step open-loop velocity term: from the posterior at every frame t of the window,
    # roll the prior with a_t..a_{t+K-1} and score the decoded velocities of t+1..t+K (what the
    # evaluator does at 1 s and 3 s); 0 disables it. Steps are frames (0.1 s).
    openloop_steps: int = bounded(30, ge=0)
    openloop_weight: float = bounded(1.0, ge=0)
    openloop_stride: int = bounded(4, ge=1)  # every k-th start frame of a window enters the term
    # the velocity decoders also read the action that entered the step, p(v_t | h_t, s_t,
    # a_{t-1}) (the command that drove the robot over (t-1, t]): h_t holds a_{t-1} already,
    # through the GRU; the direct input makes slip (velocity as a function of command and
    # state) a product the decoder can form
    decoder_action: bool = False
    # the velocity decoders output the residual of the command's kinematics: the decoded
    # linear velocity is (a_lin, 0, 0) plus the decoder's output and the rotation is
    # yaw(a_ang * dt) plus it (what `control` predicts, the residual learnt as `ridge` learns
    # it), with a_{t-1} the command that drove the robot over (t-1, t]
    command_residual: bool = False
    # newelbo only: the sub-sampled series' KL, KL(q(s_t | O) || p(s_t | s~_{t-1}, a_{t-1})),
    # also trains the full-set posterior q (True, the paper's estimator) or holds it fixed
    # (False: stop-gradient on q, so the term trains only the sub-sampled chain to predict the
    # most informed posterior, and q is not pulled toward what a subset can predict)
    sub_kl_posterior_grad: bool = True
    # poe only: each modality expert reads the belief beside its observation, q_i(s_t | h_t,
    # o^i_t) (as PlaNet's posterior and the concat baseline's read h_t), instead of the
    # paper's q_i(s_t | o^i_t); the fusion stays the product of the prior and the experts
    expert_belief: bool = False

    def validate(self, source: str = "model config") -> None:
        """The ranges and choices of the fields, the modality names and the rules across fields;
        a ``SettingsError`` naming ``source`` otherwise."""
        with reported(source):
            check(self, path="model")
            check_names(self.modalities, MODALITY_NAMES, "modality", "model.modalities")
            check_names(self.loss_weights, MODALITY_NAMES, "modality", "model.loss_weights")
            if self.fusion == "concat" and self.objective != "elbo":
                raise Invalid(
                    "model.fusion",
                    "fusion 'concat' needs all modalities: only objective 'elbo' fits, "
                    f"got objective {self.objective!r}",
                )
            if self.optimal_obs_std and not self.learn_obs_std:
                raise Invalid(
                    "model.optimal_obs_std",
                    "the batch's sigma_i replaces the learned one: needs model.learn_obs_std",
                )
            if self.image_size & (self.image_size - 1):
                raise Invalid("model.image_size", f"must be a power of two, got {self.image_size}")


@dataclass
class TrainConfig:
    """Optimisation settings. Units: steps are gradient steps; lengths are frames (0.1 s)."""

    steps: int = bounded(100_000, ge=0)
    batch_size: int = bounded(50, ge=1)  # windows per step
    seq_len: int = bounded(50, ge=1)  # frames per window
    lr: float = bounded(1e-3, gt=0)
    # learning rate over the run: "constant", or "cosine" (linear warm-up over warmup_steps,
    # then a cosine decay to lr_final_fraction * lr at the last step)
    lr_schedule: Literal["constant", "cosine"] = "constant"
    warmup_steps: int = bounded(0, ge=0)
    lr_final_fraction: float = bounded(0.05, ge=0, le=1)
    adam_eps: float = bounded(1e-4, gt=0)
    grad_clip: float = bounded(1000.0, gt=0)  # max global gradient norm (PlaNet)
    seed: int = 0
    log_every: int = bounded(50, ge=1)  # steps
    # the last fraction of every training trajectory is kept out of training and gives the
    # held-out batch of the diagnostics (open-loop velocity error at 1 s and 3 s in curves.csv)
    holdout_fraction: float = bounded(0.0, ge=0, lt=1)
    checkpoint_every: int = bounded(1000, ge=1)  # steps
    device: str = "auto"  # "auto": CUDA when present, CPU otherwise; or a torch device name
    threads: int = bounded(0, ge=0)  # torch CPU threads; 0 leaves torch's default

    def validate(self, source: str = "train config") -> None:
        """The ranges and choices of the fields; a ``SettingsError`` naming ``source``."""
        with reported(source):
            check(self, path="train")


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["model"]["modalities"] = list(self.model.modalities)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config.json") -> Config:
        """A ``Config`` from ``to_dict``'s data (a model folder's ``config.json``)."""
        model = dict(d.get("model") or {})
        # folders written before the setting existed were trained with transposed convolutions
        model.setdefault("decoder_upsample", "transpose")
        cfg = build(cls, {**d, "model": model}, source)
        cfg.model.validate(source)
        return cfg


#: The sections of a ``Config`` (the first part of a key path) and their schemas.
SECTIONS: dict[str, type] = {"model": ModelConfig, "train": TrainConfig}

#: The presets: what each value was chosen on is ``docs/presets.md``.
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
    # leave-one-trajectory-out studies on a 2-core machine (one fold's three learned models side
    # by side with --jobs 2, one thread each)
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
            # these weights keep the state from spending its nats on the images
            "loss_weights": {
                "linear_velocity": 100.0,
                "angular_velocity": 100.0,
                "accelerometer": 20.0,
            },
            "openloop_weight": 10.0,
            "sub_kl_posterior_grad": False,
            "command_residual": True,
        },
        "train": {
            "batch_size": 16,
            "seq_len": 50,
            "steps": 800,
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
#: The project's additions to the paper's objective and decoders in ``study``, each named by what
#: it adds and given as the model settings that take it out again: ``forestdata reproduce
#: --study additions`` trains ``study`` without each one alone on the test folds (issue 24 item 4)
ADDITIONS: dict[str, dict[str, Any]] = {
    # lambda_i = 1: the paper names the weights but gives no values
    "loss-weights": {"loss_weights": dict.fromkeys(MODALITY_NAMES, 1.0)},
    "open-loop-term": {"openloop_steps": 0},
    # the paper's gradient through the sub-sampled KL
    "sub-kl-stop-gradient": {"sub_kl_posterior_grad": True},
    # velocity decoders of the velocity itself
    "command-residual": {"command_residual": False},
}
#: What the ``faithful`` preset changes in ``study``: the paper's 64 x 64 images inside the model
#: and every one of the ``ADDITIONS`` taken out; docs/presets.md, "faithful"
FAITHFUL_CHANGES: dict[str, Any] = {
    "image_size": 64,
    **{k: v for settings in ADDITIONS.values() for k, v in settings.items()},
    "openloop_weight": 1.0,  # the default (no open-loop term to weigh)
}
# the study preset's sizes, steps and schedule, the paper's image size and objective: beside
# `study` on the same folds, it shows what the project's additions buy
PRESETS["faithful"] = {
    "model": {
        **PRESETS["study"]["model"],
        **FAITHFUL_CHANGES,
    },
    "train": dict(PRESETS["study"]["train"]),
}


def _qualified(key: str) -> str:
    """``key`` as ``section.field``: a bare field name gets the one section that has it."""
    if "." in key:
        return key
    owners = [s for s, schema in SECTIONS.items() if key in {f.name for f in fields(schema)}]
    if len(owners) != 1:
        known = [f.name for schema in SECTIONS.values() for f in fields(schema)]
        raise Invalid(
            None,
            f"unknown key {key!r}: no such field (or ambiguous); use model./train. "
            f"({hint(key, known)})",
            unknown=True,
        )
    return f"{owners[0]}.{key}"


def apply_overrides(cfg: Config, overrides: dict[str, Any], source: str = "--set") -> Config:
    """Apply ``{"model.belief_size": 100, "steps": 10, ...}`` to ``cfg`` in place.

    A key is ``section.field`` or a bare field name that exists in exactly one section; a
    mapping value (``model.loss_weights``) merges into the field's mapping. ``source`` names
    where the overrides come from in errors (``--set``, a file, a preset)."""
    with reported(source):
        qualified = {_qualified(k): v for k, v in overrides.items()}
    new = override_fields(cfg, qualified, source)
    cfg.model, cfg.train = new.model, new.train
    cfg.model.validate(source)
    cfg.train.validate(source)
    return cfg


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and k in SECTIONS:
            out.update(flatten(v, f"{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML or JSON override file: ``{model: {...}, train: {...}}`` or flat keys."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    data = load_mapping(path.read_text(), str(path), is_json=path.suffix not in (".yaml", ".yml"))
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
    apply_overrides(cfg, flatten(PRESETS[preset]), f"preset '{preset}'")
    apply_overrides(cfg, entry_overrides or {}, "the zoo entry's settings")
    if config_file is not None:
        apply_overrides(cfg, load_config_file(config_file), str(config_file))
    apply_overrides(cfg, overrides or {}, "--set")
    return cfg


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["model.belief_size=64", "steps=10"]`` -> dict (each value parsed as a YAML scalar, as
    in a file; its field converts it: ``train.lr=3e-4`` is a float)."""
    return parse_assignments(items)
