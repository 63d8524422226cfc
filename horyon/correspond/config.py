"""Options of the correspond stages (describe + match on the two crops), one dataclass per method.

These are the single source of each stage's defaults; :mod:`horyon.pipeline.config` nests them
as ``correspondences.options`` and ``--set correspondences.KEY=VALUE`` reaches them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SiftConfig:
    """SIFT† (OpenCV SIFT + Lowe's ratio test).

    Attributes:
        ratio: Lowe's ratio-test threshold (0.8 as in Lowe 2004).
        n_features: cap on keypoints per crop (0 = OpenCV's unlimited).
        contrast_threshold: DoG contrast threshold. 0.005, not OpenCV's 0.04: object crops are small
            and weakly textured; on the first 100 lmo-s2 dev pairs (oracle crop + mask) AR went 5.2 → 15.8.
        restrict_to_mask: detect only inside the view's mask (dilated by ``mask_dilate_px``) when the
            pipeline passes one, so the ratio test compares object keypoints with object keypoints.
        mask_dilate_px: dilation of that mask in crop pixels.
    """

    ratio: float = 0.8
    n_features: int = 0
    contrast_threshold: float = 0.005
    restrict_to_mask: bool = True
    mask_dilate_px: int = 4


@dataclass
class XFeatConfig:
    """XFeat† (XFeat sparse features + MNN or LighterGlue).

    Attributes:
        matcher: "mnn" (mutual nearest neighbours on cosine similarity) or "lighterglue".
        top_k: keypoints kept per crop (highest reliability first).
        detection_threshold: keypoint heat-map threshold. 0.01, below XFeat's own 0.05: object crops
            are small and often weakly textured; on the first 100 lmo-s2 dev pairs (oracle crop + mask)
            AR went 43.8 → 48.4 with 12 → 4 failures, and lower thresholds gained nothing more.
        min_cossim: MNN similarity threshold (−1 = none).
        lighterglue_min_conf: LighterGlue's match-confidence threshold.
        restrict_to_mask: keep only keypoints inside the view's (dilated) mask before matching.
        mask_dilate_px: dilation of that mask in crop pixels.
    """

    matcher: str = "mnn"
    top_k: int = 2048
    detection_threshold: float = 0.01
    min_cossim: float = -1.0
    lighterglue_min_conf: float = 0.1
    restrict_to_mask: bool = True
    mask_dilate_px: int = 4


@dataclass
class HoryonMatchConfig:
    """Dense matching with the Horyon model's features (predicts masks).

    Attributes:
        checkpoint: a ``HoryonModel.save`` file; None = the packaged checkpoint.
        mu_t: reject pairs with feature distance d = ½(1 − cos) above this (paper: 0.25).
        max_matches: C, the most matches returned; None = every pair within ``mu_t``.
        mask_threshold: predicted mask = sigmoid(logits) > this.
        both_directions: also match each query pixel to its nearest anchor pixel.
        sparse: ``"xfeat"`` adds XFeat† matches found inside the same masks (the oracle masks when
            given, else the predicted ones) to the dense matches (:mod:`horyon.correspond.hybrid`);
            ``"none"`` keeps the dense matches only (the paper's rule).
        sparse_crop_px: side of the crop the sparse matcher sees (the same square window).
        sparse_weight: weight of each sparse match in the registration's least-squares fits
            (dense matches weigh 1); hypotheses are still ranked by their inlier count.

    The paper matches anchor → query only and keeps C = 2000 of a 192×192 map; ``max_matches=2000,
    both_directions=False, sparse="none"`` is that rule. Horyon-lite's 96×96 map holds about 4,000
    masked pixels per view at ~5–10 % inliers, and every cap lost pose accuracy on lmo-s2 while the
    union of both directions gained; the XFeat matches added inside the masks gained on lmo-s2 and
    on unseen synthetic objects, more with predicted masks (docs/MODEL_CARD.md, "Inference
    settings" and "Sparse matches added"), hence these defaults.
    """

    checkpoint: str | None = None
    mu_t: float = 0.25
    max_matches: int | None = None
    mask_threshold: float = 0.5
    both_directions: bool = True
    sparse: str = "xfeat"
    sparse_crop_px: int = 256
    sparse_weight: float = 1.0
