"""GT correspondences from depth + pose on synthetic scenes, and their update under flips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.geometry.pose import invert_pose
from horyon.model.correspondences import flip_correspondences, gt_correspondences

K64 = torch.tensor([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]], dtype=torch.float64)


def test_plane_translation_recovers_the_pixel_shift() -> None:
    # A fronto-parallel plane at 1 m; the camera moves so points shift by +0.02 m in x:
    # at f = 100 px that is exactly +2 columns; pixels are 1 cm apart, the radius 5 mm.
    depth = torch.ones(64, 64, dtype=torch.float64)
    mask_a = torch.zeros(64, 64, dtype=torch.bool)
    mask_a[10:30, 10:40] = True
    mask_q = torch.roll(mask_a, shifts=2, dims=1)
    mask_q[:, 40:] = False  # Q sees only part of the object: those pixels of A find nothing
    T = torch.eye(4, dtype=torch.float64)
    T[0, 3] = 0.02
    idx_a, idx_q = gt_correspondences(depth, mask_a, K64, depth, mask_q, K64, T, max_matches=10_000)
    assert torch.equal(idx_q, idx_a + 2)
    assert len(idx_a) == int(mask_q.sum())
    sub_a, sub_q = gt_correspondences(depth, mask_a, K64, depth, mask_q, K64, T, max_matches=50, generator=torch.Generator().manual_seed(0))
    assert len(sub_a) == 50 and torch.equal(sub_q, sub_a + 2)


def _rotation_y(deg: float) -> np.ndarray:
    r = np.radians(deg)
    return np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])


def test_rendered_box_matches_are_geometrically_consistent() -> None:
    trimesh = pytest.importorskip("trimesh")
    from horyon.core.mesh import Mesh
    from horyon.render.raycast import Renderer

    box = trimesh.creation.box(extents=(0.1, 0.08, 0.06))
    mesh = Mesh(np.asarray(box.vertices), np.asarray(box.faces))
    K = np.array([[120.0, 0, 48], [0, 120.0, 48], [0, 0, 1]])
    T_a = np.eye(4)
    T_a[:3, :3] = _rotation_y(30) @ np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]])
    T_a[:3, 3] = [0.0, 0.0, 0.4]
    T_q = np.eye(4)
    T_q[:3, :3] = _rotation_y(-15) @ T_a[:3, :3]
    T_q[:3, 3] = [0.02, -0.01, 0.45]
    r = Renderer(96, 96)
    out_a, out_q = r.render([mesh], [T_a], K), r.render([mesh], [T_q], K)
    T_a2q = T_q @ invert_pose(T_a)
    depth_a, depth_q = torch.from_numpy(out_a.depth), torch.from_numpy(out_q.depth)
    mask_a, mask_q = torch.from_numpy(out_a.object_index >= 0), torch.from_numpy(out_q.object_index >= 0)
    Kt = torch.from_numpy(K)
    idx_a, idx_q = gt_correspondences(depth_a, mask_a, Kt, depth_q, mask_q, Kt, torch.from_numpy(T_a2q), radius_m=0.004)
    assert 300 < len(idx_a) <= 2000
    assert mask_a.flatten()[idx_a].all() and mask_q.flatten()[idx_q].all()

    def lift(depth: np.ndarray, idx: np.ndarray) -> np.ndarray:
        v, u = idx // 96, idx % 96
        z = depth.reshape(-1)[idx].astype(np.float64)
        return np.stack([(u + 0.5 - 48) * z / 120, (v + 0.5 - 48) * z / 120, z], 1)

    pa = lift(out_a.depth, idx_a.numpy()) @ T_a2q[:3, :3].T + T_a2q[:3, 3]
    pq = lift(out_q.depth, idx_q.numpy())
    assert np.linalg.norm(pa - pq, axis=1).max() < 0.004
    # the A point projects into (or next to) its Q pixel
    uv = pa[:, :2] / pa[:, 2:] * 120 + 48
    cell = np.stack([idx_q.numpy() % 96 + 0.5, idx_q.numpy() // 96 + 0.5], 1)
    assert np.abs(uv - cell).max() < 2.0
    # a wrong pose finds (almost) nothing
    T_bad = T_a2q.copy()
    T_bad[:3, 3] += [0.05, 0, 0]
    bad_a, _ = gt_correspondences(depth_a, mask_a, Kt, depth_q, mask_q, Kt, torch.from_numpy(T_bad), radius_m=0.004)
    assert len(bad_a) < 0.2 * len(idx_a)


def test_empty_masks_and_bad_shapes() -> None:
    depth = torch.ones(8, 8)
    none = torch.zeros(8, 8, dtype=torch.bool)
    idx_a, idx_q = gt_correspondences(depth, none, K64, depth, none, K64, torch.eye(4))
    assert len(idx_a) == 0 and len(idx_q) == 0
    with pytest.raises(HoryonInputError):
        gt_correspondences(depth, torch.ones(4, 4, dtype=torch.bool), K64, depth, none, K64, torch.eye(4))
    with pytest.raises(HoryonInputError):
        gt_correspondences(depth, none, K64, depth, none, K64, torch.eye(3))


@pytest.mark.parametrize("horizontal", [True, False])
def test_flips_keep_correspondences_consistent(horizontal: bool) -> None:
    g = torch.Generator().manual_seed(0)
    h, w = 6, 10
    feat_a, feat_q = torch.randn(3, h, w, generator=g), torch.randn(3, h, w, generator=g)
    idx_a, idx_q = torch.randperm(h * w, generator=g)[:20], torch.randperm(h * w, generator=g)[:20]
    dims = [-1] if horizontal else [-2]
    fa, fq = torch.flip(feat_a, dims), torch.flip(feat_q, dims)
    new_a = flip_correspondences(idx_a, h, w, horizontal)
    new_q = flip_correspondences(idx_q, h, w, horizontal)
    # each match still joins the same two features after flipping the maps
    assert torch.equal(fa.flatten(1)[:, new_a], feat_a.flatten(1)[:, idx_a])
    assert torch.equal(fq.flatten(1)[:, new_q], feat_q.flatten(1)[:, idx_q])
    assert torch.equal(flip_correspondences(new_a, h, w, horizontal), idx_a)
