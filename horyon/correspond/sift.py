"""SIFT†: OpenCV SIFT on both crops + Lowe's ratio test (the paper's strongest training-free baseline)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from horyon.core.config import with_overrides
from horyon.correspond.config import SiftConfig
from horyon.correspond.masks import dilate_mask
from horyon.match.sparse import ratio_test_matches
from horyon.core.contracts import CropMatches, CropView


class SiftCorrespondences:
    """Describe + match with SIFT; options in :class:`~horyon.correspond.config.SiftConfig`
    (given as ``config`` and/or keyword overrides)."""

    name = "sift"
    predicts_masks = False
    uses_prompt = False  # whether the text changes the matches

    def __init__(self, config: SiftConfig | None = None, **overrides: Any) -> None:
        self.config = cfg = with_overrides(config or SiftConfig(), overrides, "sift")
        self.ratio = float(cfg.ratio)
        self.restrict_to_mask = bool(cfg.restrict_to_mask)
        self.mask_dilate_px = int(cfg.mask_dilate_px)
        self.sift = cv2.SIFT_create(nfeatures=int(cfg.n_features), contrastThreshold=float(cfg.contrast_threshold))

    def _describe(self, view: CropView) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) continuous crop coordinates and (K, 128) float32 descriptors."""
        gray = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2GRAY)
        mask = dilate_mask(view.mask, self.mask_dilate_px) if self.restrict_to_mask else None
        kps, desc = self.sift.detectAndCompute(gray, None if mask is None else mask.astype(np.uint8) * 255)
        if desc is None or not kps:
            return np.zeros((0, 2)), np.zeros((0, 128), dtype=np.float32)
        # OpenCV puts pixel centres at integers; our continuous coordinates put them at +0.5.
        uv = cv2.KeyPoint_convert(kps).astype(np.float64) + 0.5
        return uv, desc

    def __call__(self, anchor: CropView, query: CropView, prompt: str) -> CropMatches:
        uv_a, d_a = self._describe(anchor)
        uv_q, d_q = self._describe(query)
        ia, iq, score = ratio_test_matches(d_a, d_q, self.ratio)
        return CropMatches(uv_anchor=uv_a[ia], uv_query=uv_q[iq], scores=score)
