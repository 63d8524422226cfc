"""Training recipe: a YAML file of nested sections, overridable with ``key=value`` pairs.

Sections (every key has a default; see ``configs/lite.yaml`` for a documented recipe):

- ``model``: :class:`horyon.model.config.HoryonConfig` fields (``family``, ``crop_size``, ...);
- ``loss``: :class:`horyon.model.config.LossConfig` fields (``tau_px`` is in feature-grid pixels);
- ``data``: :class:`DataConfig`; ``augment``: :class:`AugmentConfig`; ``cache``: :class:`CacheConfig`;
- ``optim``: :class:`OptimConfig`; ``trainer``: :class:`TrainerConfig` (Lightning's own flags);
- top level: ``seed``, ``output_dir``.

Overrides use dotted keys and YAML values: ``optim.lr=3e-4 trainer.devices=4 data.prompt_variants=[standard]``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from horyon.data.prompts import PROMPT_FIELDS
from horyon.core.config import from_dict, merge, parse_overrides, partial_dict, read_yaml
from horyon.errors import HoryonInputError

PROMPT_VARIANTS = PROMPT_FIELDS  # the prompt types, and the bare name


@dataclass
class DataConfig:
    """Where training pairs come from.

    ``root`` is a BOP-format dataset (``horyon synth`` writes one; so do BOP ``train_pbr`` sets) with a
    ``prompts.json``; ``pairs`` a pair-list CSV (``pair_id,scene_a,im_a,inst_a,scene_q,im_q,inst_q,obj_id``);
    when empty, the first ``num_pairs`` of ``ROOT/pairs.csv`` (written by ``horyon synth``; a warning says when it
    lists more) are used, or,
    without one, ``num_pairs`` pairs are drawn with :mod:`horyon.data.pairs` (seeded). The pairs used are
    saved in the output directory. ``val_fraction`` of the pairs (or ``val_pairs`` when given) are held out for validation;
    ``val_on_train`` validates on the training pairs themselves (the overfitting check).

    ``rename``: the share of training samples whose ``standard`` or ``generic`` prompt names an
    unrelated noun instead of the object (``"pink plastic mug"`` → ``"pink plastic goldfish"``), one of
    ``rename_choices`` nouns fixed per object (:func:`horyon.train.data.renamed_prompts`, so that the
    encoder cache can hold them) from the training half of
    :func:`horyon.train.localiser_data.rename_vocabulary`. The synthetic objects have a dozen names
    and a user's have any. Off in the shipped recipe (measured in docs/MODEL_CARD.md).
    """

    root: str = ""
    split: str = "train"
    pairs: str = ""
    num_pairs: int = 2000
    val_pairs: str = ""
    val_fraction: float = 0.05
    val_on_train: bool = False
    max_val_pairs: int = 64
    prompt_variants: list[str] = field(default_factory=lambda: ["standard", "generic", "no_name"])
    val_prompt_variant: str = "standard"
    crop_margin: float = 1.1
    min_visib_fract: float = 0.3
    min_matches: int = 50
    match_radius_m: float = 0.005
    num_workers: int = 0
    rename: float = 0.0
    rename_choices: int = 8


@dataclass
class AugmentConfig:
    """Flips (matches updated), colour jitter (factors drawn uniformly in ``[1-x, 1+x]``, hue in ``[-h, h]``)
    and camera degradation: Gaussian blur with σ uniform in ``[0, blur_sigma_px]`` source-image pixels, then
    Gaussian noise with std uniform in ``[0, noise_std]`` (both off by default).

    ``camera_look``: the share of augmented views first shown under a random camera look
    (:func:`horyon.synth.camera_look.apply_camera_look`: darker, duller, colour-cast, as real RGB-D
    cameras are; its blur drawn in source-image pixels); 0 = off.

    ``flip_mode``: ``"pair"`` flips both views the same way (a mirrored world, physically consistent),
    ``"independent"`` draws a flip per view.
    """

    hflip_p: float = 0.5
    vflip_p: float = 0.5
    flip_mode: str = "pair"
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.05
    blur_sigma_px: float = 0.0  # max σ of a Gaussian blur, source-image pixels (0 = off)
    noise_std: float = 0.0  # max std of additive Gaussian noise, intensity in [0, 1] (0 = off)
    camera_look: float = 0.0  # share of augmented views under a random camera look (0 = off)

    @property
    def degrades(self) -> bool:
        """Whether camera degradation is on."""
        return self.blur_sigma_px > 0 or self.noise_std > 0


@dataclass
class CacheConfig:
    """Frozen-encoder output cache (CPU training): ``copies`` colour-jittered versions per view (copy 0 is
    unjittered); flips are applied to the cached maps at load time."""

    enabled: bool = False
    dir: str = ""
    copies: int = 3
    views_per_shard: int = 32
    batch_size: int = 16


@dataclass
class OptimConfig:
    """Adam + cosine schedule from ``lr`` to ``lr_min`` over the whole run (per optimiser step); optionally an
    exponential moving average of the weights (``ema_decay``), which is what validation sees and export writes."""

    lr: float = 1e-4
    weight_decay: float = 5e-4
    lr_min: float = 1e-5
    batch_size: int = 8
    max_epochs: int = 20
    max_steps: int = -1  # > 0 overrides max_epochs
    ema_decay: float = 0.0  # > 0: ship (and validate) an exponential moving average of the head's weights
    ema_start_step: int = 0  # first step averaged (the EMA starts as a copy of the weights there)


@dataclass
class TrainerConfig:
    """Lightning ``Trainer`` flags. Multi-GPU: ``accelerator=gpu devices=4 strategy=ddp``; multi-node: add
    ``num_nodes=N`` and launch one process per node (torchrun or SLURM, see docs/TRAINING.md)."""

    accelerator: str = "auto"
    devices: Any = 1
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    log_every_n_steps: int = 10
    val_every_n_steps: int = 0  # 0 = once per epoch
    checkpoint_every_n_steps: int = 0  # 0 = once per epoch
    gradient_clip_val: float = 0.0
    progress_bar: bool = True


@dataclass
class TrainConfig:
    model: dict = field(default_factory=dict)
    loss: dict = field(default_factory=dict)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    cache: CacheConfig = field(default_factory=CacheConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    seed: int = 0
    output_dir: str = "runs/horyon"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> "TrainConfig":
        """The recipe from a mapping (:func:`horyon.core.config.from_dict`); ``model`` and ``loss`` stay
        the given keys only, each type-checked against :class:`HoryonConfig` / :class:`LossConfig`."""
        from horyon.model.config import HoryonConfig, LossConfig

        cfg = from_dict(cls, data, where)
        cfg.model = partial_dict(HoryonConfig, cfg.model, where, "model.")
        cfg.loss = partial_dict(LossConfig, cfg.loss, where, "loss.")
        cfg.validate(where)
        return cfg

    def validate(self, where: str = "config") -> None:
        bad = [v for v in self.data.prompt_variants if v not in PROMPT_VARIANTS]
        if bad or not self.data.prompt_variants:
            raise HoryonInputError(f"{where}: data.prompt_variants must be a non-empty subset of {PROMPT_VARIANTS}, got {self.data.prompt_variants}")
        if self.data.val_prompt_variant not in PROMPT_VARIANTS:
            raise HoryonInputError(f"{where}: data.val_prompt_variant must be one of {PROMPT_VARIANTS}")
        if not 0.0 <= self.data.rename <= 1.0:
            raise HoryonInputError(f"{where}: data.rename must be a share in [0, 1], got {self.data.rename}")
        if not isinstance(self.data.rename_choices, int) or self.data.rename_choices < 1:
            raise HoryonInputError(f"{where}: data.rename_choices must be a positive integer, got {self.data.rename_choices!r}")
        if self.augment.flip_mode not in ("pair", "independent"):
            raise HoryonInputError(f"{where}: augment.flip_mode must be 'pair' or 'independent', got {self.augment.flip_mode!r}")
        for name in ("hflip_p", "vflip_p", "camera_look"):
            p = getattr(self.augment, name)
            if not 0.0 <= p <= 1.0:
                raise HoryonInputError(f"{where}: augment.{name} must be in [0, 1], got {p}")
        for name in ("brightness", "contrast", "saturation"):
            if not 0.0 <= getattr(self.augment, name) < 1.0:
                raise HoryonInputError(f"{where}: augment.{name} must be in [0, 1)")
        if not 0.0 <= self.augment.hue <= 0.5:
            raise HoryonInputError(f"{where}: augment.hue must be in [0, 0.5]")
        if not 0.0 <= self.augment.blur_sigma_px <= 10.0 or not 0.0 <= self.augment.noise_std <= 0.5:
            raise HoryonInputError(f"{where}: augment.blur_sigma_px must be in [0, 10] px and augment.noise_std in [0, 0.5]")
        if self.optim.batch_size < 1 or self.cache.copies < 1:
            raise HoryonInputError(f"{where}: optim.batch_size and cache.copies must be >= 1")
        if not 0.0 <= self.optim.ema_decay < 1.0 or self.optim.ema_start_step < 0:
            raise HoryonInputError(f"{where}: optim.ema_decay must be in [0, 1) and optim.ema_start_step >= 0")
        if self.optim.max_steps <= 0 and self.optim.max_epochs <= 0:
            raise HoryonInputError(f"{where}: set optim.max_epochs or optim.max_steps > 0")
        if not 0.0 <= self.data.val_fraction < 1.0:
            raise HoryonInputError(f"{where}: data.val_fraction must be in [0, 1)")


def read_recipe(path: str | Path | None, overrides: list[str] | None = None) -> tuple[dict, str]:
    """(mapping, name for messages) of a YAML recipe (empty when ``path`` is None) with ``key=value``
    overrides applied."""
    data = read_yaml(path) if path is not None else {}
    where = str(path) if path is not None else "config"
    return merge(data, parse_overrides(overrides or [])), where


def load_train_config(path: str | Path | None, overrides: list[str] | None = None) -> TrainConfig:
    """Read a YAML recipe (or start from defaults when ``path`` is None) and apply ``key=value`` overrides."""
    return TrainConfig.from_dict(*read_recipe(path, overrides))
