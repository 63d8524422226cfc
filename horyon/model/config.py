"""Configs of the Horyon model and its training loss (saved inside every checkpoint)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from horyon.core.config import from_dict, to_dict
from horyon.errors import HoryonInputError

FAMILIES = ("lite", "gdino")


@dataclass
class HoryonConfig:
    """Architecture of the Horyon model.

    ``crop_size`` S is the square crop side in pixels; the features F and mask logits are at
    S/2 × S/2 (the paper: S = 384 → 192²). Fusion runs at stride 16 on ``fusion_dim`` channels.
    ``decoder_channels`` are the widths of the three upsampling stages (strides 8, 4, 2);
    ``feature_dim`` is D of F. ``mask_decoder_channels`` are the widths of the separate mask
    decoder (None = the paper's 3×3 conv on F; see :class:`~horyon.model.horyon.HoryonHead`
    for why it is separate by default). ``gdino_name_or_path`` is a local folder or hub id of a
    GroundingDINO checkpoint (family ``gdino``); ``gdino_config`` a dict of
    ``GroundingDinoConfig`` kwargs for randomly initialised (test) models.
    """

    family: str = "lite"
    crop_size: int = 192
    feature_dim: int = 32
    fusion_dim: int = 128
    fusion_layers: int = 3
    fusion_heads: int = 4
    fusion_ffn_dim: int = 256
    decoder_channels: tuple[int, int, int] = (128, 64, 32)
    mask_decoder_channels: tuple[int, int, int] | None = (32, 16, 16)
    norm_groups: int = 8
    dropout: float = 0.0
    use_xfeat_skip: bool = False
    gdino_name_or_path: str | None = None
    gdino_config: dict[str, Any] | None = None
    max_text_tokens: int = 32

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise HoryonInputError(f"HoryonConfig.family must be one of {FAMILIES}, got {self.family!r}")
        if self.crop_size <= 0 or self.crop_size % 32:
            raise HoryonInputError(f"HoryonConfig.crop_size must be a positive multiple of 32, got {self.crop_size}")
        if self.fusion_dim % self.fusion_heads:
            raise HoryonInputError(
                f"HoryonConfig.fusion_dim ({self.fusion_dim}) must be divisible by fusion_heads ({self.fusion_heads})"
            )
        if len(self.decoder_channels) != 3:
            raise HoryonInputError(f"HoryonConfig.decoder_channels needs 3 widths, got {self.decoder_channels}")
        if self.mask_decoder_channels is not None:
            if len(self.mask_decoder_channels) != 3:
                raise HoryonInputError(f"HoryonConfig.mask_decoder_channels needs 3 widths or None, got {self.mask_decoder_channels}")
            self.mask_decoder_channels = tuple(int(c) for c in self.mask_decoder_channels)
        for name in ("decoder_channels", "mask_decoder_channels"):
            widths = getattr(self, name) or ()
            if any(c % self.norm_groups for c in widths):
                raise HoryonInputError(f"HoryonConfig.{name} {widths} must be divisible by norm_groups ({self.norm_groups})")
        if self.use_xfeat_skip and self.family != "lite":
            raise HoryonInputError("HoryonConfig.use_xfeat_skip is only available for family 'lite'")
        self.decoder_channels = tuple(int(c) for c in self.decoder_channels)

    @property
    def feature_size(self) -> int:
        """Side h = w of the feature map F (stride 2)."""
        return self.crop_size // 2

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "HoryonConfig":
        return from_dict(cls, data, "HoryonConfig")


@dataclass
class LossConfig:
    """ℓ = ℓM + λP ℓP + λN ℓN (the paper, Sec. 3 "Optimisation").

    ``tau_px`` is the hardest-negative exclusion radius in feature pixels of a
    ``tau_reference_size``² feature map; it scales linearly with the actual feature size
    (20 px at 192² → 10 px at 96²). ``neg_pool`` random pixels per image are the candidate
    negatives; at most ``max_matches`` GT matches per pair enter the loss.
    """

    lambda_pos: float = 0.5
    lambda_neg: float = 0.5
    mu_pos: float = 0.2
    mu_neg: float = 0.9
    tau_px: float = 20.0
    tau_reference_size: int = 192
    neg_pool: int = 2000
    max_matches: int = 2000
    dice_smooth: float = 1.0

    def tau_at(self, feature_size: int) -> float:
        """Exclusion radius in pixels of a ``feature_size``² feature map."""
        return self.tau_px * feature_size / self.tau_reference_size

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LossConfig":
        return from_dict(cls, data, "LossConfig")
