"""Spatial consistency of correspondences: pairwise length compatibility, its leading
eigenvector, and seed selection by non-maximum suppression (PointDSC / SC²-PCR ideas).

A rigid motion keeps distances: two inlier correspondences ``(a_i, q_i)``, ``(a_j, q_j)`` satisfy
``‖a_i − a_j‖ ≈ ‖q_i − q_j‖`` up to noise, while a pair involving an outlier usually does not.
"""

from __future__ import annotations

import contextlib
import threading

import torch

_precision_lock = threading.Lock()
_precision_open = {"count": 0, "found": "highest"}  # contexts open now, and the precision the first one found


@contextlib.contextmanager
def _full_precision_matmul():
    """Distances come from a matrix product: keep TF32 / bf16 (``set_float32_matmul_precision``
    "high"/"medium", e.g. set by Lightning users) out of it, or mm-level lengths are lost. The
    setting is global: registrations running side by side (the pipeline's ``parallel``)
    share one "highest" period, and the last to leave restores what the first found."""
    with _precision_lock:
        if _precision_open["count"] == 0:
            _precision_open["found"] = torch.get_float32_matmul_precision()
            torch.set_float32_matmul_precision("highest")
        _precision_open["count"] += 1
    try:
        yield
    finally:
        with _precision_lock:
            _precision_open["count"] -= 1
            if _precision_open["count"] == 0:
                torch.set_float32_matmul_precision(_precision_open["found"])


def _centred(points: torch.Tensor) -> torch.Tensor:
    # Distances are taken as ‖x‖² + ‖y‖² − 2x·y (a matrix product): about the centroid, float32
    # keeps them accurate to ~0.05 mm at object scale (at 1 m from the camera it would not).
    return points - points.mean(0, keepdim=True)


def _distances(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return torch.cdist(x, y, compute_mode="use_mm_for_euclid_dist")


def length_compatibility(
    points_a: torch.Tensor,
    points_q: torch.Tensor,
    tolerance_m: float,
    rows: torch.Tensor | None = None,
    cols: torch.Tensor | None = None,
    block_rows: int = 512,
) -> torch.Tensor:
    """Hard first-order compatibility ``C_ij = [δ_ij < tolerance]`` of (N, 3) correspondences.

    ``δ_ij = |‖a_i − a_j‖ − ‖q_i − q_j‖|`` (a rigid motion keeps lengths). Computed in blocks of
    ``block_rows`` rows so each block's intermediates stay in cache; only ``C`` is stored.

    Args:
        rows, cols: optional (R,), (Q,) long indices: compute only the ``C[rows][:, cols]`` block.

    Returns:
        (R, Q) float 0/1 (float so it feeds matrix products); ``C_ii = 0`` where i is both a row
        and a column.
    """
    pa, pq = _centred(points_a), _centred(points_q)
    ra, rq = (pa, pq) if rows is None else (pa[rows], pq[rows])
    ca, cq = (pa, pq) if cols is None else (pa[cols], pq[cols])
    hard = torch.empty((ra.shape[0], ca.shape[0]), dtype=points_a.dtype, device=points_a.device)
    with _full_precision_matmul():
        for i in range(0, ra.shape[0], block_rows):
            da = _distances(ra[i : i + block_rows], ca)
            hard[i : i + block_rows] = _distances(rq[i : i + block_rows], cq).sub_(da).abs_() < tolerance_m
    if rows is None and cols is None:
        hard.fill_diagonal_(0.0)
    else:
        n = points_a.shape[0]
        row_idx = torch.arange(n, device=points_a.device) if rows is None else rows
        col_idx = torch.arange(n, device=points_a.device) if cols is None else cols
        hard.masked_fill_(row_idx[:, None] == col_idx[None, :], 0.0)
    return hard


def batched_length_compatibility(points_a: torch.Tensor, points_q: torch.Tensor, tolerance_m: float) -> torch.Tensor:
    """(K, m, 3) groups of correspondences → (K, m, m) hard compatibility inside each group (diagonal 0)."""
    pa = points_a - points_a.mean(-2, keepdim=True)
    pq = points_q - points_q.mean(-2, keepdim=True)
    with _full_precision_matmul():
        delta = (torch.cdist(pa, pa) - torch.cdist(pq, pq)).abs()
    hard = (delta < tolerance_m).to(points_a.dtype)
    return hard * (1.0 - torch.eye(points_a.shape[1], dtype=points_a.dtype, device=points_a.device))


def leading_eigenvector(matrix: torch.Tensor, iterations: int = 20, tol: float = 1e-5) -> torch.Tensor:
    """Leading eigenvector of a non-negative symmetric (…, N, N) matrix by power iteration.

    Starts from the all-ones vector (so the first step is the degree vector); the result is
    non-negative with unit norm. Stops early when no entry changes by more than ``tol``.
    """
    v = torch.ones(matrix.shape[:-1], dtype=matrix.dtype, device=matrix.device)
    v = v / torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    for _ in range(iterations):
        nxt = (matrix @ v[..., None])[..., 0]
        nxt = nxt / torch.linalg.vector_norm(nxt, dim=-1, keepdim=True).clamp_min(1e-12)
        done = bool((nxt - v).abs().max() <= tol)
        v = nxt
        if done:
            break
    return v


def select_seeds(
    scores: torch.Tensor, points_a: torch.Tensor, radius_m: float, max_seeds: int, candidates_per_seed: int = 4,
    block_rows: int = 256,
) -> torch.Tensor:
    """Seeds: correspondences whose score is the maximum within ``radius_m`` of their A point.

    Only the ``candidates_per_seed · max_seeds`` best-scored correspondences are examined, and
    only against each other: a correspondence outside that top set scores no higher than any
    candidate, so it can never suppress one (the same seeds as testing against all N, at m² cost).
    A candidate is dropped when a strictly higher-scored one lies within the radius; the
    candidates are sorted by score, so row block ``[i, j)`` is compared with columns ``[0, j)``
    only, in blocks of ``block_rows`` rows whose squared distances stay in cache (at m = 4096 one
    (m, m) matrix was 3× slower than the blocks).

    Args:
        scores: (N,) confidences (e.g. the leading eigenvector).
        points_a: (N, 3) A points, metres.
        radius_m: non-maximum-suppression radius in metres.
        max_seeds: at most this many seeds are returned.

    Returns:
        (K,) long indices, best score first, 1 ≤ K ≤ max_seeds.
    """
    n = scores.shape[0]
    m = min(n, max(max_seeds * candidates_per_seed, max_seeds))
    s, cand = torch.topk(scores, m)  # best first
    p = _centred(points_a[cand])
    sq = (p * p).sum(1)
    radius2 = radius_m * radius_m
    suppressed = torch.zeros(m, dtype=torch.bool, device=scores.device)
    with _full_precision_matmul():
        for i in range(0, m, block_rows):
            j = min(m, i + block_rows)
            d2 = (sq[i:j, None] + sq[None, :j]).sub_(2.0 * (p[i:j] @ p[:j].T))
            suppressed[i:j] = ((d2 < radius2) & (s[None, :j] > s[i:j, None])).any(1)
    return cand[~suppressed][:max_seeds]
