"""Helpers shared by the sparse baselines."""

from __future__ import annotations

import cv2
import numpy as np


def keypoints_in_mask(uv_crop: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """(N,) bool: which continuous crop coordinates fall on a True pixel of the (S, S) mask (None = all)."""
    if mask is None:
        return np.ones(len(uv_crop), dtype=bool)
    idx = np.floor(np.asarray(uv_crop, dtype=np.float64)).astype(np.int64)
    S_h, S_w = mask.shape
    inside = (idx[:, 0] >= 0) & (idx[:, 0] < S_w) & (idx[:, 1] >= 0) & (idx[:, 1] < S_h)
    keep = np.zeros(len(idx), dtype=bool)
    keep[inside] = mask[idx[inside, 1], idx[inside, 0]]
    return keep


def dilate_mask(mask: np.ndarray | None, radius_px: int) -> np.ndarray | None:
    """Grow a bool mask by ``radius_px`` (detectors need a little context at the silhouette)."""
    if mask is None or radius_px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)
