"""The pose pipeline: localise → crop → correspond → mask filter → lift → register.

Every stage is looked up by name (:mod:`horyon.pipeline.registry`); nothing here is specific to
a baseline or to the Horyon model.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Iterator

import numpy as np

from horyon.errors import HoryonInputError
from horyon.geometry.crop import SquareCrop, square_crop_from_box
from horyon.pipeline.api import PoseEstimate, ViewHint
from horyon.pipeline.config import PipelineConfig
from horyon.pipeline.lift import crop_mask_to_full, crop_uv_to_full_pixels, in_mask, lift_pixel_matches
from horyon.pipeline.registry import LOCALISERS, MASK_MODES, make_correspondences, make_localiser
from horyon.pipeline.stages import CropView, Localisation
from horyon.scene import RGBDFrame

STAGES = ("localise", "crop", "correspond", "lift", "register")


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0


class PosePipeline:
    """A :class:`~horyon.pipeline.api.PoseMethod` assembled from named stages.

    Args:
        config: which stages run and their parameters.
        localiser / correspondences: ready-made stage objects (override the config's names; for tests
            and for callers that share one loaded model between pipelines).
    """

    def __init__(self, config: PipelineConfig, localiser: Any = None, correspondences: Any = None) -> None:
        if config.mask not in MASK_MODES:
            raise HoryonInputError(f"unknown mask mode {config.mask!r}; expected one of {list(MASK_MODES)}")
        self.config = config
        if localiser is None and config.crop not in LOCALISERS:
            raise HoryonInputError(f"unknown crop mode {config.crop!r}; expected one of {sorted(LOCALISERS)}")
        self._localiser = localiser  # built on first use: bad hints are refused before a model loads
        self.correspondences = correspondences or make_correspondences(
            config.correspondences, **config.correspondence_options
        )
        if config.mask == "predicted" and not getattr(self.correspondences, "predicts_masks", False):
            raise HoryonInputError(
                f"mask mode 'predicted' needs a method that predicts masks; {config.correspondences!r} does not "
                "(use --mask oracle with given masks, or --mask none)"
            )
        self.name = config.correspondences

    @property
    def localiser(self) -> Any:
        if self._localiser is None:
            self._localiser = make_localiser(self.config.crop, **self.config.localiser_options)
        return self._localiser

    # -- stages ---------------------------------------------------------------------------------
    def _crop(self, frame: RGBDFrame, loc: Localisation, hint: ViewHint) -> CropView:
        cfg = self.config
        margin = getattr(self.localiser, "crop_margin", None) or cfg.crop_margin
        crop: SquareCrop = square_crop_from_box(
            loc.box_xywh, cfg.crop_size_px, (frame.width, frame.height), margin=margin, border=cfg.crop_border
        )
        mask = crop.apply(hint.mask, "nearest") if cfg.mask == "oracle" else None
        return CropView(frame=frame, crop=crop, rgb=crop.apply(frame.rgb, "linear"), mask=mask)

    def _filter_mask(self, hint: ViewHint, predicted: np.ndarray | None) -> np.ndarray | None:
        """The (H, W) mask the matches must fall in (None = no filter)."""
        if self.config.mask == "oracle":
            return hint.mask
        if self.config.mask == "predicted":
            return predicted
        return None

    def _check_hint(self, frame: RGBDFrame, hint: ViewHint, role: str) -> str:
        """Validate a hint against its frame; return a failure reason ('' when usable)."""
        if hint.mask is not None:
            if hint.mask.shape != (frame.height, frame.width):
                raise HoryonInputError(
                    f"{role} ({frame.name}): mask is {hint.mask.shape[1]}x{hint.mask.shape[0]}, "
                    f"image is {frame.width}x{frame.height}"
                )
            if self.config.mask == "oracle" and not hint.mask.any():
                return f"{role} ({frame.name}): the object mask is empty"
        elif self.config.mask == "oracle":
            raise HoryonInputError(f"{role} ({frame.name}): mask mode 'oracle' needs a mask for this view (or use mask 'none')")
        return ""

    def _localise(self, frame: RGBDFrame, prompt: str, hint: ViewHint, role: str) -> Localisation:
        try:
            return self.localiser(frame, prompt, hint)
        except HoryonInputError as exc:
            raise HoryonInputError(f"{role}: {exc}") from exc

    # -- PoseMethod -----------------------------------------------------------------------------
    def estimate(
        self,
        anchor: RGBDFrame,
        query: RGBDFrame,
        prompt: str,
        anchor_hint: ViewHint | None = None,
        query_hint: ViewHint | None = None,
    ) -> PoseEstimate:
        """T_A→Q (metres) for the prompted object; failures come back as ``success=False`` with a reason."""
        cfg = self.config
        hint_a, hint_q = anchor_hint or ViewHint(), query_hint or ViewHint()
        timings: dict[str, float] = {s: 0.0 for s in STAGES}
        for frame, hint, role in ((anchor, hint_a, "anchor"), (query, hint_q, "query")):
            reason = self._check_hint(frame, hint, role)
            if reason:
                return PoseEstimate.failure(reason, timings_s=timings)

        with _timed(timings, "localise"):
            loc_a = self._localise(anchor, prompt, hint_a, "anchor")
            loc_q = self._localise(query, prompt, hint_q, "query")
        for loc, role in ((loc_a, "anchor"), (loc_q, "query")):
            if loc.box_xywh is None:
                return PoseEstimate.failure(f"{role}: {loc.reason or 'the object was not found'}", timings_s=timings)
        boxes = (loc_a.box_xywh, loc_q.box_xywh)

        with _timed(timings, "crop"):
            view_a, view_q = self._crop(anchor, loc_a, hint_a), self._crop(query, loc_q, hint_q)

        with _timed(timings, "correspond"):
            cm = self.correspondences(view_a, view_q, prompt)

        with _timed(timings, "lift"):
            pred_a = None if cm.mask_anchor is None else crop_mask_to_full(view_a.crop, cm.mask_anchor, anchor.depth_m.shape)
            pred_q = None if cm.mask_query is None else crop_mask_to_full(view_q.crop, cm.mask_query, query.depth_m.shape)
            common = dict(boxes=boxes, mask_anchor=pred_a, mask_query=pred_q, timings_s=timings)
            if cfg.mask == "predicted" and (pred_a is None or pred_q is None or not pred_a.any() or not pred_q.any()):
                return PoseEstimate.failure("the method predicted no object mask", **common)
            pix_a = crop_uv_to_full_pixels(view_a.crop, cm.uv_anchor)
            pix_q = crop_uv_to_full_pixels(view_q.crop, cm.uv_query)
            keep = in_mask(self._filter_mask(hint_a, pred_a), pix_a) & in_mask(
                self._filter_mask(hint_q, pred_q), pix_q
            )
            n_in_mask = int(keep.sum())
            lifted = lift_pixel_matches(pix_a[keep], pix_q[keep], np.asarray(cm.scores)[keep], anchor, query)
        n = len(lifted.scores)
        matches = dict(matches_anchor_uv=lifted.pixels_anchor, matches_query_uv=lifted.pixels_query, n_matches=n)
        if n < cfg.min_matches:
            if n_in_mask >= cfg.min_matches:
                reason = f"no valid depth at the matches: {n_in_mask} matches inside the masks, {n} with depth in both views"
            else:
                reason = f"too few matches: {n} (need {cfg.min_matches}; {len(cm.scores)} before the mask filter)"
            return PoseEstimate.failure(reason, inliers=np.zeros(n, dtype=bool), **matches, **common)

        from horyon.registration import register

        with _timed(timings, "register"):
            reg = register(
                lifted.points_anchor_m,
                lifted.points_query_m,
                method=cfg.registration,
                inlier_threshold_m=cfg.inlier_threshold_m,
                **cfg.registration_options,
            )
        inliers = np.asarray(reg.inliers, dtype=bool)
        return PoseEstimate(
            transform=np.asarray(reg.transform, dtype=np.float64) if reg.success else np.eye(4),
            success=bool(reg.success),
            reason="" if reg.success else f"registration failed: {reg.reason}",
            n_inliers=int(inliers.sum()),
            inliers=inliers,
            **matches,
            **common,
        )
