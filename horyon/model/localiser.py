"""The whole-image localiser: a text-conditioned heat map of the prompted object, at stride 4.

It shares the frozen offline encoders of the ``lite`` family (EfficientNet-Lite0 to stride 16,
MiniLM-L6 token features) and trains a small head of its own:

1. colour cues: the image's mean colour per stride-16 cell and, per cell at strides 16, 8 and 4,
   the share of pixels of each basic colour name (:func:`horyon.synth.colors.pixel_colour_names`,
   the namer that wrote the synthetic prompts' colour words). Colour words carry most of a
   prompt's evidence, and ImageNet features keep little of it; naming the pixels the way the
   prompts were named lets the text match colours on real images as on synthetic ones;
2. the stride-16 map with its cues is fused with the prompt's tokens by
   :class:`~horyon.model.fusion.Fusion`;
3. two :class:`~horyon.model.decoder.DecoderStage` (skips with their cues at strides 8 and 4),
   each modulated by the prompt (FiLM from the mean token), bring it to stride 4;
4. a 1×1 conv gives the heat-map logits. Where the prompted object is absent every logit should
   be low: the peak probability is the localiser's confidence.

Input: the whole image, longer side resized to ``image_size`` and zero-padded to a square
(:func:`~horyon.geometry.crop.full_crop`). Output: logits (B, 1, S/4, S/4).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from horyon.errors import HoryonInputError
from horyon.model.decoder import DecoderStage
from horyon.model.encoders.base import EncoderOutput
from horyon.model.fusion import Fusion
from horyon.synth.colors import COLOUR_NAMES, pixel_colour_names

CHECKPOINT_FORMAT = "horyon-localiser-v2"


@dataclass
class LocaliserConfig:
    """Architecture of the localiser. ``image_size`` S: the padded square input side in pixels
    (a multiple of 32); the heat map is S/4 × S/4."""

    image_size: int = 320
    fusion_dim: int = 96
    fusion_layers: int = 2
    fusion_heads: int = 4
    fusion_ffn_dim: int = 192
    decoder_channels: tuple[int, int] = (64, 32)
    norm_groups: int = 8
    max_text_tokens: int = 32

    def __post_init__(self) -> None:
        if self.image_size <= 0 or self.image_size % 32:
            raise HoryonInputError(f"LocaliserConfig.image_size must be a positive multiple of 32, got {self.image_size}")
        if self.fusion_dim % self.fusion_heads or self.fusion_dim % 4:
            raise HoryonInputError(f"LocaliserConfig.fusion_dim {self.fusion_dim} must be divisible by 4 and by fusion_heads")
        self.decoder_channels = tuple(int(c) for c in self.decoder_channels)
        if len(self.decoder_channels) != 2 or any(c % self.norm_groups for c in self.decoder_channels):
            raise HoryonInputError(
                f"LocaliserConfig.decoder_channels needs 2 widths divisible by norm_groups, got {self.decoder_channels}"
            )

    @property
    def heat_size(self) -> int:
        return self.image_size // 4

    def to_dict(self) -> dict[str, Any]:
        from horyon.core.config import to_dict

        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LocaliserConfig":
        from horyon.core.config import from_dict

        return from_dict(cls, data, "LocaliserConfig")


@dataclass
class LocaliserOutput:
    mask_logits: torch.Tensor  # (B, 1, S/4, S/4): heat-map logits (named as HoryonOutput's, for the localise stage)


class LocaliserHead(nn.Module):
    """The trainable part. ``forward(enc, cues)``: ``enc`` from the lite encoder (skips at strides
    8 and 4 are used), ``cues`` = :func:`colour_cues` of the images ([stride 16, 8, 4])."""

    def __init__(self, config: LocaliserConfig, channels: tuple[int, int, int], text_dim: int) -> None:
        super().__init__()
        c16, c8, c4 = channels
        d, n = config.fusion_dim, len(COLOUR_NAMES)
        self.fusion = Fusion(c16 + 3 + n, text_dim, d, config.fusion_layers, config.fusion_heads, config.fusion_ffn_dim)
        w8, w4 = config.decoder_channels
        self.stages = nn.ModuleList([DecoderStage(d, c8 + n, w8, config.norm_groups), DecoderStage(w8, c4 + n, w4, config.norm_groups)])
        self.film = nn.ModuleList([nn.Linear(text_dim, 2 * w8), nn.Linear(text_dim, 2 * w4)])
        for film in self.film:
            nn.init.zeros_(film.weight)
            nn.init.zeros_(film.bias)
        self.out = nn.Conv2d(w4, 1, 1)

    def forward(self, enc: EncoderOutput, cues: list[torch.Tensor]) -> torch.Tensor:
        fused = self.fusion(torch.cat([enc.fusion_map, cues[0]], dim=1), enc.text, enc.text_mask)
        m = enc.text_mask.to(enc.text.dtype)[..., None]
        sentence = (enc.text * m).sum(1) / m.sum(1).clamp_min(1.0)
        x = fused
        for stage, film, skip, cue in zip(self.stages, self.film, enc.skips[:2], cues[1:]):
            x = stage(x, torch.cat([skip, cue], dim=1))
            gamma, beta = film(sentence).chunk(2, dim=1)
            x = x * (1.0 + gamma[..., None, None]) + beta[..., None, None]
        return self.out(x)


def colour_cues(images: torch.Tensor) -> list[torch.Tensor]:
    """(B, 3, S, S) RGB in [0, 1] → [(B, 3 + n, S/16, S/16), (B, n, S/8, S/8), (B, n, S/4, S/4)]:
    mean colour (centred on 0) and the share of each of the n colour names per cell."""
    b, _, h, w = images.shape
    pixels = (images.permute(0, 2, 3, 1).reshape(-1, 3).clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
    names = torch.from_numpy(pixel_colour_names(pixels)).to(images.device).reshape(b, h, w)
    onehot = F.one_hot(names, len(COLOUR_NAMES)).permute(0, 3, 1, 2).to(images.dtype)
    return [
        torch.cat([F.avg_pool2d(images, 16) - 0.5, F.avg_pool2d(onehot, 16)], dim=1),
        F.avg_pool2d(onehot, 8),
        F.avg_pool2d(onehot, 4),
    ]


class LocaliserModel(nn.Module):
    """``forward(images (B, 3, S, S) RGB in [0, 1], prompts) -> LocaliserOutput``; the encoder is frozen."""

    def __init__(self, config: LocaliserConfig, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        if encoder is None:
            from horyon.model.config import HoryonConfig
            from horyon.model.encoders import build_encoder

            encoder = build_encoder(HoryonConfig(family="lite", crop_size=config.image_size, max_text_tokens=config.max_text_tokens))
        if getattr(encoder, "xfeat", None) is not None:
            raise HoryonInputError("the localiser uses the lite encoder without the XFeat skip")
        self.encoder = encoder
        c16, c8, c4, _ = tuple(encoder.channels)
        self.head = LocaliserHead(config, (c16, c8, c4), int(encoder.text_dim))

    @property
    def device(self) -> torch.device:
        return next(self.head.parameters()).device

    @torch.no_grad()
    def encode(self, images: torch.Tensor, prompts: list[str]) -> EncoderOutput:
        return self.encoder(images.to(self.device), list(prompts))

    def forward(self, images: torch.Tensor, prompts: list[str]) -> LocaliserOutput:
        images = images.to(self.device)
        return LocaliserOutput(self.head(self.encode(images, prompts), colour_cues(images)))

    def save(self, path: str | Path, overwrite: bool = False, metadata: dict[str, str] | None = None) -> Path:
        """The head's weights as safetensors, the config (JSON) in the metadata; atomic, no silent overwrite."""
        from horyon.model.horyon import write_head

        meta = {"format": CHECKPOINT_FORMAT, "localiser_config": json.dumps(self.config.to_dict())}
        return write_head(path, self.head, {**meta, **(metadata or {})}, overwrite)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu", encoder: nn.Module | None = None) -> "LocaliserModel":
        from horyon.model.horyon import load_head_state

        config, state, _ = read_localiser_checkpoint(path)
        return load_head_state(cls(config, encoder=encoder), state, path, "localiser checkpoint").to(device).eval()


def checkpoint_format(path: str | Path) -> str | None:
    """The ``format`` entry of a safetensors checkpoint's metadata (None when it has none)."""
    from horyon.model.horyon import read_head

    return read_head(path, weights=False)[1].get("format")


def read_localiser_checkpoint(path: str | Path) -> tuple[LocaliserConfig, dict[str, torch.Tensor], dict[str, str]]:
    """(config, head state dict, metadata) of a localiser checkpoint."""
    from horyon.model.horyon import read_head

    state, meta = read_head(path)
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise HoryonInputError(f"{path} is not a horyon localiser checkpoint (format {meta.get('format')!r})")
    return LocaliserConfig.from_dict(json.loads(meta["localiser_config"])), state, meta
