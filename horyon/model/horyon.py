"""The Horyon network: frozen encoder → fusion φTV → decoder φD → (L2-normalised features F, mask logits M)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_bytes
from horyon.model.config import HoryonConfig
from horyon.model.decoder import Decoder
from horyon.model.encoders import build_encoder
from horyon.model.encoders.base import EncoderOutput
from horyon.model.fusion import Fusion

CHECKPOINT_FORMAT = "horyon-head-v1"


@dataclass
class HoryonOutput:
    features: torch.Tensor  # (B, D, S/2, S/2), unit L2 norm along D
    mask_logits: torch.Tensor  # (B, 1, S/2, S/2)


class HoryonHead(nn.Module):
    """The trainable part: fusion + decoder + mask head, built for an encoder's channels.

    With ``config.mask_decoder_channels`` set (default) the mask comes from its own light decoder
    on the fused map and skips; with None, from a 3×3 conv on the raw features (the paper's
    figure). Why the default differs: in our overfit check (4 lmo-s2 pairs, Adam) the shared
    head let the Dice loss inflate one "objectness" direction of F, the normalised features of
    an object collapsed onto it (ℓP → 0, ℓN → μN, where d = ½(1 − cos) has no gradient left)
    and match precision stayed at chance; with a separate mask decoder it rose at once.
    """

    def __init__(self, config: HoryonConfig, channels: tuple[int, int, int, int], text_dim: int) -> None:
        super().__init__()
        c16, c8, c4, c2 = channels
        self.fusion = Fusion(c16, text_dim, config.fusion_dim, config.fusion_layers, config.fusion_heads, config.fusion_ffn_dim, config.dropout)
        skips = (c8, c4, c2)
        self.decoder = Decoder(config.fusion_dim, skips, config.decoder_channels, config.feature_dim, config.norm_groups)
        if config.mask_decoder_channels is None:
            self.mask_head = nn.Conv2d(config.feature_dim, 1, 3, padding=1)
        else:
            self.mask_head = Decoder(config.fusion_dim, skips, config.mask_decoder_channels, 1, config.norm_groups)
        self.shared_mask = config.mask_decoder_channels is None

    def forward(self, enc: EncoderOutput) -> HoryonOutput:
        fused = self.fusion(enc.fusion_map, enc.text, enc.text_mask)
        features = self.decoder(fused, enc.skips)
        mask_logits = self.mask_head(features) if self.shared_mask else self.mask_head(fused, enc.skips)
        return HoryonOutput(F.normalize(features, dim=1), mask_logits)


class HoryonModel(nn.Module):
    """``forward(images (B, 3, S, S) RGB in [0, 1], prompts) = decode(encode(images, prompts))``.

    ``encoder`` is frozen (always eval, no gradients); ``head`` holds every trainable parameter.
    """

    def __init__(self, config: HoryonConfig, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        self.encoder = encoder if encoder is not None else build_encoder(config)
        self.head = HoryonHead(config, tuple(self.encoder.channels), int(self.encoder.text_dim))

    @property
    def device(self) -> torch.device:
        return next(self.head.parameters()).device

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.head.parameters() if p.requires_grad]

    @torch.no_grad()
    def encode(self, images: torch.Tensor, prompts: list[str]) -> EncoderOutput:
        return self.encoder(images.to(self.device), list(prompts))

    def decode(self, enc: EncoderOutput) -> HoryonOutput:
        return self.head(enc)

    def forward(self, images: torch.Tensor, prompts: list[str]) -> HoryonOutput:
        return self.decode(self.encode(images, prompts))

    def save(self, path: str | Path, overwrite: bool = False, metadata: dict[str, str] | None = None) -> Path:
        """Write the head's weights as safetensors with the config (JSON) in the metadata; atomic.

        Refuses to replace an existing file unless ``overwrite``. ``metadata`` adds string entries
        (e.g. training step).
        """
        meta = {"format": CHECKPOINT_FORMAT, "horyon_config": json.dumps(self.config.to_dict())}
        return write_head(path, self.head, {**meta, **(metadata or {})}, overwrite)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu", encoder: nn.Module | None = None) -> "HoryonModel":
        """Rebuild a model from :meth:`save`'s file (safetensors: data only, no code runs).

        The frozen encoder comes from its packages (or ``encoder``, e.g. to share one).
        """
        config, state, _ = read_checkpoint(path)
        return load_head_state(cls(config, encoder=encoder), state, path, "checkpoint").to(device).eval()


def load_head_state(model: nn.Module, state: dict[str, torch.Tensor], path: str | Path, what: str) -> nn.Module:
    """``model`` with its ``head`` loaded strictly from ``state``; a mismatch names ``what`` and ``path``."""
    try:
        model.head.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise HoryonInputError(f"{what} {path} does not match its config: {exc}") from exc
    return model


def write_head(path: str | Path, head: nn.Module, metadata: dict, overwrite: bool = False) -> Path:
    """A module's weights as safetensors with string ``metadata``; atomic, refuses to replace a file
    unless ``overwrite``."""
    from safetensors.torch import save

    path = Path(path)
    if path.exists() and not overwrite:
        raise HoryonInputError(f"checkpoint {path} exists; pass overwrite=True to replace it")
    state = {k: v.detach().contiguous().cpu() for k, v in head.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, save(state, metadata={str(k): str(v) for k, v in metadata.items()}))
    return path


def read_head(path: str | Path, weights: bool = True) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(state dict, metadata) of a safetensors file written by :func:`write_head` (only the metadata,
    and an empty state, when ``weights`` is False); no code runs."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    path = Path(path)
    if not path.is_file():
        raise HoryonInputError(f"checkpoint {path} does not exist")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        return (load_file(str(path)) if weights else {}), meta
    except (SafetensorError, OSError, ValueError) as exc:
        raise HoryonInputError(f"checkpoint {path} is not a safetensors file: {exc}") from exc


def read_checkpoint(path: str | Path) -> tuple[HoryonConfig, dict[str, torch.Tensor], dict[str, str]]:
    """(config, head state dict, metadata) of a Horyon safetensors checkpoint."""
    state, meta = read_head(path)
    if meta.get("format") != CHECKPOINT_FORMAT or "horyon_config" not in meta:
        raise HoryonInputError(f"checkpoint {path} is not a Horyon head checkpoint (format {meta.get('format')!r})")
    return HoryonConfig.from_dict(json.loads(meta["horyon_config"])), state, meta
