"""The command-line form of :class:`~horyon.pipeline.config.PipelineConfig`, shared by every command that
runs a method (estimate, evaluate, benchmark, bench pipeline): shortcuts for the common keys,
``--set KEY=VALUE`` for all of them, and ``--device``; :func:`config_from_args` turns them into one
typed config."""

from __future__ import annotations

import argparse
import json
from typing import Any

from horyon.errors import HoryonInputError
from horyon.pipeline.registry import AUTO, CORRESPONDENCES, DEFAULT_METHOD, LOCALISERS, MASK_MODES


def add_method_arguments(
    parser: argparse.ArgumentParser | Any,
    crop_default: str,
    mask_default: str,
    extra_methods: tuple[str, ...] = (),
    method_default: str | None = DEFAULT_METHOD,
) -> None:
    """Add ``--method --crop --mask --checkpoint --localiser --detector --crop-size --set --device``."""
    methods = sorted(CORRESPONDENCES) + list(extra_methods)
    parser.add_argument("--method", default=method_default, choices=methods,
                        help=f"correspondence method (default {method_default})" if method_default else "correspondence method")
    crops = ([AUTO] if crop_default == AUTO else []) + sorted(LOCALISERS)
    auto_crop = ": 'box' when both views have a box or mask, else 'self', the offline localiser" if crop_default == AUTO else ""
    parser.add_argument("--crop", default=crop_default, choices=crops, help=f"localiser (default {crop_default}{auto_crop})")
    masks = ([AUTO] if mask_default == AUTO else []) + list(MASK_MODES)
    auto_mask = ": 'oracle' with masks given, else 'none'" if mask_default == AUTO else ""
    parser.add_argument("--mask", default=mask_default, choices=masks, help=f"mask filter (default {mask_default}{auto_mask})")
    parser.add_argument("--checkpoint", help="model checkpoint (method horyon; = --set correspondences.checkpoint=PATH)")
    parser.add_argument("--localiser", help="localiser checkpoint for --crop self (= --set localiser.checkpoint=PATH)")
    parser.add_argument("--detector", help="GroundingDINO folder or hub id for --crop gdino (= --set localiser.detector=...)")
    add_overrides_and_device(parser)


def add_overrides_and_device(parser: argparse.ArgumentParser | Any) -> None:
    """Add ``--crop-size``, ``--set KEY=VALUE`` (repeatable) and ``--device``."""
    parser.add_argument("--crop-size", type=int, help="crop side in pixels (= --set crop.size_px=N; default: the method's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="any pipeline option, e.g. registration.max_seeds=32 (repeatable; keys: horyon.pipeline.config)")
    parser.add_argument("--device", default="cpu", help="torch device of the learned stages (default cpu)")


def shortcut_overrides(args: argparse.Namespace) -> list[str]:
    """The ``key=value`` strings behind the shortcut flags, refused where the chosen stage has no such key."""
    out = []
    pairs = (
        ("checkpoint", "correspondences.checkpoint", "--method horyon", args.method == "horyon"),
        ("localiser", "localiser.checkpoint", "--crop self", args.crop in ("self", AUTO)),
        ("detector", "localiser.detector", "--crop gdino", args.crop == "gdino"),
        ("crop_size", "crop.size_px", "", True),
    )
    for attr, key, needs, ok in pairs:
        value = getattr(args, attr, None)
        if value is None:
            continue
        if not ok:
            raise HoryonInputError(f"--{attr.replace('_', '-')} is used with {needs}, not with --method {args.method} --crop {args.crop}")
        out.append(f"{key}={json.dumps(value if isinstance(value, int) else str(value))}")  # quoted: a path stays a string
    return out


def pipeline_overrides(args: argparse.Namespace) -> list[str]:
    """Every ``key=value`` of parsed method arguments (the shortcuts, then ``--set``), after checking ``--device``."""
    check_device(args.device)
    return shortcut_overrides(args) + list(args.overrides)


def config_from_args(args: argparse.Namespace):
    """The :class:`PipelineConfig` of parsed method arguments."""
    from horyon.pipeline.config import pipeline_config

    return pipeline_config(args.method, args.crop, args.mask, pipeline_overrides(args), args.device)


def check_device(device: str) -> None:
    """Refuse a torch device that does not exist or is not available in this install."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise HoryonInputError(f"--device {device!r}: not a torch device (cpu, cuda, cuda:1, mps): {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise HoryonInputError(f"--device {device}: this torch install has no CUDA device (use --device cpu)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise HoryonInputError(f"--device {device}: MPS is not available here (use --device cpu)")
