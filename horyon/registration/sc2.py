"""Spectral / second-order spatial-consistency registration (training-free core of PointDSC and SC²-PCR).

Steps, all batched in torch on the points' device:

1. first-order compatibility ``C_ij = [|‖a_i − a_j‖ − ‖q_i − q_j‖| < tolerance]`` (see
   :mod:`horyon.registration.consistency`);
2. confidence of each correspondence = leading eigenvector of ``C`` (power iteration); seeds =
   confident correspondences that are local maxima within ``nms_radius_m`` (on A);
3. per seed ``s``, a consensus set from second-order compatibility
   ``SC²_sj = C_sj · Σ_k C_sk C_kj`` (compatible *and* sharing many compatible neighbours): the
   ``consensus_k1`` best by the seed's SC² row, then the ``consensus_k2`` best by SC² computed
   inside that set;
4. weighted Kabsch per seed (weights = leading eigenvector of the local SC² block), all seeds
   at once; the hypothesis with most inliers over all N wins;
5. iteratively reweighted least-squares refinement on its inliers; with ``hypotheses`` > 1 the
   runner-up hypotheses that move the object elsewhere (mean shift of the anchor points above the
   inlier threshold) are refined too and returned after the best, for a caller that can judge
   them by other evidence (the pipeline refines each on the masked depth and keeps the best fit).

Cost. With N ≤ ``landmarks`` this is exact and holds one (N, N) float32 matrix (N = 2000:
16 MB). Above, the neighbour index ``k`` of steps 2–3 runs over a fixed random subset of
``landmarks`` correspondences: ``C`` is computed as an (N, M) block, the eigenvector on its (M, M)
part is extended to every correspondence by one product (``v = C_NM v_M``, Nyström), and
``SC²_sj`` counts common neighbours among the landmarks. Every correspondence stays a seed
and consensus candidate; cost and memory fall from N² to N·M.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from horyon.errors import HoryonInputError
from horyon.registration.consistency import batched_length_compatibility, leading_eigenvector, length_compatibility, select_seeds
from horyon.registration.kabsch import count_inliers, distinct_best, fit_sets, probe_points, refine


@dataclass
class SC2Options:
    """Options of :func:`sc2_register` (pass them to ``register`` as keyword arguments).

    Attributes:
        compatibility_m: length-consistency tolerance in metres (None: the inlier threshold).
        max_seeds: most seeds (hypotheses) evaluated. Dense matches (thousands, 5–10 % inliers)
            need a hypothesis from nearly every local maximum: on lmo-s2 Horyon-lite gained
            +2.1 AR from 32 to 512 seeds and +1.5 more from 128 to 1024 with one hypothesis
            kept; with three (``hypotheses``) and the pipeline's ICP choosing among them, 512
            seeds score above 1024 with one (docs/REGISTRATION.md); XFeat† and SIFT† (about
            100 matches) score the same at 32 and 1024 (docs/MODEL_CARD.md, "Inference settings").
        hypotheses: most hypotheses returned: the best (most inliers) and the next best that
            are distinct from it and from each other (step 5).
        nms_radius_m: seed non-maximum-suppression radius in metres, measured on A
            (None: the inlier threshold).
        consensus_k1: consensus-set size after the global SC² ranking.
        consensus_k2: consensus-set size after the local SC² ranking (the Kabsch set).
        power_iterations: most power iterations for the leading eigenvectors.
        refine_iterations: most reweighted refinement iterations.
        landmarks: correspondences the neighbour sums run over (all of them when N ≤ this;
            see the module docstring). Larger is closer to the full method, slower by N·M.
    """

    compatibility_m: float | None = None
    max_seeds: int = 512
    hypotheses: int = 3
    nms_radius_m: float | None = None
    consensus_k1: int = 40
    consensus_k2: int = 20
    power_iterations: int = 10
    refine_iterations: int = 20
    landmarks: int = 500

    def __post_init__(self) -> None:
        for name in ("max_seeds", "hypotheses", "consensus_k1", "consensus_k2", "power_iterations", "landmarks"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise HoryonInputError(f"sc2 option {name} must be a positive integer, got {getattr(self, name)!r}")
        if not isinstance(self.refine_iterations, int) or self.refine_iterations < 0:
            raise HoryonInputError(f"sc2 option refine_iterations must be ≥ 0, got {self.refine_iterations!r}")
        for name in ("compatibility_m", "nms_radius_m"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise HoryonInputError(f"sc2 option {name} must be a positive number of metres or None, got {value!r}")


def _consensus_sets(
    a32: torch.Tensor, q32: torch.Tensor, c_seeds: torch.Tensor, c_landmarks: torch.Tensor, landmark_idx: torch.Tensor | None,
    seeds: torch.Tensor, tolerance_m: float, k1: int, k2: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per seed, the ``k2`` correspondences most second-order compatible with it, and their weights.

    Args:
        c_seeds: (K, N) compatibility of the seeds with everyone.
        c_landmarks: (N, M) compatibility of everyone with the landmarks.
        landmark_idx: (M,) landmark indices, None when every correspondence is a landmark.

    Returns:
        idx: (K, k2) long indices into the N correspondences (the seed first).
        weights: (K, k2) non-negative weights (0 = not part of the set).
    """
    big = torch.finfo(c_seeds.dtype).max
    to_landmarks = c_seeds if landmark_idx is None else c_seeds[:, landmark_idx]
    sc2_rows = c_seeds * (to_landmarks @ c_landmarks.T)  # (K, N) second-order compatibility
    sc2_rows[torch.arange(len(seeds), device=seeds.device), seeds] = big
    val1, idx1 = torch.topk(sc2_rows, k1, dim=1)
    valid1 = val1 > 0
    block = batched_length_compatibility(a32[idx1], q32[idx1], tolerance_m) * (valid1[:, :, None] & valid1[:, None, :])
    local = block * (block @ block)  # SC² inside the first consensus set
    seed_row = local[:, 0, :].clone()
    seed_row[:, 0] = big
    val2, pos2 = torch.topk(seed_row, k2, dim=1)
    valid2 = (val2 > 0).to(c_seeds.dtype)
    sub = torch.gather(torch.gather(local, 1, pos2[:, :, None].expand(-1, -1, k1)), 2, pos2[:, None, :].expand(-1, k2, -1))
    sub = sub * valid2[:, :, None] * valid2[:, None, :]
    weights = leading_eigenvector(sub, iterations=20) * valid2
    # A set with no internal structure gets an all-zero eigenvector: fall back to uniform weights.
    flat = weights.sum(1) <= 0
    weights[flat] = valid2[flat]
    return torch.gather(idx1, 1, pos2), weights


