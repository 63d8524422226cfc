"""Registration by local cliques of the length-consistency graph: built for 90–99 % outliers.

Steps, all batched in torch on the points' device:

1. degree of every correspondence in the compatibility graph ``C_ij = [|‖a_i − a_j‖ − ‖q_i − q_j‖| <
   tolerance]``, counted against ``landmarks`` random correspondences (all of them when N is
   smaller): inliers are compatible with every other inlier, so they rank high;
2. seeds in that order, thinned by non-maximum suppression on A (``nms_radius_m``), taken
   ``seeds_per_batch`` at a time;
3. per seed, its neighbourhood (its compatible correspondences, a random ``max_neighbours`` of them
   when there are more) and the compatibility graph inside it. An inlier seed's neighbourhood holds every
   inlier, which form a near-clique there, while the outliers it drew are compatible with few of
   them: the leading eigenvector of the local graph picks the clique (this is SC², second-order
   compatibility, computed only where it is needed);
4. weighted Kabsch on the ``consensus_size`` largest eigenvector entries, per seed, all seeds at
   once; each hypothesis is scored by its inliers over all N;
5. early stop: once ``agree`` hypotheses from different seeds land within ``inlier_threshold`` of
   the best one at the object (they explain the same inliers), no further batch is drawn;
6. iteratively reweighted least-squares refinement on the best hypothesis' inliers.

Cost. Step 1 is N·M length comparisons (N = 6000, M = 400: 2.4 M); each batch of B seeds adds
B·N for their rows and B·K² for the local graphs (K ≤ ``max_neighbours``); with inlier seeds
ranked first, one or two batches usually suffice. Memory is O(N·M + B·K²), never N².
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from horyon.errors import HoryonInputError
from horyon.registration.consistency import batched_length_compatibility, leading_eigenvector, length_compatibility, select_seeds
from horyon.registration.kabsch import count_inliers, fit_sets, refine


@dataclass
class CliqueOptions:
    """Options of :func:`clique_register` (pass them to ``register`` as keyword arguments).

    Attributes:
        compatibility_m: length-consistency tolerance in metres (None: the inlier threshold).
        landmarks: correspondences the degrees of step 1 are counted against.
        max_seeds: most seeds tried in all.
        seeds_per_batch: seeds whose hypotheses are built and scored together.
        max_neighbours: most neighbours of a seed kept for its local graph (a random sample of them).
        consensus_size: correspondences of a local clique that enter its Kabsch fit.
        agree: hypotheses that must agree with the best before the search stops (0: try every seed).
        nms_radius_m: seed non-maximum-suppression radius on A in metres (None: the inlier threshold).
        power_iterations: power iterations for the local graphs' leading eigenvectors.
        refine_iterations: most reweighted refinement iterations.
    """

    compatibility_m: float | None = None
    landmarks: int = 400
    max_seeds: int = 64
    seeds_per_batch: int = 4
    max_neighbours: int = 256
    consensus_size: int = 48
    agree: int = 2
    nms_radius_m: float | None = None
    power_iterations: int = 6
    refine_iterations: int = 20

    def __post_init__(self) -> None:
        for name in ("landmarks", "max_seeds", "seeds_per_batch", "max_neighbours", "consensus_size", "power_iterations"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise HoryonInputError(f"cliques option {name} must be a positive integer, got {getattr(self, name)!r}")
        for name in ("agree", "refine_iterations"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise HoryonInputError(f"cliques option {name} must be ≥ 0, got {getattr(self, name)!r}")
        for name in ("compatibility_m", "nms_radius_m"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise HoryonInputError(f"cliques option {name} must be a positive number of metres or None, got {value!r}")


def _local_hypotheses(
    a32: torch.Tensor, q32: torch.Tensor, points_a: torch.Tensor, points_q: torch.Tensor, seeds: torch.Tensor,
    tol: float, weights: torch.Tensor | None, options: CliqueOptions, generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Steps 3–4 for (B,) seeds: (B, 3, 3) R, (B, 3) t float64 and (B,) bool usable."""
    rows = length_compatibility(a32, q32, tol, rows=seeds)  # (B, N), the seed itself 0
    rows[torch.arange(len(seeds), device=seeds.device), seeds] = 1.0
    k = int(min(options.max_neighbours, int(rows.sum(1).max())))
    # an unbiased sample of the neighbours: ranking by degree crowds a local clique into the object's
    # best-textured part, and its Kabsch fit is then worse conditioned
    rank = rows * (1.0 + torch.rand(rows.shape, generator=generator, device=rows.device, dtype=rows.dtype))
    rank[torch.arange(len(seeds), device=seeds.device), seeds] = float("inf")
    val, idx = torch.topk(rank, k, dim=1)
    valid = (val > 0).to(a32.dtype)
    local = batched_length_compatibility(a32[idx], q32[idx], tol) * valid[:, :, None] * valid[:, None, :]
    w = leading_eigenvector(local, iterations=options.power_iterations) * valid
    m = min(options.consensus_size, k)
    wk, pos = torch.topk(w, m, dim=1)
    return fit_sets(points_a, points_q, torch.gather(idx, 1, pos), wk, weights)


