"""SIFT†: OpenCV SIFT on both crops + Lowe's ratio test (the paper's strongest training-free baseline)."""

from __future__ import annotations

import cv2
import numpy as np

from horyon.describe.common import dilate_mask
from horyon.match.sparse import ratio_test_matches
from horyon.pipeline.stages import CropMatches, CropView


class SiftCorrespondences:
    """Describe + match with SIFT.

    Args:
        ratio: Lowe's ratio-test threshold (0.8 as in Lowe 2004).
        n_features: cap on keypoints per crop (0 = OpenCV's unlimited).
        contrast_threshold: DoG contrast threshold. 0.005, not OpenCV's 0.04: object crops are small and weakly
            textured; on the first 100 lmo-s2 dev pairs (oracle crop + mask) AR went 5.2 → 15.8.
        restrict_to_mask: detect only inside the view's mask (dilated by ``mask_dilate_px``) when the
            pipeline passes one, so the ratio test compares object keypoints with object keypoints.
    """

    name = "sift"
    predicts_masks = False
    uses_prompt = False  # whether the text changes the matches

    def __init__(
        self,
        ratio: float = 0.8,
        n_features: int = 0,
        contrast_threshold: float = 0.005,
        restrict_to_mask: bool = True,
        mask_dilate_px: int = 4,
    ) -> None:
        self.ratio = float(ratio)
        self.restrict_to_mask = bool(restrict_to_mask)
        self.mask_dilate_px = int(mask_dilate_px)
        self.sift = cv2.SIFT_create(nfeatures=int(n_features), contrastThreshold=float(contrast_threshold))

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
