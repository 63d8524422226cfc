"""Loss values on hand-made tensors against hand-computed ℓP, ℓN and Dice."""

from __future__ import annotations

import math

import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.model.config import LossConfig
from horyon.model.horyon import HoryonOutput
from horyon.model.losses import dice_loss, feature_distance, horyon_loss


def unit(deg: list[float]) -> torch.Tensor:
    """Angles (degrees) → a (1, 2, 1, W) map of unit 2-D features along one row."""
    r = torch.tensor(deg, dtype=torch.float64) * math.pi / 180
    return torch.stack([r.cos(), r.sin()])[None, :, None, :]


def d(delta_deg: float) -> float:
    return 0.5 * (1 - math.cos(math.radians(delta_deg)))


def test_feature_distance_range() -> None:
    f = torch.tensor([[1.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    g = torch.tensor([[1.0, 0.0], [0.0, 3.0], [-1.0, 0.0]])
    assert torch.allclose(feature_distance(f, g), torch.tensor([0.0, 0.5, 1.0]))


def test_dice_by_hand() -> None:
    logits = torch.tensor([[0.0, 0.0, 60.0, -60.0]])
    target = torch.tensor([[True, False, True, False]])
    # p = [.5, .5, 1, 0]: Σpt = 1.5, Σp = 2, Σt = 2 → 1 − (3 + 1) / (4 + 1)
    assert dice_loss(logits, target, smooth=1.0).item() == pytest.approx(0.2, abs=1e-6)


def test_horyon_loss_by_hand() -> None:
    # One 1×4 row per view; matches (a0, q0), (a1, q1); τ = 1.5 px; the pool is every pixel.
    fa, fq = unit([0, 90, 180, 270]), unit([60, 120, 200, 330])
    out_a = HoryonOutput(fa, torch.tensor([[[[0.0, 0.0, 60.0, -60.0]]]], dtype=torch.float64))
    out_q = HoryonOutput(fq, torch.tensor([[[[60.0, 60.0, -60.0, -60.0]]]], dtype=torch.float64))
    mask_a = torch.tensor([[[True, False, True, False]]])
    mask_q = torch.tensor([[[True, True, False, False]]])
    cfg = LossConfig(tau_px=1.5, tau_reference_size=4, neg_pool=10)
    matches = [(torch.tensor([0, 1]), torch.tensor([0, 1]))]
    out = horyon_loss(out_a, out_q, mask_a, mask_q, matches, cfg)

    l_pos = (max(d(60) - 0.2, 0) + max(d(30) - 0.2, 0)) / 2
    # A: a0 (col 0) may use cols 2, 3 → min(d(180), d(270)) = ½; a1 (col 1) only col 3 → d(180) = 1.
    l_neg_a = (max(0.9 - 0.5, 0) + max(0.9 - 1.0, 0)) / 2
    # Q: q0 → min(d(140), d(270)) = ½; q1 → d(210).
    l_neg_q = (max(0.9 - min(d(140), d(270)), 0) + max(0.9 - d(210), 0)) / 2
    l_neg = 0.5 * (l_neg_a + l_neg_q)
    dice_q = 1 - (2 * 2 + 1) / (2 + 2 + 1)  # prediction equals the target
    l_mask = 0.5 * (0.2 + dice_q)
    assert out["loss_pos"].item() == pytest.approx(l_pos, abs=1e-9)
    assert out["loss_neg"].item() == pytest.approx(l_neg, abs=1e-9)
    assert out["loss_mask"].item() == pytest.approx(l_mask, abs=1e-9)
    assert out["loss"].item() == pytest.approx(l_mask + 0.5 * l_pos + 0.5 * l_neg, abs=1e-9)


def test_loss_batch_means_pairs_and_backprops() -> None:
    g = torch.Generator().manual_seed(0)
    f = torch.randn(3, 8, 12, 12, generator=g, requires_grad=True)
    logits = torch.randn(3, 1, 12, 12, generator=g, requires_grad=True)
    out = HoryonOutput(torch.nn.functional.normalize(f, dim=1), logits)
    masks = torch.rand(3, 12, 12, generator=g) > 0.5
    idx = torch.randperm(144, generator=g)[:50]
    matches = [(idx, idx), (torch.zeros(0, dtype=torch.long),) * 2, (idx[:5], idx[5:10])]
    cfg = LossConfig(neg_pool=30)
    res = horyon_loss(out, out, masks, masks, matches, cfg, generator=torch.Generator().manual_seed(1))
    # pair 0 matches identical features: ℓP = 0 there; the batch ℓP is the mean of pairs 0 and 2 only
    solo = horyon_loss(
        HoryonOutput(out.features[2:], logits[2:]), HoryonOutput(out.features[2:], logits[2:]),
        masks[2:], masks[2:], matches[2:], cfg,
    )
    assert res["loss_pos"].item() == pytest.approx(solo["loss_pos"].item() / 2, rel=1e-6)
    res["loss"].backward()
    assert f.grad is not None and torch.isfinite(f.grad).all() and f.grad.abs().sum() > 0
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_loss_without_matches_is_mask_only() -> None:
    f = torch.nn.functional.normalize(torch.randn(1, 4, 6, 6), dim=1).requires_grad_()
    out = HoryonOutput(f, torch.zeros(1, 1, 6, 6))
    none = [(torch.zeros(0, dtype=torch.long),) * 2]
    res = horyon_loss(out, out, torch.ones(1, 6, 6, dtype=torch.bool), torch.ones(1, 6, 6, dtype=torch.bool), none, LossConfig())
    assert res["loss_pos"].item() == 0 and res["loss_neg"].item() == 0
    assert res["loss"].item() == pytest.approx(res["loss_mask"].item())
    res["loss"].backward()


def test_tau_scales_with_feature_size_and_shapes_checked() -> None:
    assert LossConfig().tau_at(192) == 20 and LossConfig().tau_at(96) == 10
    out = HoryonOutput(torch.zeros(1, 4, 6, 6), torch.zeros(1, 1, 6, 6))
    with pytest.raises(HoryonInputError):
        horyon_loss(out, out, torch.ones(1, 5, 6, dtype=torch.bool), torch.ones(1, 6, 6, dtype=torch.bool), [(torch.zeros(0, dtype=torch.long),) * 2], LossConfig())


def test_hardest_negative_matches_the_full_matrix_min_in_value_and_gradient() -> None:
    from horyon.model.losses import hardest_negative_distance, pairwise_feature_distance

    g = torch.Generator().manual_seed(0)
    f = torch.randn(2, 50, 8, generator=g, requires_grad=True)
    pool = torch.randn(2, 70, 8, generator=g, requires_grad=True)
    xy, pool_xy = torch.rand(2, 50, 2, generator=g) * 20, torch.rand(2, 70, 2, generator=g) * 20
    pool_xy[1] = xy[1, :1]  # batch 1: every candidate within τ of match 0 → +inf there
    tau = 6.0

    def reference(f, pool):
        d = pairwise_feature_distance(f, pool)
        return d.masked_fill(torch.cdist(xy, pool_xy) < tau, float("inf")).min(dim=2).values

    ours, ref = hardest_negative_distance(f, xy, pool, pool_xy, tau), reference(f, pool)
    assert torch.equal(torch.isinf(ours), torch.isinf(ref)) and torch.isinf(ours).any()
    finite = torch.isfinite(ref)
    assert torch.allclose(ours[finite], ref[finite], atol=1e-6)
    weights = torch.rand(ours.shape, generator=g)
    grads = [torch.autograd.grad((w * torch.where(finite, x, 0.0)).sum(), (f, pool)) for x, w in ((ours, weights), (ref, weights))]
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-5)
