"""Colour jitter ranges, the camera look, camera degradation and flip geometry (plain torch)."""

from __future__ import annotations

import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.train.augment import (
    DegradeParams,
    JitterParams,
    colour_jitter,
    degrade,
    gaussian_blur,
    photometric,
    sample_degrade,
)
from horyon.train.augment import flip_intrinsics, flip_maps, grayscale, rotate_hue, sample_jitter
from horyon.train.config import AugmentConfig, TrainConfig


def _img(seed=0):
    return torch.rand(3, 16, 20, generator=torch.Generator().manual_seed(seed))


def test_identity_params_change_nothing():
    x = _img()
    assert torch.allclose(colour_jitter(x, JitterParams()), x, atol=1e-6)


def test_sampled_factors_stay_in_range():
    g = torch.Generator().manual_seed(1)
    draws = [sample_jitter(0.3, 0.2, 0.1, 0.05, g) for _ in range(500)]
    for name, r in (("brightness", 0.3), ("contrast", 0.2), ("saturation", 0.1)):
        v = torch.tensor([getattr(d, name) for d in draws])
        assert v.min() >= 1 - r and v.max() <= 1 + r and v.max() - v.min() > r  # spans the range
    h = torch.tensor([d.hue for d in draws])
    assert h.abs().max() <= 0.05 and h.min() < 0 < h.max()


def test_output_in_unit_range_for_extreme_factors():
    x = _img()
    for p in (JitterParams(1.9, 1.9, 1.9, 0.5), JitterParams(0.1, 0.1, 0.1, -0.5)):
        y = colour_jitter(x, p)
        assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1


def test_brightness_scales_and_saturation_zero_is_gray():
    x = _img() * 0.5
    assert torch.allclose(colour_jitter(x, JitterParams(brightness=1.5)), x * 1.5, atol=1e-6)
    y = colour_jitter(x, JitterParams(saturation=0.0))
    assert torch.allclose(y[0], y[1], atol=1e-6) and torch.allclose(y[1], y[2], atol=1e-6)


def test_hue_rotation_keeps_luma_and_gray_pixels():
    x = _img()
    y = rotate_hue(x, 0.25)
    assert torch.allclose(grayscale(y), grayscale(x), atol=1e-5)
    g = torch.full((3, 4, 4), 0.4)
    assert torch.allclose(rotate_hue(g, 0.3), g, atol=1e-6)
    assert torch.allclose(rotate_hue(rotate_hue(x, 0.1), -0.1), x, atol=1e-5)


def test_blur_keeps_mass_and_matches_the_gaussian_profile():
    x = torch.zeros(3, 41, 41)
    x[:, 20, 20] = 1.0
    sigma = 2.0
    y = gaussian_blur(x, sigma)
    assert torch.allclose(y.sum(dim=(-2, -1)), torch.ones(3), atol=1e-5)  # an interior impulse keeps its mass
    r = torch.arange(-6, 7, dtype=torch.float32)
    g1 = torch.exp(-0.5 * (r / sigma) ** 2)
    expected = torch.outer(g1, g1) / torch.outer(g1, g1).sum()
    assert torch.allclose(y[0, 14:27, 14:27], expected, atol=1e-4)  # separable 2D Gaussian, kernel radius 3σ
    assert torch.equal(gaussian_blur(x, 0.0), x)  # σ below 0.3 px: unchanged
    const = torch.full((3, 8, 9), 0.4)
    assert torch.allclose(gaussian_blur(const, 3.0), const, atol=1e-6)  # reflect padding: no dark border


def test_degrade_draws_blur_in_source_pixels_and_keeps_the_unit_range():
    g = torch.Generator().manual_seed(0)
    draws = [sample_degrade(1.5, 0.03, 4.0, g) for _ in range(300)]
    s = torch.tensor([d.blur_sigma_px for d in draws])
    n = torch.tensor([d.noise_std for d in draws])
    assert s.min() >= 0 and s.max() <= 1.5 * 4.0 and s.max() > 5.0  # σ_src × crop scale, spans the range
    assert n.min() >= 0 and n.max() <= 0.03 and n.max() > 0.025
    x = _img()
    y = degrade(x, DegradeParams(1.0, 0.05), torch.Generator().manual_seed(1))
    assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1
    assert torch.equal(degrade(x, DegradeParams()), x)
    noisy = degrade(torch.full((3, 64, 64), 0.5), DegradeParams(0.0, 0.05), torch.Generator().manual_seed(2))
    assert abs(float(noisy.std()) - 0.05) < 0.005