def clique_register(
    points_a: torch.Tensor,
    points_q: torch.Tensor,
    inlier_threshold_m: float,
    weights: torch.Tensor | None,
    generator: torch.Generator,
    options: CliqueOptions,
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Robust rigid fit of (N, 3) float64 correspondences (N ≥ 3, finite), see the module docstring.

    Returns:
        R (3, 3), t (3,) float64 of the best refined hypothesis (NaN R when no seed gave a usable
        hypothesis), and the number of hypotheses scored.
    """
    n = points_a.shape[0]
    dev = points_a.device
    tol = options.compatibility_m or inlier_threshold_m
    a32, q32 = points_a.to(torch.float32), points_q.to(torch.float32)
    cols = None if n <= options.landmarks else torch.randperm(n, generator=generator, device=dev)[: options.landmarks]
    degree = length_compatibility(a32, q32, tol, cols=cols).sum(1)
    seeds = select_seeds(degree, a32, options.nms_radius_m or inlier_threshold_m, min(options.max_seeds, n))
    centroid = points_a.mean(0)

    best_R = torch.full((3, 3), float("nan"), dtype=points_a.dtype, device=dev)
    best_t = torch.zeros(3, dtype=points_a.dtype, device=dev)
    best_count, scored, poses = -1, 0, []
    for start in range(0, len(seeds), options.seeds_per_batch):
        R, t, usable = _local_hypotheses(a32, q32, points_a, points_q, seeds[start : start + options.seeds_per_batch],
                                         tol, weights, options, generator)
        if not bool(usable.any()):
            continue
        R, t = R[usable], t[usable]
        scored += len(R)
        counts = count_inliers(R, t, a32, q32, inlier_threshold_m)
        i = int(torch.argmax(counts))
        if int(counts[i]) > best_count:
            best_R, best_t, best_count = R[i], t[i], int(counts[i])
        poses.append((R, t))
        if options.agree and best_count >= 6 and _agreeing(poses, best_R, best_t, centroid, inlier_threshold_m) > options.agree:
            break
    if best_count < 0:
        return best_R, best_t, 0
    R, t = refine(best_R, best_t, points_a, points_q, inlier_threshold_m, weights, options.refine_iterations, robust=True)
    return R, t, scored


def _agreeing(poses: list[tuple[torch.Tensor, torch.Tensor]], R: torch.Tensor, t: torch.Tensor, centroid: torch.Tensor, tol_m: float) -> int:
    """How many hypotheses (the best included) move A's centroid and three points 5 cm from it to
    within ``tol_m`` of where the best one moves them."""
    Rs = torch.cat([p[0] for p in poses])
    ts = torch.cat([p[1] for p in poses])
    probes = torch.cat([centroid[None, :], centroid[None, :] + torch.eye(3, dtype=centroid.dtype, device=centroid.device) * 0.05])
    moved = torch.einsum("kij,pj->kpi", Rs, probes) + ts[:, None, :]
    best = probes @ R.T + t
    return int(((moved - best[None]).norm(dim=-1).amax(1) < tol_m).sum())
