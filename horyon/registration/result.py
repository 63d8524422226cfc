"""The result of :func:`horyon.registration.register`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RegistrationResult:
    """A rigid fit of corresponding 3D points.

    Attributes:
        transform: (4, 4) float64 ``T`` with ``Q ≈ R·A + t`` (metres). The identity when
            ``success`` is False: never use it without checking ``success``.
        inliers: (N,) bool, correspondences with residual ``‖T·a − q‖ < inlier_threshold_m``.
        success: whether a well-determined transform with enough inliers was found.
        reason: why it failed ("" on success).
        n_inliers: ``inliers.sum()``.
        method: the method that produced it (``"kabsch"``, ``"ransac"``, ``"sc2"``).
        inlier_rmse_m: RMS residual of the inliers in metres (``nan`` when there are none).
        n_hypotheses: rigid hypotheses scored (1 for ``kabsch``).
        alternatives: the runner-up hypotheses that move the points elsewhere, each a successful
            result of its own (``sc2`` with ``hypotheses`` > 1; empty otherwise), best first. The
            transform above has the most inliers; a caller with other evidence (the pipeline's
            ICP on the masked depth) may prefer one of these.
    """

    transform: np.ndarray
    inliers: np.ndarray
    success: bool
    reason: str
    n_inliers: int
    method: str
    inlier_rmse_m: float = float("nan")
    n_hypotheses: int = 0
    alternatives: tuple["RegistrationResult", ...] = ()

    @classmethod
    def failure(cls, reason: str, n: int, method: str, inliers: np.ndarray | None = None, n_hypotheses: int = 0) -> "RegistrationResult":
        """A failed result: identity transform, ``reason`` says why."""
        mask = np.zeros(n, dtype=bool) if inliers is None else np.asarray(inliers, dtype=bool)
        return cls(np.eye(4), mask, False, reason, int(mask.sum()), method, float("nan"), n_hypotheses)