def _chroma(rgb: torch.Tensor) -> float:
    """Mean max − min over the channels: 0 for grey pixels."""
    return float((rgb.max(0).values - rgb.min(0).values).mean())


def test_camera_look_darkens_and_dulls_a_share_of_views_reproducibly():
    x = torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(3)) * 0.5 + 0.5  # a bright render
    x[0] = 1.0  # and a saturated one
    still = AugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    looked = AugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, camera_look=1.0)

    assert torch.equal(photometric(x, still, 1.0, torch.Generator().manual_seed(0)), x)
    outs = [photometric(x, looked, 1.0, torch.Generator().manual_seed(s)) for s in range(20)]
    assert torch.equal(outs[0], photometric(x, looked, 1.0, torch.Generator().manual_seed(0)))  # seeded
    assert all(o.shape == x.shape and o.min() >= 0 and o.max() <= 1 for o in outs)
    assert float(torch.stack(outs).mean()) < float(x.mean()) - 0.05  # exposure 0.45–1.05: darker on average
    assert sum(_chroma(o) for o in outs) / len(outs) < _chroma(x)  # saturation 0.35–1: duller
    half = AugmentConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0, camera_look=0.5)
    changed = sum(not torch.equal(photometric(x, half, 1.0, torch.Generator().manual_seed(s)), x) for s in range(200))
    assert 70 < changed < 130  # about half of the views


def test_camera_look_share_is_validated():
    with pytest.raises(HoryonInputError, match="camera_look"):
        TrainConfig(augment=AugmentConfig(camera_look=1.5)).validate()


def test_flipped_intrinsics_back_project_to_the_same_point():
    h, w = 30, 40
    K = torch.tensor([[50.0, 0, 17.3], [0, 52.0, 11.1], [0, 0, 1]], dtype=torch.float64)
    depth = torch.rand(h, w, dtype=torch.float64) + 0.5
    v, u = 7, 29
    def lift(K, d, u, v):
        z = d[v, u]
        return torch.stack([(u + 0.5 - K[0, 2]) * z / K[0, 0], (v + 0.5 - K[1, 2]) * z / K[1, 1], z])
    p = lift(K, depth, u, v)
    ph = lift(flip_intrinsics(K, h, w, True), flip_maps(depth, True), w - 1 - u, v)
    pv = lift(flip_intrinsics(K, h, w, False), flip_maps(depth, False), u, h - 1 - v)
    assert torch.allclose(p, ph) and torch.allclose(p, pv)


def test_match_precision_and_iou_on_hand_made_grids():
    from horyon.train.metrics import mask_iou, score_pair

    h = w = 8
    K = torch.tensor([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]], dtype=torch.float64)
    depth = torch.full((h, w), 1.0)
    mask = torch.zeros(h, w, dtype=torch.bool)
    mask[2:6, 2:6] = True
    logits = torch.where(mask, 5.0, -5.0)
    # unique one-hot features per pixel: identical grids → every match is the same pixel
    feat = torch.nn.functional.normalize(torch.eye(h * w)[: h * w].T.reshape(h * w, h, w) + 1e-3, dim=0)
    s = score_pair(feat, feat, logits, logits, mask, mask, depth, depth, K, K, torch.eye(4, dtype=torch.float64))
    assert s.num_matches == 16 and s.precision == 1.0 and s.iou_a == 1.0
    # a 5 cm shift of the GT pose makes every match wrong (1 cm threshold)
    T = torch.eye(4, dtype=torch.float64)
    T[0, 3] = 0.05
    assert score_pair(feat, feat, logits, logits, mask, mask, depth, depth, K, K, T).precision == 0.0
    # no predicted mask: no match, precision 0 (counted, not dropped)
    assert score_pair(feat, feat, -logits.abs(), logits, mask, mask, depth, depth, K, K, T).num_matches == 0
    half = mask.clone()
    half[2:4] = False
    assert mask_iou(half, mask) == 0.5
