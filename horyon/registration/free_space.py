"""Free-space violations: how much of an object a pose puts where the other camera sees through.

A depth camera that measures depth ``z_obs`` at a pixel has seen empty space along that ray up
to ``z_obs``. A pose hypothesis that places object points in front of that surface (by more than
a margin) claims the object occupies space the camera saw through; points behind it are merely
occluded and say nothing. Steps, for object points of one view and a pose into the other:

1. transform the points into the other camera and project them (pinhole ``K``; pixel ``(u, v)``
   covers ``[u, u + 1) × [v, v + 1)``);
2. keep the points that land inside the image on a pixel with depth (> 0): the others cannot be
   checked;
3. the violation share is the fraction of those points with ``z < z_obs − margin_m``.

ICP fitness only rewards points that find a partner; it cannot see a pose that slides the object
along its own surface into space the other view shows empty. The pipeline scores its refined
hypotheses by fitness minus the violation shares in both directions (``refine.free_space``).
Cost: one projection of the object's pixels per pose, ≈1 ms for 10⁴ points.
"""

from __future__ import annotations

import numpy as np

from horyon.errors import HoryonInputError
from horyon.geometry.camera import project_points, transform_points


def free_space_violations(
    points_m: np.ndarray, T_m: np.ndarray, depth_m: np.ndarray, K: np.ndarray, margin_m: float
) -> float:
    """Share of ``points_m`` (N, 3, metres, source camera) that the pose ``T_m`` (4×4, source →
    target camera, metres) puts more than ``margin_m`` in front of the target's observed
    ``depth_m`` (H, W, metres, 0 = no measurement), among those landing on a pixel with depth
    (module doc). 0.0 when no point can be checked."""
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T_m, dtype=np.float64)
    if T.shape != (4, 4):
        raise HoryonInputError(f"free_space_violations: T_m must be 4x4, got {T.shape}")
    if not margin_m >= 0:
        raise HoryonInputError(f"free_space_violations: margin_m must be ≥ 0 (metres), got {margin_m}")
    p = transform_points(T, points)
    p = p[p[:, 2] > 0]
    z = p[:, 2]
    u, v = np.floor(project_points(p, K)).astype(np.int64).T
    H, W = depth_m.shape
    inside = (u >= 0) & (v >= 0) & (u < W) & (v < H)
    observed = depth_m[v[inside], u[inside]]
    checked = observed > 0
    n = int(checked.sum())
    if n == 0:
        return 0.0
    return float((z[inside][checked] < observed[checked] - margin_m).sum() / n)
