"""Back-projection and projection with pinhole intrinsics (see :mod:`horyon.core.frame` for the pixel convention).

Functions take numpy arrays; ``*_torch`` twins serve the model on any device.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from horyon.errors import HoryonInputError

if TYPE_CHECKING:  # torch is imported lazily: readers and metrics must not pay for it
    import torch


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 pose to (N, 3) points: ``R p + t``. Works for numpy or torch inputs."""
    if type(points).__module__.startswith("torch"):
        import torch

        T_t = torch.as_tensor(T, dtype=points.dtype, device=points.device)
        return points @ T_t[:3, :3].T + T_t[:3, 3]
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points) @ T[:3, :3].T + T[:3, 3]


def project_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera points → (N, 2) continuous image coordinates ``(u, v)``; z must be > 0.

    The pixel index holding a projected point is ``floor(uv)``.
    """
    K = np.asarray(K, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    z = pts[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pts[:, 0] / z + K[0, 2]
        v = K[1, 1] * pts[:, 1] / z + K[1, 2]
    return np.stack([u, v], axis=1)


def backproject_pixels(
    pixels_uv: np.ndarray, depth_m: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Lift integer pixel indices ``(u, v)`` with the depth map to camera points (metres).

    Args:
        pixels_uv: (N, 2) integer pixel indices (column u, row v).
        depth_m: (H, W) z-depth in metres, 0 = invalid.
        K: 3×3 camera matrix.

    Returns:
        points: (M, 3) float64 points of the pixels that have valid depth (pixel centres u+0.5, v+0.5).
        kept: (N,) bool, which input pixels produced a point (inside the image, finite depth > 0).
    """
    uv = np.asarray(pixels_uv)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise HoryonInputError(f"pixels_uv: expected shape (N, 2), got {uv.shape}")
    uv = np.floor(uv).astype(np.int64)
    h, w = depth_m.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    z = np.zeros(len(uv), dtype=np.float64)
    z[inside] = depth_m[uv[inside, 1], uv[inside, 0]]
    kept = inside & np.isfinite(z) & (z > 0)
    K = np.asarray(K, dtype=np.float64)
    u = uv[kept, 0] + 0.5
    v = uv[kept, 1] + 0.5
    zk = z[kept]
    pts = np.stack([(u - K[0, 2]) * zk / K[0, 0], (v - K[1, 2]) * zk / K[1, 1], zk], axis=1)
    return pts, kept


def backproject_depth_map(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All valid (optionally masked) pixels of a depth map → ((M, 3) points in metres, (M, 2) pixel indices)."""
    valid = depth_m > 0
    if mask is not None:
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    uv = np.stack([u, v], axis=1)
    pts, _ = backproject_pixels(uv, depth_m, K)
    return pts, uv


def backproject_pixels_torch(pixels_uv: "torch.Tensor", depth_m: "torch.Tensor", K: "torch.Tensor") -> "torch.Tensor":
    """Torch twin of :func:`backproject_pixels` for in-bounds pixels: (N, 2) long → (N, 3) points.

    Pixels with depth 0 give z = 0 points; callers filter with ``depth > 0``.
    """
    u = pixels_uv[:, 0]
    v = pixels_uv[:, 1]
    import torch

    z = depth_m[v, u]
    x = (u.to(z.dtype) + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v.to(z.dtype) + 0.5 - K[1, 2]) * z / K[1, 1]
    return torch.stack([x, y, z], dim=1)
