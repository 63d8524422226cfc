"""Ground-truth pixel correspondences between two views of an object, and their flip update."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from horyon.errors import HoryonInputError


def _object_points(depth_m: torch.Tensor, mask: torch.Tensor, K: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Masked pixels with depth > 0 → ((N, 3) camera points in metres, (N,) flat row-major indices)."""
    depth = depth_m.detach().double().cpu()
    valid = mask.bool().cpu() & torch.isfinite(depth) & (depth > 0)
    flat = torch.nonzero(valid.flatten()).squeeze(1)
    w = depth.shape[1]
    v, u = torch.div(flat, w, rounding_mode="floor"), flat % w
    z = depth.flatten()[flat]
    K = torch.as_tensor(K, dtype=torch.float64).cpu()
    # pixel index i has its centre at i + 0.5 (horyon.core.frame convention)
    x = (u.double() + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (v.double() + 0.5 - K[1, 2]) * z / K[1, 1]
    return torch.stack([x, y, z], 1).numpy(), flat.numpy()


def gt_correspondences(
    depth_a_m: torch.Tensor,
    mask_a: torch.Tensor,
    K_a: torch.Tensor,
    depth_q_m: torch.Tensor,
    mask_q: torch.Tensor,
    K_q: torch.Tensor,
    T_a2q_m: torch.Tensor,
    radius_m: float = 0.005,
    max_matches: int = 2000,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Matches between A's and Q's object pixels from depth and the GT relative pose.

    depth_*_m (h, w) z-depth in metres (0 = none) on the grid whose 3×3 intrinsics are K_*;
    mask_* (h, w) bool object masks; T_a2q_m (4, 4) maps A-camera points to Q-camera points (metres).
    A's object pixels are lifted, moved into Q's frame and paired with their 3D nearest neighbour
    among Q's object points when closer than ``radius_m`` (occluded points find none). At most
    ``max_matches`` pairs are kept, a random subset (``generator``).
    Returns (idx_a, idx_q): (M,) long flat row-major indices into h_a·w_a and h_q·w_q.
    """
    T = torch.as_tensor(T_a2q_m, dtype=torch.float64).cpu()
    if T.shape != (4, 4):
        raise HoryonInputError(f"T_a2q_m must be 4x4, got {tuple(T.shape)}")
    for name, d, m in (("A", depth_a_m, mask_a), ("Q", depth_q_m, mask_q)):
        if d.ndim != 2 or tuple(d.shape) != tuple(m.shape):
            raise HoryonInputError(f"view {name}: depth {tuple(d.shape)} and mask {tuple(m.shape)} must be the same (h, w)")
    empty = torch.zeros(0, dtype=torch.long)
    pts_a, flat_a = _object_points(depth_a_m, mask_a, K_a)
    pts_q, flat_q = _object_points(depth_q_m, mask_q, K_q)
    if len(pts_a) == 0 or len(pts_q) == 0:
        return empty, empty.clone()
    pts_a_in_q = pts_a @ T[:3, :3].numpy().T + T[:3, 3].numpy()
    dist, nn = cKDTree(pts_q).query(pts_a_in_q, k=1, distance_upper_bound=radius_m)
    hit = np.isfinite(dist)
    idx_a = torch.from_numpy(flat_a[hit])
    idx_q = torch.from_numpy(flat_q[nn[hit]])
    if len(idx_a) > max_matches:
        pick = torch.randperm(len(idx_a), generator=generator)[:max_matches]
        idx_a, idx_q = idx_a[pick], idx_q[pick]
    return idx_a, idx_q


def flip_correspondences(idx: torch.Tensor, h: int, w: int, horizontal: bool) -> torch.Tensor:
    """Flat row-major indices into an h×w grid → the same pixels' indices after flipping the grid.

    ``horizontal`` mirrors columns (``torch.flip(x, dims=[-1])``), otherwise rows (``dims=[-2]``).
    """
    row, col = torch.div(idx, w, rounding_mode="floor"), idx % w
    if horizontal:
        col = w - 1 - col
    else:
        row = h - 1 - row
    return row * w + col
