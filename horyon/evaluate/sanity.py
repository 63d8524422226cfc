"""Sanity "methods" for the evaluation runner: they read the ground truth instead of the images.

``gt`` must score AR = ADD = 100 (it checks the runner and the metrics end to end);
``identity`` (T_A→Q = I, i.e. the query pose is guessed as the anchor's) gives the numbers the
formulas predict for "no motion". Poses are 4×4 float64 model→camera, translation in mm.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from horyon.core.units import relative_pose


def gt_a2q_mm(T_a_m2c_mm: np.ndarray, T_q_m2c_mm: np.ndarray) -> np.ndarray:
    """Ground-truth relative pose T_A→Q = T_Q · T_A⁻¹ (true inverse: stored rotations may be non-orthonormal)."""
    return relative_pose(T_a_m2c_mm, T_q_m2c_mm)


def identity_a2q_mm(T_a_m2c_mm: np.ndarray, T_q_m2c_mm: np.ndarray) -> np.ndarray:
    """T_A→Q = I: the object is assumed not to have moved between the two camera frames."""
    return np.eye(4, dtype=np.float64)


SANITY_METHODS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "gt": gt_a2q_mm,
    "identity": identity_a2q_mm,
}
