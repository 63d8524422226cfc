"""Sparse matches added to the dense ones: XFeat keypoints matched inside the object masks, the
same square windows as the dense pass, seen at their own crop size.

Steps, for a pair of :class:`~horyon.core.contracts.CropView` and the masks to trust (the caller's
oracle masks, else the masks the model predicted, both (S, S) crop pixels):

1. re-crop each view's square window at ``crop_px`` (XFeat's detector needs more pixels than the
   model's 192² input; the window is the same, so crop coordinates only scale by ``S / crop_px``);
2. resample each mask to that size and let :class:`~horyon.correspond.xfeat.XFeatCorrespondences`
   detect, keep the keypoints inside the (dilated) mask and match them (mutual nearest neighbours);
3. map the matches back to the S×S crop and append them to the dense matches
   (:func:`concatenate_matches`). The registration sees one set; the sparse matches are few
   (≈100–300 against thousands of dense ones) but far more often inliers.

Cost: one XFeat pass on two ``crop_px``² crops (≈0.07 s per pair on one CPU thread at 256²).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from horyon.core.contracts import CropMatches, CropView, Correspondences
from horyon.match.dense import resample_mask_nearest


def recrop(view: CropView, mask: np.ndarray | None, crop_px: int) -> CropView:
    """``view``'s square window resampled to ``crop_px``², with ``mask`` ((S, S) bool or None) resampled too."""
    crop = dataclasses.replace(view.crop, size=int(crop_px))
    small = None if mask is None else resample_mask_nearest(mask, crop.size, crop.size)
    return CropView(frame=view.frame, crop=crop, rgb=crop.apply(view.frame.rgb, "linear"), mask=small)


def concatenate_matches(dense: CropMatches, sparse: CropMatches, sparse_weight: float = 1.0) -> CropMatches:
    """The dense matches followed by the sparse ones (same crop coordinates); masks from ``dense``.
    Registration weights: 1 for each dense match, ``sparse_weight`` for each sparse one; sources 0 and 1;
    mutual-nearest-neighbour flags where either stage gives them (False where a stage does not)."""
    weights = np.concatenate([np.ones(len(dense.scores)), np.full(len(sparse.scores), float(sparse_weight))])
    flags = [m.mutual if m.mutual is not None else np.zeros(len(m.scores), dtype=bool) for m in (dense, sparse)]
    return CropMatches(
        uv_anchor=np.concatenate([dense.uv_anchor, sparse.uv_anchor]).astype(np.float64),
        uv_query=np.concatenate([dense.uv_query, sparse.uv_query]).astype(np.float64),
        scores=np.concatenate([np.asarray(dense.scores, np.float64), np.asarray(sparse.scores, np.float64)]),
        mask_anchor=dense.mask_anchor,
        mask_query=dense.mask_query,
        weights=None if sparse_weight == 1.0 else weights,
        sources=np.repeat(np.array([0, 1], dtype=np.int64), [len(dense.scores), len(sparse.scores)]),
        mutual=None if dense.mutual is None and sparse.mutual is None else np.concatenate(flags).astype(bool),
    )


def sparse_matches_in_masks(
    sparse_stage: Correspondences,
    anchor: CropView,
    query: CropView,
    mask_anchor: np.ndarray | None,
    mask_query: np.ndarray | None,
    crop_px: int,
    prompt: str = "",
) -> CropMatches:
    """Matches of ``sparse_stage`` (a correspond stage that honours ``CropView.mask``) between the two
    windows re-cropped at ``crop_px``, in the (S, S) coordinates of ``anchor`` / ``query``."""
    va, vq = recrop(anchor, mask_anchor, crop_px), recrop(query, mask_query, crop_px)
    m = sparse_stage(va, vq, prompt)
    sa, sq = anchor.rgb.shape[0] / va.crop.size, query.rgb.shape[0] / vq.crop.size
    return CropMatches(
        uv_anchor=np.asarray(m.uv_anchor, np.float64).reshape(-1, 2) * sa,
        uv_query=np.asarray(m.uv_query, np.float64).reshape(-1, 2) * sq,
        scores=np.asarray(m.scores, np.float64).reshape(-1),
        mutual=m.mutual,
    )
