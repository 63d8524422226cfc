"""The pose pipeline (localise → crop → correspond → mask filter → lift → register) and its entry points."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from horyon.errors import HoryonInputError
from horyon.geometry.crop import box_from_mask
from horyon.pipeline.api import PoseEstimate, PoseMethod, ViewHint
from horyon.pipeline.config import PipelineConfig
from horyon.pipeline.pipeline import PosePipeline
from horyon.pipeline.registry import (
    CORRESPONDENCES,
    DEFAULT_METHOD,
    LOCALISERS,
    make_correspondences,
    register_correspondences,
    register_localiser,
)
from horyon.scene import RGBDFrame

__all__ = [
    "PipelineConfig",
    "PoseEstimate",
    "PoseMethod",
    "PosePipeline",
    "ViewHint",
    "available_crops",
    "available_methods",
    "build_method",
    "default_crop",
    "estimate_pose",
    "register_correspondences",
    "register_localiser",
]

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(PipelineConfig)} - {"correspondences", "crop", "mask"}


def available_methods() -> list[str]:
    """Names accepted by :func:`build_method` (a method whose module is missing fails when built)."""
    return sorted(CORRESPONDENCES)


def available_crops() -> list[str]:
    """Crop (localiser) names accepted by :func:`build_method`."""
    return sorted(LOCALISERS)


def build_method(name: str, crop: str = "oracle", mask: str = "oracle", **options: Any) -> PosePipeline:
    """Assemble a pose method by name.

    Args:
        name: correspondence stage ("sift", "xfeat", "horyon", ...; see :func:`available_methods`).
        crop: localiser ("oracle", "box", "none", "gdino", "self").
        mask: "oracle", "predicted" or "none".
        **options: :class:`PipelineConfig` fields (``crop_size_px``, ``crop_margin``, ``registration``,
            ``inlier_threshold_m``, ``min_matches``, ``localiser_options``, ...); every other keyword goes
            to the correspondence stage (e.g. ``matcher="lighterglue"`` for xfeat, ``ratio`` for sift,
            ``checkpoint``/``device`` for horyon). A stage with a ``crop_size_px`` (or ``crop_size``)
            attribute sets the default crop size.
    """
    cfg_kwargs = {k: v for k, v in options.items() if k in _CONFIG_FIELDS}
    stage_kwargs = {k: v for k, v in options.items() if k not in _CONFIG_FIELDS}
    stage = make_correspondences(name, **stage_kwargs)
    preferred = getattr(stage, "crop_size_px", None) or getattr(stage, "crop_size", None)
    if "crop_size_px" not in cfg_kwargs and preferred:
        cfg_kwargs["crop_size_px"] = int(preferred)  # the stage's native resolution: no second resize
    config = PipelineConfig(correspondences=name, correspondence_options=stage_kwargs, crop=crop, mask=mask, **cfg_kwargs)
    return PosePipeline(config, correspondences=stage)


def _check_box(box: Any, frame: RGBDFrame, what: str) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise HoryonInputError(f"{what}: expected 4 numbers x,y,w,h, got {box!r}") from exc
    if not np.all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
        raise HoryonInputError(f"{what}: expected finite x,y,w,h with w,h > 0, got {box!r}")
    W, H = frame.width, frame.height
    if x < -0.5 or y < -0.5 or x + w > W + 0.5 or y + h > H + 0.5:
        raise HoryonInputError(f"{what}: box x={x:g},y={y:g},w={w:g},h={h:g} lies (partly) outside the {W}x{H} image")
    return (x, y, w, h)


def _check_mask(mask: Any, frame: RGBDFrame, what: str) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != (frame.height, frame.width):
        raise HoryonInputError(f"{what}: mask shape {m.shape} does not match the {frame.width}x{frame.height} image")
    m = m.astype(bool)
    if not m.any():
        raise HoryonInputError(f"{what}: the mask is empty (no object pixel)")
    return m


def default_crop(anchor_hint: ViewHint, query_hint: ViewHint) -> str:
    """``"box"`` when both views have a box or a mask, else ``"self"`` (the offline localiser)."""
    known = [h.box_xywh is not None or h.mask is not None for h in (anchor_hint, query_hint)]
    return "box" if all(known) else "self"


def estimate_pose(
    anchor: RGBDFrame,
    query: RGBDFrame,
    prompt: str,
    method: str = DEFAULT_METHOD,
    anchor_box: tuple[float, float, float, float] | None = None,
    query_box: tuple[float, float, float, float] | None = None,
    anchor_mask: np.ndarray | None = None,
    query_mask: np.ndarray | None = None,
    crop: str | None = None,
    mask: str | None = None,
    **options: Any,
) -> PoseEstimate:
    """Estimate T_A→Q (4×4 float64, metres) of the prompted object between two RGB-D frames.

    Boxes are full-image ``(x, y, w, h)`` pixels, masks (H, W) bool. Defaults (:func:`default_crop`): with a
    box or mask for both views the crop is ``"box"`` (a mask's tight box when no box is given); otherwise
    ``"self"``: the offline localiser finds the prompted object from the text in each view without one (a
    view with a box or mask keeps it). With masks given the matches are filtered by
    them (``mask="oracle"``), else there is no mask filter.
    ``**options`` go to :func:`build_method`. Failures (too few matches, no depth, ...) return
    ``success=False`` with the reason; bad input raises :class:`~horyon.errors.HoryonInputError`.
    """
    if not isinstance(anchor, RGBDFrame) or not isinstance(query, RGBDFrame):
        raise HoryonInputError("anchor and query must be horyon.RGBDFrame objects")
    if not isinstance(prompt, str) or not prompt.strip():
        raise HoryonInputError(f"prompt must be a non-empty string naming the object, got {prompt!r}")
    hints = []
    for frame, box, m, side in ((anchor, anchor_box, anchor_mask, "anchor"), (query, query_box, query_mask, "query")):
        hints.append(
            ViewHint(
                box_xywh=None if box is None else _check_box(box, frame, f"{side}_box"),
                mask=None if m is None else _check_mask(m, frame, f"{side}_mask"),
            )
        )
    given_mask = any(h.mask is not None for h in hints)
    crop = crop or default_crop(*hints)
    if crop == "self":  # a view with a mask keeps its mask's box; the localiser finds the others
        for h in hints:
            if h.box_xywh is None and h.mask is not None:
                h.box_xywh = tuple(float(v) for v in box_from_mask(h.mask))
    mask = mask or ("oracle" if given_mask else "none")
    pipeline = build_method(method, crop=crop, mask=mask, **options)
    return pipeline.estimate(anchor, query, prompt, hints[0], hints[1])
