"""The run folder of a head-only training loop (localiser, region scorer): recipe, resumable state.

:class:`HeadRecipe` gives both loops' recipe dataclasses their reading, writing and common checks.

``output_dir/config.json`` holds the recipe; ``--resume`` is refused for another recipe or a
folder without ``state.pt``, and a fresh run is refused in a non-empty folder. ``state.pt`` holds
the head, the optimiser, the step and the wall time so far; writes are atomic.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Self

import torch

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_bytes, atomic_write_text


class HeadRecipe:
    """Mixin of a head-only recipe dataclass with ``data`` (dataset folders), ``steps`` and
    ``batch_size``: YAML/dict round trip and the checks every such recipe needs."""

    def to_dict(self) -> dict[str, Any]:
        from horyon.core.config import to_dict

        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "config") -> Self:
        from horyon.core.config import from_dict

        cfg = from_dict(cls, data, where)
        if not cfg.data:
            raise HoryonInputError(f"{where}: 'data' needs at least one training dataset folder")
        if cfg.steps < 1 or cfg.batch_size < 1:
            raise HoryonInputError(f"{where}: steps and batch_size must be ≥ 1")
        return cfg

    @classmethod
    def load(cls, path: str | Path | None, overrides: list[str] | None = None) -> Self:
        """Read a YAML recipe (defaults when ``path`` is None) and apply ``key=value`` overrides."""
        from horyon.train.config import read_recipe

        return cls.from_dict(*read_recipe(path, overrides))


def prepare_run_dir(out: Path, recipe: dict[str, Any], resume: bool) -> None:
    """Create ``out`` with ``config.json`` (a fresh run), or check that it continues ``recipe`` (``resume``)."""
    config_path = out / "config.json"
    if resume:
        if not (out / "state.pt").is_file():
            raise HoryonInputError(f"--resume: {out} holds no state.pt to continue from")
        if json.loads(config_path.read_text()) != json.loads(json.dumps(recipe)):
            raise HoryonInputError(f"--resume: {config_path} holds another recipe; start a new output_dir")
        return
    if out.exists() and any(out.iterdir()):
        raise HoryonInputError(f"output_dir {out} is not empty: choose a new one, or pass --resume to continue")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(config_path, json.dumps(recipe, indent=2) + "\n")


def save_state(out: Path, head: torch.nn.Module, optimizer: torch.optim.Optimizer, step: int, wall_s: float) -> None:
    buf = io.BytesIO()
    torch.save({"head": head.state_dict(), "optimizer": optimizer.state_dict(), "step": step, "wall_s": wall_s}, buf)
    atomic_write_bytes(out / "state.pt", buf.getvalue())


def load_state(out: Path, head: torch.nn.Module, optimizer: torch.optim.Optimizer) -> tuple[int, float]:
    """Load ``out/state.pt`` into ``head`` and ``optimizer``; returns (step, wall seconds so far)."""
    state = torch.load(out / "state.pt", map_location="cpu", weights_only=True)
    head.load_state_dict(state["head"])
    optimizer.load_state_dict(state["optimizer"])
    return int(state["step"]), float(state["wall_s"])
