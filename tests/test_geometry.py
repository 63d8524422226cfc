"""Camera geometry and the square crop: property tests (hypothesis) of the exact maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from horyon.errors import HoryonInputError
from horyon.geometry import (
    SquareCrop,
    backproject_depth_map,
    backproject_pixels,
    box_from_mask,
    invert_pose,
    make_pose,
    project_points,
    square_crop_from_box,
    transform_points,
)
from horyon.geometry.camera import backproject_pixels_torch
from horyon.geometry.crop import full_crop
from horyon.core.frame import Intrinsics

finite = dict(allow_nan=False, allow_infinity=False)

intrinsics_st = st.builds(
    lambda fx, fy, cx, cy, w, h: Intrinsics(fx, fy, cx, cy, w, h),
    st.floats(100, 2000), st.floats(100, 2000), st.floats(0, 640), st.floats(0, 480),
    st.integers(8, 64), st.integers(8, 64),
)
crop_st = st.builds(
    SquareCrop,
    x0=st.floats(-500, 1500, **finite),
    y0=st.floats(-500, 1500, **finite),
    side=st.floats(4.0, 2000.0, **finite),
    size=st.integers(1, 512),
)


def _rotation(angles: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(angles).as_matrix()


# ---------------------------------------------------------------- crop maps


@settings(deadline=None)  # timings vary on a shared CPU
@given(crop=crop_st, uv=arrays(np.float64, (20, 2), elements=st.floats(-2000, 4000, **finite)))
def test_crop_maps_round_trip(crop: SquareCrop, uv: np.ndarray) -> None:
    back = crop.crop_to_full(crop.full_to_crop(uv))
    np.testing.assert_allclose(back, uv, rtol=0, atol=1e-9 * (1 + np.abs(uv).max() + abs(crop.x0) + abs(crop.y0)))
    fwd = crop.full_to_crop(crop.crop_to_full(uv))
    np.testing.assert_allclose(fwd, uv, rtol=0, atol=1e-9 * (1 + np.abs(uv).max()) * max(1.0, crop.scale))


@settings(deadline=None)  # timings vary on a shared CPU
@given(
    x0=st.integers(-50, 50), y0=st.integers(-50, 50), side=st.sampled_from([2, 4, 8, 16, 32, 64, 128]),
    size=st.sampled_from([2, 4, 8, 16, 32, 64, 128]), uv=arrays(np.float64, (10, 2), elements=st.integers(-300, 300)),
)
def test_crop_maps_are_bit_exact_for_dyadic_crops(x0: int, y0: int, side: int, size: int, uv: np.ndarray) -> None:
    """Integer offsets and power-of-two scales: float arithmetic is exact, so the round trip is too."""
    crop = SquareCrop(float(x0), float(y0), float(side), size)
    np.testing.assert_array_equal(crop.crop_to_full(crop.full_to_crop(uv + 0.5)), uv + 0.5)


@settings(deadline=None)  # timings vary on a shared CPU
@given(crop=crop_st, idx=arrays(np.int64, (30, 2), elements=st.integers(-600, 2000)))
def test_pixel_index_maps_hold_the_pixel_centres(crop: SquareCrop, idx: np.ndarray) -> None:
    # full pixel → crop pixel: the crop pixel's square contains the full pixel's centre
    c = crop.full_pixels_to_crop_pixels(idx)
    centre = crop.full_to_crop(idx + 0.5)
    assert np.all((c <= centre + 1e-9) & (centre < c + 1 + 1e-9))
    # crop pixel → full pixel: the full pixel's square contains the crop pixel's centre
    f = crop.crop_pixels_to_full_pixels(idx)
    centre = crop.crop_to_full(idx + 0.5)
    assert np.all((f <= centre + 1e-9) & (centre < f + 1 + 1e-9))
    assert c.dtype == np.int64 and f.dtype == np.int64


@settings(deadline=None)  # timings vary on a shared CPU
@given(x0=st.integers(-20, 20), y0=st.integers(-20, 20), size=st.integers(1, 40), k=st.integers(1, 4),
       idx=arrays(np.int64, (25, 2), elements=st.integers(0, 160)))
def test_pixel_index_maps_invert_each_other_at_integer_scales(x0: int, y0: int, size: int, k: int, idx: np.ndarray) -> None:
    up = SquareCrop(float(x0), float(y0), float(size), size * k)  # each full pixel → k×k crop pixels
    np.testing.assert_array_equal(up.crop_pixels_to_full_pixels(up.full_pixels_to_crop_pixels(idx)), idx)
    down = SquareCrop(float(x0), float(y0), float(size * k), size)  # each crop pixel ← k×k full pixels
    np.testing.assert_array_equal(down.full_pixels_to_crop_pixels(down.crop_pixels_to_full_pixels(idx)), idx)


@settings(max_examples=60, deadline=None)
@given(x0=st.integers(-10, 30), y0=st.integers(-10, 30), side=st.integers(4, 24), k=st.integers(1, 4), seed=st.integers(0, 2**31 - 1))
def test_apply_puts_each_full_pixel_at_its_crop_pixel(x0: int, y0: int, side: int, k: int, seed: int) -> None:
    """Integer up-scale k: the crop pixel named by ``full_pixels_to_crop_pixels`` shows that full pixel."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(40, 50, 3), dtype=np.uint8)
    crop = SquareCrop(float(x0), float(y0), float(side), side * k)
    v, u = np.mgrid[0:40, 0:50]
    full = np.stack([u.ravel(), v.ravel()], 1)
    c = crop.full_pixels_to_crop_pixels(full)
    inside = np.all((c >= 0) & (c < crop.size), axis=1)
    modes = ["nearest"] + (["linear"] if k % 2 == 1 else [])  # odd k: the chosen crop pixel samples the full centre
    for mode in modes:
        out = crop.apply(image, mode)
        assert out.shape == (crop.size, crop.size, 3)
        np.testing.assert_array_equal(out[c[inside, 1], c[inside, 0]], image[full[inside, 1], full[inside, 0]])
    # pixels of the crop outside the image are zero (padding)
    out = crop.apply(image, "nearest")
    cv, cu = np.mgrid[0 : crop.size, 0 : crop.size]
    f = crop.crop_pixels_to_full_pixels(np.stack([cu.ravel(), cv.ravel()], 1))
    outside = ~np.all((f >= 0) & (f < [50, 40]), axis=1)
    assert np.all(out.reshape(-1, 3)[outside] == 0)