def sc2_register(
    points_a: torch.Tensor,
    points_q: torch.Tensor,
    inlier_threshold_m: float,
    weights: torch.Tensor | None,
    generator: torch.Generator,
    options: SC2Options,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Robust rigid fit of (N, 3) float64 correspondences (N ≥ 3, finite), see the module docstring.

    Returns:
        R (k, 3, 3), t (k, 3) float64 of the refined hypotheses, the best first and then the
        distinct runner-ups (1 ≤ k ≤ ``options.hypotheses``; a NaN R (1, 3, 3) when no seed gave a
        usable hypothesis), and the number of hypotheses scored.
    """
    n = points_a.shape[0]
    dev = points_a.device
    tol = options.compatibility_m or inlier_threshold_m
    radius = options.nms_radius_m or inlier_threshold_m
    a32 = points_a.to(torch.float32)
    q32 = points_q.to(torch.float32)
    landmark_idx = None
    if n > options.landmarks:
        landmark_idx = torch.randperm(n, generator=generator, device=dev)[: options.landmarks]
    c_landmarks = length_compatibility(a32, q32, tol, cols=landmark_idx)  # (N, M)
    if landmark_idx is None:
        scores = leading_eigenvector(c_landmarks, iterations=options.power_iterations)
    else:
        v = leading_eigenvector(c_landmarks[landmark_idx], iterations=options.power_iterations)
        scores = c_landmarks @ v
    seeds = select_seeds(scores, a32, radius, min(options.max_seeds, n))
    c_seeds = c_landmarks[seeds] if landmark_idx is None else length_compatibility(a32, q32, tol, rows=seeds)
    k1 = min(options.consensus_k1, n)
    k2 = min(options.consensus_k2, k1)
    idx, w = _consensus_sets(a32, q32, c_seeds, c_landmarks, landmark_idx, seeds, tol, k1, k2)
    R, t, usable = fit_sets(points_a, points_q, idx, w, weights)
    if not bool(usable.any()):
        return torch.full((1, 3, 3), float("nan"), dtype=points_a.dtype, device=dev), torch.zeros((1, 3), dtype=points_a.dtype, device=dev), 0
    R, t = R[usable], t[usable]
    counts = count_inliers(R, t, a32, q32, inlier_threshold_m)
    chosen = distinct_best(R, t, counts, probe_points(points_a), inlier_threshold_m, options.hypotheses)
    pick = torch.tensor(chosen, dtype=torch.long, device=dev)
    R, t = refine(R[pick], t[pick], points_a, points_q, inlier_threshold_m, weights, options.refine_iterations, robust=True)
    return R, t, int(usable.sum())

