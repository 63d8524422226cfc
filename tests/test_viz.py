"""Pictures: pose overlay (mesh and point-cloud variants), matches, masks."""

from __future__ import annotations

import cv2
import numpy as np

from horyon.geometry.pose import make_pose
from horyon.core.contracts import PoseEstimate
from horyon.core.mesh import Mesh
from horyon.core.frame import Intrinsics, RGBDFrame
from horyon.viz import pose_overlay, save_pair_pictures
from horyon.viz.draw import darken

W, H = 160, 120
K = Intrinsics(150.0, 150.0, W / 2, H / 2, W, H)


def cube_mm(side: float = 60.0) -> Mesh:
    v = (np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) - 0.5) * side
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return Mesh(v, np.array(f))


def scene() -> tuple[RGBDFrame, RGBDFrame, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = rng.integers(60, 200, (H, W, 3)).astype(np.uint8)
    depth = np.zeros((H, W), np.float32)
    mask = np.zeros((H, W), bool)
    mask[40:80, 60:100] = True
    depth[mask] = 0.5
    return RGBDFrame(rgb, depth, K, "a"), RGBDFrame(rgb.copy(), depth.copy(), K, "q"), mask


def estimate(success: bool = True, shift_m: float = 0.0) -> PoseEstimate:
    n = 12
    uv = np.stack([np.arange(n) * 3 + 60, np.full(n, 60)], axis=1)
    inl = np.arange(n) % 3 != 0
    T = make_pose(np.eye(3), [shift_m, 0.0, 0.0])
    if not success:
        return PoseEstimate.failure("too few matches: 2", matches_anchor_uv=uv[:2], matches_query_uv=uv[:2], inliers=inl[:2])
    return PoseEstimate(T, True, n_matches=n, n_inliers=int(inl.sum()), matches_anchor_uv=uv, matches_query_uv=uv,
                        inliers=inl, boxes=((60, 40, 40, 40), (60, 40, 40, 40)))


def test_mesh_overlay_colours_the_projected_model():
    a, q, _ = scene()
    T_a = make_pose(np.eye(3), [0.0, 0.0, 500.0])  # cube 0.5 m in front of the camera
    img = pose_overlay(a, q, estimate(), cube_mm(), T_a)
    assert img.shape == (H, W, 3)
    centre = img[H // 2, W // 2]
    assert centre.max() >= 50 and not np.array_equal(centre, darken(q.rgb)[H // 2, W // 2])


def test_point_cloud_overlay_moves_with_the_pose_and_gt_panel_is_added():
    a, q, mask = scene()
    still = pose_overlay(a, q, estimate(), anchor_mask=mask)
    moved = pose_overlay(a, q, estimate(shift_m=0.05), anchor_mask=mask)
    both = pose_overlay(a, q, estimate(), anchor_mask=mask, T_gt_a2q_m=np.eye(4))
    changed = np.any(still != darken(q.rgb), axis=2)
    changed[:20] = False  # caption band
    v, u = np.nonzero(changed)
    assert 55 <= u.mean() <= 105 and 35 <= v.mean() <= 85  # drawn where the object is (identity pose)
    shifted = np.any(moved != darken(q.rgb), axis=2)
    shifted[:20] = False
    assert np.nonzero(shifted)[1].mean() > u.mean() + 5  # 5 cm along +x at 0.5 m: ~15 px to the right
    assert both.shape[1] > 2 * W and both.shape[0] == H


def test_save_pair_pictures_writes_readable_pngs(tmp_path):
    a, q, mask = scene()
    T_a = make_pose(np.eye(3), [0.0, 0.0, 500.0])
    paths = save_pair_pictures(tmp_path, 3, a, q, estimate(), cube_mm(), T_a, np.eye(4), mask, mask)
    assert [p.name for p in paths] == ["000003_overlay.png", "000003_matches.png", "000003_masks.png"]
    for p in paths:
        img = cv2.imread(str(p))
        assert img is not None and img.ndim == 3
    matches = cv2.imread(str(paths[1]))[..., ::-1]
    green = (matches[..., 1] > 180) & (matches[..., 0] < 100) & (matches[..., 2] < 100)
    red = (matches[..., 0] > 180) & (matches[..., 1] < 100) & (matches[..., 2] < 100)
    assert green.sum() > 20 and red.sum() > 5


def test_pictures_of_a_failed_estimate(tmp_path):
    a, q, _ = scene()
    paths = save_pair_pictures(tmp_path, "fail", a, q, estimate(success=False))
    assert [p.name for p in paths] == ["fail_overlay.png", "fail_matches.png"]


def test_matches_picture_shows_inliers_clearly_and_outliers_faint():
    """Issue 19, item 14: with 2 % inliers the green lines must stand out of the red ones."""
    from horyon.viz.pictures import GREEN, RED, _zoom_crop, matches_picture

    W, H = 160, 120
    rgb = np.full((H, W, 3), 128, np.uint8)
    frame = RGBDFrame(rgb, np.ones((H, W), np.float32), Intrinsics(150.0, 150.0, W / 2, H / 2, W, H))
    uv = np.array([[40, 30], [120, 90]])
    est = PoseEstimate(np.eye(4), True, n_matches=2, n_inliers=1, matches_anchor_uv=uv, matches_query_uv=uv,
                       inliers=np.array([True, False]), boxes=((0, 0, W, H), (0, 0, W, H)))
    img = matches_picture(frame, frame, est, size_px=160)
    (ga, gv), (ra, rv) = _zoom_crop(frame, (0, 0, W, H), 160).full_to_crop(uv + 0.5).astype(int)
    green_dot, red_dot = img[gv, ga], img[rv, ra]
    assert tuple(int(v) for v in green_dot) == tuple(GREEN)
    assert tuple(int(v) for v in red_dot) != tuple(RED) and red_dot[0] > red_dot[1]  # a faint red tint of the grey