@settings(max_examples=40, deadline=None)
@given(x0=st.integers(-10, 30), y0=st.integers(-10, 30), size=st.integers(2, 12), k=st.sampled_from([1, 3, 5]), seed=st.integers(0, 2**31 - 1))
def test_apply_downscale_samples_the_mapped_full_pixel(x0: int, y0: int, size: int, k: int, seed: int) -> None:
    """Odd integer down-scale: crop pixel c shows full pixel ``crop_pixels_to_full_pixels(c)``."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(40, 50), dtype=np.uint8)
    crop = SquareCrop(float(x0), float(y0), float(size * k), size)
    cv, cu = np.mgrid[0:size, 0:size]
    c = np.stack([cu.ravel(), cv.ravel()], 1)
    f = crop.crop_pixels_to_full_pixels(c)
    inside = np.all((f >= 0) & (f < [50, 40]), axis=1)
    for mode in ("nearest", "linear"):
        out = crop.apply(image, mode)
        np.testing.assert_array_equal(out[c[inside, 1], c[inside, 0]], image[f[inside, 1], f[inside, 0]])


def test_apply_keeps_bool_masks_and_rejects_unknown_interpolation() -> None:
    mask = np.zeros((20, 20), dtype=bool)
    mask[5:10, 5:10] = True
    crop = SquareCrop(0.0, 0.0, 20.0, 40)
    out = crop.apply(mask, "nearest")
    assert out.dtype == bool and out.sum() == 4 * mask.sum()
    with pytest.raises(HoryonInputError, match="interpolation"):
        crop.apply(mask, "cubic")


@settings(deadline=None)  # timings vary on a shared CPU
@given(crop=crop_st, K=intrinsics_st, pts=arrays(np.float64, (10, 3), elements=st.floats(-1, 1, **finite)))
def test_crop_intrinsics_project_like_the_crop_map(crop: SquareCrop, K: Intrinsics, pts: np.ndarray) -> None:
    pts = pts + [0, 0, 2.0]
    via_crop_k = project_points(pts, crop.intrinsics(K).K)
    via_map = crop.full_to_crop(project_points(pts, K.K))
    np.testing.assert_allclose(via_crop_k, via_map, rtol=1e-9, atol=1e-7)


# ---------------------------------------------------------------- square_crop_from_box


box_st = st.tuples(st.floats(-50, 600), st.floats(-50, 400), st.floats(1, 300), st.floats(1, 300))


@settings(deadline=None)  # timings vary on a shared CPU
@given(box=box_st, size=st.integers(1, 512), margin=st.floats(1.0, 2.0), border=st.sampled_from(["pad", "shift"]))
def test_square_crop_from_box_is_square_with_margin(box, size: int, margin: float, border: str) -> None:
    W, H = 640, 480
    x, y, w, h = box
    if x >= W or y >= H or x + w <= 0 or y + h <= 0:
        with pytest.raises(HoryonInputError):
            square_crop_from_box(box, size, (W, H), margin=margin, border=border)
        return
    crop = square_crop_from_box(box, size, (W, H), margin=margin, border=border)
    assert crop.size == size
    assert crop.side == pytest.approx(max(max(w, h) * margin, 16.0))
    if border == "pad":
        assert crop.x0 + crop.side / 2 == pytest.approx(x + w / 2)
        assert crop.y0 + crop.side / 2 == pytest.approx(y + h / 2)
    else:
        if crop.side <= W:
            assert -1e-9 <= crop.x0 and crop.x0 + crop.side <= W + 1e-9
        if crop.side <= H:
            assert -1e-9 <= crop.y0 and crop.y0 + crop.side <= H + 1e-9
    inside_image = x >= 0 and y >= 0 and x + w <= W and y + h <= H
    if border == "pad" or inside_image:  # the whole box is in the window
        assert crop.x0 <= x + 1e-9 and x + w <= crop.x0 + crop.side + 1e-9
        assert crop.y0 <= y + 1e-9 and y + h <= crop.y0 + crop.side + 1e-9


@pytest.mark.parametrize(
    "box, size, border",
    [((0, 0, 0, 10), 64, "pad"), ((0, 0, 10, -1), 64, "pad"), ((np.nan, 0, 10, 10), 64, "pad"),
     ((700, 0, 10, 10), 64, "pad"), ((0, 0, 10, 10), 0, "pad"), ((0, 0, 10, 10), 64, "wrap")],
)
def test_square_crop_from_box_rejects_bad_input(box, size: int, border: str) -> None:
    with pytest.raises(HoryonInputError):
        square_crop_from_box(box, size, (640, 480), border=border)


def test_min_side_full_crop_and_box_from_mask() -> None:
    assert square_crop_from_box((10, 10, 2, 3), 32, (640, 480)).side == 16.0
    fc = full_crop((640, 480), 192)
    assert fc.side == 640 and fc.x0 == 0 and fc.y0 == -80
    mask = np.zeros((30, 40), dtype=bool)
    assert box_from_mask(mask) is None
    mask[4:9, 10:13] = True
    assert box_from_mask(mask) == (10, 4, 3, 5)


# ---------------------------------------------------------------- projection / back-projection


@settings(deadline=None)  # timings vary on a shared CPU
@given(K=intrinsics_st, seed=st.integers(0, 2**31 - 1))
def test_backprojection_then_projection_returns_pixel_centres(K: Intrinsics, seed: int) -> None:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.2, 3.0, size=(K.height, K.width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    depth[0, 0] = np.nan
    uv = np.stack([rng.integers(-5, K.width + 5, 50), rng.integers(-5, K.height + 5, 50)], 1)
    pts, kept = backproject_pixels(uv, depth, K.K)
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    z = np.where(inside, depth[np.clip(v, 0, K.height - 1), np.clip(u, 0, K.width - 1)], 0)
    np.testing.assert_array_equal(kept, inside & np.isfinite(z) & (z > 0))
    assert pts.shape == (kept.sum(), 3)
    np.testing.assert_allclose(pts[:, 2], z[kept].astype(np.float64))
    proj = project_points(pts, K.K)
    np.testing.assert_allclose(proj, uv[kept] + 0.5, atol=1e-9)
    np.testing.assert_array_equal(np.floor(proj).astype(np.int64), uv[kept])


@settings(deadline=None)  # timings vary on a shared CPU
@given(K=intrinsics_st, pts=arrays(np.float64, (20, 3), elements=st.floats(-1, 1, **finite)))
def test_projection_then_backprojection_recovers_points_at_pixel_centres(K: Intrinsics, pts: np.ndarray) -> None:
    pts = pts + [0, 0, 2.0]
    uv = project_points(pts, K.K)
    # a point at the continuous coordinate of a pixel centre comes back exactly
    centres = np.floor(uv) + 0.5
    on_centre = np.stack([(centres[:, 0] - K.cx) * pts[:, 2] / K.fx, (centres[:, 1] - K.cy) * pts[:, 2] / K.fy, pts[:, 2]], 1)
    idx = np.floor(uv).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < [K.width, K.height]), axis=1)
    depth = np.zeros((K.height, K.width))
    depth[idx[ok, 1], idx[ok, 0]] = pts[ok, 2]
    sel = np.flatnonzero(ok)
    # keep one point per pixel (the last written depth wins)
    sel = sel[depth[idx[sel, 1], idx[sel, 0]] == pts[sel, 2]]
    back, kept = backproject_pixels(idx[sel], depth, K.K)
    assert kept.all()
    np.testing.assert_allclose(back, on_centre[sel], atol=1e-9)


def test_backproject_torch_matches_numpy_and_depth_map() -> None:
    rng = np.random.default_rng(0)
    K = Intrinsics(500.0, 510.0, 31.5, 23.0, 64, 48)
    depth = rng.uniform(0.3, 2.0, size=(48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0
    mask = rng.random(depth.shape) < 0.5
    pts, uv = backproject_depth_map(depth, K.K, mask)
    assert len(pts) == np.count_nonzero((depth > 0) & mask)
    ref, _ = backproject_pixels(uv, depth, K.K)
    np.testing.assert_array_equal(pts, ref)
    pt = backproject_pixels_torch(torch.as_tensor(uv), torch.as_tensor(depth, dtype=torch.float64), torch.as_tensor(K.K))
    np.testing.assert_allclose(pt.numpy(), pts, atol=1e-9)
    with pytest.raises(HoryonInputError, match="pixels_uv"):
        backproject_pixels(np.zeros((4, 3)), depth, K.K)


@settings(deadline=None)  # timings vary on a shared CPU
@given(rotvec=arrays(np.float64, 3, elements=st.floats(-3, 3, **finite)), t=arrays(np.float64, 3, elements=st.floats(-2, 2, **finite)),
       pts=arrays(np.float64, (15, 3), elements=st.floats(-1, 1, **finite)))
def test_transform_and_inverse_round_trip(rotvec: np.ndarray, t: np.ndarray, pts: np.ndarray) -> None:
    T = make_pose(_rotation(rotvec), t)
    moved = transform_points(T, pts)
    np.testing.assert_allclose(transform_points(invert_pose(T), moved), pts, atol=1e-9)
    moved_t = transform_points(T, torch.as_tensor(pts))
    np.testing.assert_allclose(moved_t.numpy(), moved, atol=1e-12)


@settings(deadline=None, max_examples=30)
@given(bx=st.integers(0, 10), by=st.integers(0, 8), size=st.integers(2, 10), k=st.sampled_from([2, 3, 4]))
def test_apply_area_averages_the_full_pixels_of_each_crop_pixel(bx: int, by: int, size: int, k: int) -> None:
    """Integer down-scale k on a k-aligned window: "area" gives the mean of each k×k block."""
    rng = np.random.default_rng(bx * 100 + by)
    H, W = 24 * k, 30 * k
    image = rng.random((H, W)).astype(np.float32)
    crop = SquareCrop(float(bx * k), float(by * k), float(size * k), size)
    out = crop.apply(image, "area")
    blocks = image.reshape(H // k, k, W // k, k).mean(axis=(1, 3))
    expected = blocks[by : by + size, bx : bx + size]
    np.testing.assert_allclose(out, expected, atol=1e-5)
    # a constant image stays constant wherever the window is (inside the image)
    flat = crop.apply(np.full((H, W, 3), 77, np.uint8), "area")
    assert np.all(flat == 77)
