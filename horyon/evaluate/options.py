"""What ``horyon evaluate`` takes: :class:`EvalOptions`, with its checks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from horyon.data.prompts import PROMPT_TYPES
from horyon.errors import HoryonInputError


@dataclass
class EvalOptions:
    """Everything ``horyon evaluate`` takes. Exactly one of ``method`` / ``poses``.

    ``method``: a sanity method (``gt``, ``identity``) or a pipeline method. ``crop`` and ``mask``
    say which oracle hints it gets; a pipeline method runs the
    :class:`~horyon.pipeline.config.PipelineConfig` of those, ``overrides`` (``key=value``, as
    ``--set``) and ``device`` (:meth:`pipeline_config`).
    """

    dataset: Path
    pairs: Path
    out: Path
    method: str | None = None
    poses: Path | None = None
    split: str | None = None  # default: the format's test split ("test" for BOP)
    format: str = "bop"  # "bop" or "real275"
    models: str = "models_eval"
    crop: str = "oracle"
    mask: str = "oracle"
    overrides: list[str] = field(default_factory=list)
    device: str = "cpu"
    prompt_type: str = "standard"
    prompts: Path | None = None
    viz_pairs: int = 0
    shard: tuple[int, int] | None = None
    limit: int | None = None
    overwrite: bool = False
    progress: bool = True

    @property
    def runs_pipeline(self) -> bool:
        from horyon.pipeline.registry import CORRESPONDENCES

        return self.method in CORRESPONDENCES

    def pipeline_config(self) -> Any:
        """The :class:`~horyon.pipeline.config.PipelineConfig` a pipeline method runs."""
        from horyon.pipeline.config import pipeline_config

        return pipeline_config(self.method, self.crop, self.mask, self.overrides, self.device)


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` (0 ≤ i < n) → (i, n)."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise HoryonInputError(f"--shard must be i/n with integers 0 <= i < n, got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise HoryonInputError(f"--shard must be i/n with 0 <= i < n, got {text!r}")
    return i, n


def check_options(opts: EvalOptions) -> Any:
    """Refuse inconsistent options; returns the pipeline config a pipeline method runs (built once,
    so a bad ``--set`` fails before anything runs), else None."""
    if (opts.method is None) == (opts.poses is None):
        raise HoryonInputError("give exactly one of --method NAME or --poses predictions.csv")
    from horyon.pipeline.registry import LOCALISERS, MASK_MODES

    if opts.crop not in LOCALISERS:
        raise HoryonInputError(f"--crop must be one of {sorted(LOCALISERS)}, got {opts.crop!r}")
    if opts.mask not in MASK_MODES:
        raise HoryonInputError(f"--mask must be one of {list(MASK_MODES)}, got {opts.mask!r}")
    if not opts.runs_pipeline and opts.overrides:
        raise HoryonInputError(f"--set configures a pipeline method, not {opts.method or '--poses'}")
    if opts.prompt_type not in PROMPT_TYPES:
        raise HoryonInputError(f"--prompt-type must be one of {list(PROMPT_TYPES)}, got {opts.prompt_type!r}")
    if opts.limit is not None and opts.limit < 1:
        raise HoryonInputError(f"--limit must be >= 1, got {opts.limit}")
    if opts.viz_pairs < 0:
        raise HoryonInputError(f"--viz-pairs must be >= 0, got {opts.viz_pairs}")
    return opts.pipeline_config() if opts.runs_pipeline else None
