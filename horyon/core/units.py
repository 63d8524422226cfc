"""Unit changes of rigid poses: 4×4 float64 transforms whose translation is in metres or millimetres.

Datasets store poses in millimetres (BOP), the pipeline works in metres (depth is metres): these are
the only places that scale a translation.
"""

from __future__ import annotations

import numpy as np


def pose_m_to_mm(T_m: np.ndarray) -> np.ndarray:
    """(4, 4) pose with translation in metres → a float64 copy with translation in millimetres."""
    T = np.array(T_m, dtype=np.float64)
    T[:3, 3] *= 1000.0
    return T


def pose_mm_to_m(T_mm: np.ndarray) -> np.ndarray:
    """(4, 4) pose with translation in millimetres → a float64 copy with translation in metres."""
    T = np.array(T_mm, dtype=np.float64)
    T[:3, 3] /= 1000.0
    return T


def relative_pose(T_m2a: np.ndarray, T_m2q: np.ndarray) -> np.ndarray:
    """T_A→Q = T_m2q · T_m2a⁻¹ from two model-to-camera poses (both in one unit, kept); a true 4×4
    inverse, not Rᵀ: stored BOP rotations may be slightly non-orthonormal."""
    return np.asarray(T_m2q, dtype=np.float64) @ np.linalg.inv(np.asarray(T_m2a, dtype=np.float64))
