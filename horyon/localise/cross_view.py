"""Cross-view choice: the prompted object appears in both views, so pick its two regions together.

Each view's region scorer gives probabilities ``p`` over its proposals. With descriptors ``d``
(:func:`~horyon.model.region_scorer.region_descriptors`), two regions look alike when their
descriptors (colour names, RGB statistics, pooled CNN features; area, aspect and metric size left
out, since the first two change with the viewpoint and the part of an object in view changes the last) have a high cosine. The pair chosen maximises

    log p_a(i) + log p_q(j) + w · cos(d_a(i), d_q(j)),

and with one view's region known (the user's box: the half-known case) only j is chosen, with
the known region's descriptor as reference. ``w = 0`` is the independent per-view choice. A
second similarity, the cosine of the ImageNet classifier's pooled features of the two regions'
crops (:meth:`horyon.localise.label_evidence.LabelEvidence.embeddings`, a real-image feature that
the renders did not shape), is added with its own weight (:func:`weighted_similarity`), and a
third, the agreement of the two regions' metric size (:func:`size_agreement`): a rigid object
is as big in both views, and of its measured sizes the height of its top above the support plane
and the longer side of its footprint change least with the viewpoint.

With neither box given, the two views are "found" or "not found" together
(:func:`pair_confidence`): the object is in both views by the task's premise, so a confident view
vouches for a doubtful one, and a pair with one view missing gives no pose anyway. A box the
user gives counts as a view found with probability 1.

:func:`ranked_pairs` lists the next best pairs by the same score, for a caller that can check
them another way (the pipeline's ``pose_checked_pairs``: a pose from each, judged by the depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RegionFeatures:
    """What the cross-view choice compares of R regions of one view: region-scorer descriptors
    (R, D), the classifier's pooled features of their crops (R, C), and their metric extents (R, 4)
    in metres (:func:`~horyon.localise.depth_proposals.region_extents_m`); None where not computed."""

    descriptors: np.ndarray
    embeddings: np.ndarray | None = None
    extents_m: np.ndarray | None = None


def unit_rows(x: np.ndarray) -> np.ndarray:
    """(P, C) rows scaled to unit length (float64; an all-zero row stays zero)."""
    x = np.asarray(x, np.float64)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-9)


def appearance(descriptors: np.ndarray, appearance_dim: int) -> np.ndarray:
    """(P, D) descriptors → (P, appearance_dim) unit vectors of their leading appearance columns."""
    return unit_rows(np.asarray(descriptors)[:, :appearance_dim])


def appearance_similarity(descriptors_a: np.ndarray, descriptors_q: np.ndarray, appearance_dim: int) -> np.ndarray:
    """(Pa, Pq) cosine similarity of the regions' appearance
    (:attr:`~horyon.model.region_scorer.RegionScorerConfig.appearance_dim` leading columns)."""
    return appearance(descriptors_a, appearance_dim) @ appearance(descriptors_q, appearance_dim).T


def cosine_similarity(x_a: np.ndarray, x_q: np.ndarray) -> np.ndarray:
    """(Pa, Pq) cosine of the rows of ``x_a`` (Pa, C) and ``x_q`` (Pq, C)."""
    return unit_rows(x_a) @ unit_rows(x_q).T


#: The columns of :func:`~horyon.localise.depth_proposals.region_extents_m` that
#: :func:`size_agreement` compares: the top's height above the plane, the footprint's longer side.
SIZE_COLUMNS = (0, 2)


def size_agreement(extents_a_m: np.ndarray, extents_q_m: np.ndarray, floor_m: float = 0.001) -> np.ndarray:
    """(Pa, Pq) agreement of the regions' metric size: ``−Σ_c |log(e_a[c] / e_q[c])|`` over the
    :data:`SIZE_COLUMNS` of their (P, 4) extents in metres
    (:func:`~horyon.localise.depth_proposals.region_extents_m`), each floored
    at ``floor_m``. 0 for equal sizes; −log 2 ≈ −0.69 for each size that doubles."""
    cols = list(SIZE_COLUMNS)
    log_a = np.log(np.maximum(np.asarray(extents_a_m, np.float64)[:, cols], floor_m))
    log_q = np.log(np.maximum(np.asarray(extents_q_m, np.float64)[:, cols], floor_m))
    return -np.abs(log_a[:, None, :] - log_q[None, :, :]).sum(-1)


def weighted_similarity(terms: list[tuple[float, np.ndarray | None]]) -> np.ndarray:
    """Σ weight · similarity over the (weight, (Pa, Pq) similarity) terms whose weight is > 0."""
    used = [w * np.asarray(s, np.float64) for w, s in terms if w > 0 and s is not None]
    if not used:
        raise ValueError("weighted_similarity: no term with a positive weight")
    return np.sum(used, axis=0)


def region_similarity(
    a: RegionFeatures, q: RegionFeatures, appearance_dim: int,
    appearance_weight: float, embedding_weight: float, size_weight: float,
) -> np.ndarray:
    """(Ra, Rq) :func:`weighted_similarity` of the descriptors' appearance, the classifier features'
    cosine and the sizes' agreement; a term either side lacks is left out, and with none left the
    similarity is 0 (e.g. sizes alone, against a given box that no proposal fills)."""
    embedded = a.embeddings is not None and q.embeddings is not None
    sized = a.extents_m is not None and q.extents_m is not None
    terms = [
        (appearance_weight, appearance_similarity(a.descriptors, q.descriptors, appearance_dim)),
        (embedding_weight, cosine_similarity(a.embeddings, q.embeddings) if embedded else None),
        (size_weight, size_agreement(a.extents_m, q.extents_m) if sized else None),
    ]
    if not any(w > 0 and s is not None for w, s in terms):
        return np.zeros((len(a.descriptors), len(q.descriptors)))
    return weighted_similarity(terms)


def pair_confidence(p_a: np.ndarray, p_q: np.ndarray, i: int, j: int) -> float:
    """sqrt(p_a(i) · p_q(j)): the chosen pair's confidence, compared with the per-view threshold."""
    return float(np.sqrt(float(p_a[i]) * float(p_q[j])))


def _log(p: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(np.asarray(p, np.float64), 1e-12))


def ranked_pairs(p_a: np.ndarray, p_q: np.ndarray, similarity: np.ndarray, weight: float, k: int) -> list[tuple[int, int]]:
    """The ``k`` pairs (i, j) with the highest pair score of the module doc, best first (ties in
    row-major order); ``p_*`` exclude "not here"."""
    score = _log(p_a)[:, None] + _log(p_q)[None, :] + weight * np.asarray(similarity, np.float64)
    order = np.argsort(-score.reshape(-1), kind="stable")[: max(int(k), 1)]
    return [(int(i), int(j)) for i, j in zip(*np.unravel_index(order, score.shape))]


def joint_choice(p_a: np.ndarray, p_q: np.ndarray, similarity: np.ndarray, weight: float) -> tuple[int, int]:
    """(i, j) maximising the pair score of the module doc; ``p_*`` exclude "not here"."""
    return ranked_pairs(p_a, p_q, similarity, weight, 1)[0]


def reference_choice(p: np.ndarray, similarity_to_reference: np.ndarray, weight: float) -> int:
    """j maximising ``log p(j) + w · cos(reference, d(j))``."""
    return int(np.argmax(_log(p) + weight * np.asarray(similarity_to_reference, np.float64)))
