"""Dense matching of two feature grids (the Horyon model's features): nearest neighbour in feature
space between the pixels inside the two masks, pairs with d = ½(1 − cos) > μT rejected, at most C kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class DenseMatches:
    """Matches between two feature grids: flat row-major indices and distances d ∈ [0, 1]."""

    idx_a: torch.Tensor  # (N,) long
    idx_q: torch.Tensor  # (N,) long
    distance: torch.Tensor  # (N,) float
    mutual: torch.Tensor  # (N,) bool, q's nearest anchor feature is a as well


def match_dense_features(
    features_a: torch.Tensor,
    features_q: torch.Tensor,
    mask_a: torch.Tensor,
    mask_q: torch.Tensor,
    mu_t: float = 0.25,
    max_matches: int | None = 2000,
    chunk: int = 256,
    both_directions: bool = False,
) -> DenseMatches:
    """Nearest-neighbour matches between A's and Q's masked features.

    features_* (D, h, w) unit-norm; mask_* (h, w) bool. Every masked anchor pixel takes its
    nearest masked query pixel (cosine, matrix products in chunks of ``chunk`` rows: the same matches for
    any chunk up to a similarity's last bit; one thread of this 2-core CPU, lmo-s2 crops of about 4,000
    masked pixels: 64–68 ms per pair at 256, 82–84 at 128 and 512, 101 at 1024); with
    ``both_directions`` every masked query pixel also takes its nearest masked anchor pixel (the
    same products give it; a mutual pair is listed once). Pairs with d = ½(1 − cos) > ``mu_t``
    are rejected. When more than ``max_matches`` remain (None: no cap), mutual nearest neighbours
    go first and each group is ordered by distance: a mutual pair is more often right (the shipped
    head on 40 lmo-s2 pairs: 8.7 % within 1 cm against 6.4 % of the one-sided ones), and the lowest
    distance breaks ties because it ranks the reliability of the rest. ``mutual`` marks those pairs
    for the pipeline, which also registers them alone (docs/REGISTRATION.md).
    """
    fa = features_a.flatten(1).T  # (h·w, D)
    fq = features_q.flatten(1).T
    ia = torch.nonzero(mask_a.flatten()).squeeze(1)
    iq = torch.nonzero(mask_q.flatten()).squeeze(1)
    empty = torch.zeros(0, dtype=torch.long, device=fa.device)
    if len(ia) == 0 or len(iq) == 0:
        return DenseMatches(empty, empty.clone(), torch.zeros(0, device=fa.device), torch.zeros(0, dtype=torch.bool, device=fa.device))
    a, q = fa[ia], fq[iq]
    best_sim = torch.empty(len(a), device=a.device)
    best_q = torch.empty(len(a), dtype=torch.long, device=a.device)
    col_sim = torch.full((len(q),), -2.0, device=a.device)
    col_a = torch.zeros(len(q), dtype=torch.long, device=a.device)
    for start in range(0, len(a), chunk):
        sim = a[start : start + chunk] @ q.T  # (c, Nq)
        best_sim[start : start + chunk], best_q[start : start + chunk] = sim.max(dim=1)
        s, i = sim.max(dim=0)
        better = s > col_sim
        col_sim = torch.where(better, s, col_sim)
        col_a = torch.where(better, i + start, col_a)
    mutual = col_a[best_q] == torch.arange(len(a), device=a.device)
    src_a, src_q, sim = torch.arange(len(a), device=a.device), best_q, best_sim
    if both_directions:
        one_sided_q = best_q[col_a] != torch.arange(len(q), device=a.device)  # Q → A pairs not already listed
        src_a = torch.cat([src_a, col_a[one_sided_q]])
        src_q = torch.cat([src_q, torch.nonzero(one_sided_q).squeeze(1)])
        sim = torch.cat([sim, col_sim[one_sided_q]])
        mutual = torch.cat([mutual, torch.zeros(int(one_sided_q.sum()), dtype=torch.bool, device=a.device)])
    distance = 0.5 * (1.0 - sim)
    keep = torch.nonzero(distance <= mu_t).squeeze(1)
    # rank: mutual first, then by distance (distance ∈ [0, 1], so +1 moves one-sided pairs behind)
    order = torch.argsort(distance[keep] + (~mutual[keep]).float(), stable=True)[:max_matches]
    keep = keep[order]
    return DenseMatches(ia[src_a[keep]], iq[src_q[keep]], distance[keep], mutual[keep])


def grid_to_crop_uv(idx: torch.Tensor, h: int, w: int, size: int) -> np.ndarray:
    """Flat indices of an h×w grid covering an S×S crop → (N, 2) continuous crop coords of the cell centres."""
    idx = idx.cpu().numpy()
    row, col = idx // w, idx % w
    return np.stack([(col + 0.5) * size / w, (row + 0.5) * size / h], axis=1).astype(np.float64)


def resample_mask_nearest(mask: np.ndarray, h: int, w: int) -> np.ndarray:
    """(H, W) bool → (h, w) bool sampling the source pixel under each target cell's centre."""
    H, W = mask.shape
    rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
    return mask[rows[:, None], cols[None, :]].astype(bool)
