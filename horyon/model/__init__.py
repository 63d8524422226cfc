"""The Horyon model: encode (frozen vision + text encoders) → fuse (φTV) → decode (φD) → features + mask."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from horyon.model.config import HoryonConfig, LossConfig
from horyon.model.horyon import HoryonHead, HoryonModel, HoryonOutput, read_checkpoint

__all__ = ["HoryonConfig", "LossConfig", "HoryonHead", "HoryonModel", "HoryonOutput", "read_checkpoint", "load_model"]

_LOADED: dict[tuple[str, float, str], Any] = {}


def load_model(checkpoint: str | Path, device: str = "cpu") -> HoryonModel:
    """``HoryonModel.load`` once per (checkpoint file, modification time, device) in this process,
    so the matching stage and self-localisation share one model."""
    import torch

    from horyon.errors import HoryonInputError

    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise HoryonInputError(f"Horyon checkpoint not found: {checkpoint}")
    key = (str(path.resolve()), path.stat().st_mtime, str(torch.device(device)))
    if key not in _LOADED:
        _LOADED[key] = HoryonModel.load(path, device=device).eval()
    return _LOADED[key]
