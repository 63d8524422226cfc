"""Lift crop matches to 3D: crop coordinates → full-image pixel indices → camera points (metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from horyon.core.contracts import select_rows
from horyon.geometry.camera import backproject_pixels
from horyon.geometry.crop import SquareCrop
from horyon.core.frame import RGBDFrame


@dataclass
class LiftedMatches:
    """Matches that survived lifting, all arrays aligned (M rows)."""

    pixels_anchor: np.ndarray  # (M, 2) int64 full-image pixel indices (u, v)
    pixels_query: np.ndarray  # (M, 2) int64
    points_anchor_m: np.ndarray  # (M, 3) float64 anchor camera frame, metres
    points_query_m: np.ndarray  # (M, 3) float64 query camera frame, metres
    scores: np.ndarray  # (M,)
    weights: np.ndarray | None = None  # (M,) registration weights, None = equal
    sources: np.ndarray | None = None  # (M,) int matcher of each match, None = one matcher
    mutual: np.ndarray | None = None  # (M,) bool mutual nearest neighbours of their matcher, None = not known


def crop_uv_to_full_pixels(crop: SquareCrop, uv_crop: np.ndarray) -> np.ndarray:
    """(N, 2) continuous crop coordinates → (N, 2) int64 indices of the full-image pixels holding them."""
    return np.floor(crop.crop_to_full(np.asarray(uv_crop, dtype=np.float64).reshape(-1, 2))).astype(np.int64)


def crop_mask_to_full(crop: SquareCrop, mask_crop: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """(S', S') bool mask over the crop (any resolution S') → (H, W) bool full-image mask.

    Each full pixel takes the value of the mask pixel holding its centre; pixels outside the crop are False.
    """
    H, W = image_hw
    m = np.asarray(mask_crop, dtype=bool)
    scale = m.shape[0] / crop.size  # the stage may predict at a lower resolution than the crop
    u = (np.arange(W) + 0.5 - crop.x0) * crop.scale * scale
    v = (np.arange(H) + 0.5 - crop.y0) * crop.scale * scale
    iu, iv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    ok_u = (iu >= 0) & (iu < m.shape[1])
    ok_v = (iv >= 0) & (iv < m.shape[0])
    out = np.zeros((H, W), dtype=bool)
    out[np.ix_(ok_v, ok_u)] = m[np.ix_(iv[ok_v], iu[ok_u])]
    return out


def in_mask(mask: np.ndarray | None, pixels: np.ndarray) -> np.ndarray:
    """(N,) bool: which (u, v) pixel indices lie inside the image and the (H, W) mask (None = no filter)."""
    if mask is None:
        return np.ones(len(pixels), dtype=bool)
    H, W = mask.shape
    u, v = pixels[:, 0], pixels[:, 1]
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    keep = np.zeros(len(pixels), dtype=bool)
    keep[inside] = mask[v[inside], u[inside]]
    return keep


def lift_pixel_matches(
    pixels_anchor: np.ndarray,
    pixels_query: np.ndarray,
    scores: np.ndarray,
    anchor: RGBDFrame,
    query: RGBDFrame,
    weights: np.ndarray | None = None,
    sources: np.ndarray | None = None,
    mutual: np.ndarray | None = None,
) -> LiftedMatches:
    """Back-project matched full-image pixels with each frame's depth and K; drop pairs without valid
    depth (``scores`` and the optional ``weights``, ``sources`` and ``mutual`` follow their rows)."""
    pa, ka = backproject_pixels(pixels_anchor, anchor.depth_m, anchor.intrinsics.K)
    pq, kq = backproject_pixels(pixels_query, query.depth_m, query.intrinsics.K)
    both = ka & kq
    # backproject_pixels returns only kept rows: re-align both sides on the pairs valid in both.
    return LiftedMatches(
        pixels_anchor=np.asarray(pixels_anchor, dtype=np.int64)[both],
        pixels_query=np.asarray(pixels_query, dtype=np.int64)[both],
        points_anchor_m=pa[both[ka]],
        points_query_m=pq[both[kq]],
        scores=np.asarray(scores)[both],
        weights=select_rows(weights, both, np.float64),
        sources=select_rows(sources, both, np.int64),
        mutual=select_rows(mutual, both, bool),
    )


def match_subsets(lifted: LiftedMatches, min_matches: int, mutual: bool = True) -> list[np.ndarray]:
    """(M,) bool subsets of the matches that the pipeline registers on their own besides all of
    them: each matcher's matches when there are several matchers, then, with ``mutual``, each
    matcher's mutual nearest neighbours where only some of its matches are (Horyon-lite's dense
    matches: about a fifth of them, a little more often right than the one-sided ones and
    outnumbered by them, so a registration of those alone offers hypotheses the full set does not
    rank first). Subsets with fewer than ``min_matches`` matches, or equal to the set they come
    from, are left out."""
    n = len(lifted.scores)
    groups = [np.ones(n, dtype=bool)] if lifted.sources is None else [lifted.sources == s for s in np.unique(lifted.sources)]
    subsets = [g for g in groups if min_matches <= int(g.sum()) < n]
    if mutual and lifted.mutual is not None:
        for group in groups:
            core = group & lifted.mutual
            if min_matches <= int(core.sum()) < int(group.sum()):
                subsets.append(core)
    return subsets


def object_extent_m(points_m: np.ndarray, low: float = 5.0, high: float = 95.0) -> float:
    """Robust 3D extent of (M, 3) points in metres: the distance between their per-axis ``low`` and
    ``high`` percentile corners (a few stray depths do not count). 0 for fewer than 2 points."""
    pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.percentile(pts, high, axis=0) - np.percentile(pts, low, axis=0)))
