"""Training losses: hardest-contrastive ℓP, ℓN on the features and Dice ℓM on the mask.

ℓ = ℓM + λP ℓP + λN ℓN (the paper, Sec. 3 "Optimisation"). Matches enter as padded (B, M) index tensors
with a validity mask; every per-pair mean is over that pair's valid matches, and the batch
value is the mean over pairs that have matches (each pair weighs the same, as in ℓM).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from horyon.errors import HoryonInputError
from horyon.model.config import LossConfig
from horyon.model.horyon import HoryonOutput


def feature_distance(f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """d(f, g) = ½(1 − cos(f, g)) ∈ [0, 1] along the last dim: (..., D), (..., D) → (...)."""
    return 0.5 * (1.0 - F.cosine_similarity(f, g, dim=-1))


def pairwise_feature_distance(f: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """All-pairs d: (B, M, D), (B, P, D) → (B, M, P)."""
    return 0.5 * (1.0 - F.normalize(f, dim=-1) @ F.normalize(g, dim=-1).transpose(1, 2))


def _pair_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, M) values, (B, M) bool → mean over valid entries per pair, then over pairs with any."""
    count = valid.sum(1)
    has = count > 0
    if not has.any():
        return values.sum() * 0.0  # keeps the graph
    per_pair = (values * valid).sum(1) / count.clamp(min=1)
    return per_pair[has].mean()


def positive_loss(f_a: torch.Tensor, f_q: torch.Tensor, valid: torch.Tensor, mu_pos: float) -> torch.Tensor:
    """ℓP = mean over matches of [d(f_a, f_q) − μP]+; f_a, f_q (B, M, D) matched features, valid (B, M)."""
    return _pair_mean(F.relu(feature_distance(f_a, f_q) - mu_pos), valid)


def hardest_negative_distance(
    f: torch.Tensor, xy: torch.Tensor, pool_f: torch.Tensor, pool_xy: torch.Tensor, tau_px: float
) -> torch.Tensor:
    """Distance to the nearest pool feature lying at least τ away in the image.

    f (B, M, D) features at pixel coords xy (B, M, 2); pool_f (B, P, D) at pool_xy (B, P, 2);
    τ in the same pixels → (B, M); +inf where no candidate is far enough.

    The search over the (B, M, P) distances runs without autograd and only the chosen negative's
    distance is recomputed with it: the gradient of a min flows to its argmin alone, so this is the
    same gradient without keeping (and back-propagating through) the whole matrix.
    """
    with torch.no_grad():
        d = pairwise_feature_distance(f, pool_f)
        near = torch.cdist(xy.to(d.dtype), pool_xy.to(d.dtype)) < tau_px
        best, idx = d.masked_fill(near, float("inf")).min(dim=2)
    return torch.where(torch.isinf(best), best, feature_distance(f, _gather(pool_f, idx)))


def negative_loss(
    f: torch.Tensor, xy: torch.Tensor, pool_f: torch.Tensor, pool_xy: torch.Tensor, valid: torch.Tensor, mu_neg: float, tau_px: float
) -> torch.Tensor:
    """One view's ℓN term: mean over matches of [μN − d(f_i, hardest negative)]+ (shapes as above)."""
    return _pair_mean(F.relu(mu_neg - hardest_negative_distance(f, xy, pool_f, pool_xy, tau_px)), valid)


def dice_loss(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """1 − (2 Σ p t + s) / (Σ p + Σ t + s) per image with p = sigmoid(logits), averaged over the batch.

    logits (B, 1, h, w) or (B, h, w); target (B, h, w) bool.
    """
    p = torch.sigmoid(logits.reshape(logits.shape[0], -1))
    t = target.reshape(target.shape[0], -1).to(p.dtype)
    if p.shape != t.shape:
        raise HoryonInputError(f"dice_loss: logits {tuple(logits.shape)} and target {tuple(target.shape)} differ")
    dice = (2 * (p * t).sum(1) + smooth) / (p.sum(1) + t.sum(1) + smooth)
    return (1 - dice).mean()


def pad_matches(
    matches: list[tuple[torch.Tensor, torch.Tensor]], max_matches: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pair (idx_a (M_b,), idx_q (M_b,)) → padded (B, M) idx_a, idx_q and valid mask.

    Pairs with more than ``max_matches`` keep a random subset (``generator``, CPU).
    """
    kept = []
    for idx_a, idx_q in matches:
        if idx_a.shape != idx_q.shape or idx_a.ndim != 1:
            raise HoryonInputError(f"matches: idx_a {tuple(idx_a.shape)} and idx_q {tuple(idx_q.shape)} must be equal 1-D")
        if len(idx_a) > max_matches:
            pick = torch.randperm(len(idx_a), generator=generator)[:max_matches].to(idx_a.device)
            idx_a, idx_q = idx_a[pick], idx_q[pick]
        kept.append((idx_a.long(), idx_q.long()))
    m = max([len(a) for a, _ in kept] + [1])
    b = len(kept)
    device = kept[0][0].device if kept else torch.device("cpu")
    pa = torch.zeros(b, m, dtype=torch.long, device=device)
    pq = torch.zeros_like(pa)
    valid = torch.zeros(b, m, dtype=torch.bool, device=device)
    for i, (a, q) in enumerate(kept):  # one copy per pair, not per match
        pa[i, : len(a)], pq[i, : len(q)], valid[i, : len(a)] = a, q, True
    return pa, pq, valid


def flat_to_xy(idx: torch.Tensor, width: int) -> torch.Tensor:
    """Flat row-major pixel indices (...) → (..., 2) float (column, row)."""
    return torch.stack([idx % width, torch.div(idx, width, rounding_mode="floor")], dim=-1).float()


def _gather(flat: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """flat (B, N, D), idx (B, M) → (B, M, D)."""
    return torch.gather(flat, 1, idx[..., None].expand(-1, -1, flat.shape[2]))


def _negative_pool(b: int, n_pixels: int, pool: int, generator: torch.Generator | None) -> torch.Tensor:
    """(B, P) candidate pixels: every pixel when the pool covers the image, else random ones (with replacement)."""
    if pool >= n_pixels:
        return torch.arange(n_pixels).expand(b, -1)
    return torch.randint(0, n_pixels, (b, pool), generator=generator)


def horyon_loss(
    out_a: HoryonOutput,
    out_q: HoryonOutput,
    gt_mask_a: torch.Tensor,
    gt_mask_q: torch.Tensor,
    matches: list[tuple[torch.Tensor, torch.Tensor]],
    cfg: LossConfig,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """ℓ = ℓM + λP ℓP + λN ℓN for a batch of B pairs.

    out_a, out_q: features (B, D, h, w) and mask logits (B, 1, h, w); gt masks (B, h, w) bool;
    matches: B pairs of flat indices into h·w (idx_a, idx_q). ℓM averages the Dice of both views;
    ℓN = ½(ℓN^A + ℓN^Q), each over ``cfg.neg_pool`` random pixels (with replacement; all pixels when the pool
    covers the map) of its own image,
    excluding those closer than ``cfg.tau_at(w)`` feature pixels to the matched point.
    Returns {"loss", "loss_mask", "loss_pos", "loss_neg"} (scalars; only "loss" needs backward).
    """
    b, _, h, w = out_a.features.shape
    if out_q.features.shape != out_a.features.shape or len(matches) != b:
        raise HoryonInputError(f"horyon_loss: {b} anchors, {out_q.features.shape[0]} queries, {len(matches)} match sets")
    for name, m in (("gt_mask_a", gt_mask_a), ("gt_mask_q", gt_mask_q)):
        if tuple(m.shape) != (b, h, w):
            raise HoryonInputError(f"horyon_loss: {name} must be (B, h, w) = {(b, h, w)}, got {tuple(m.shape)}")
    device = out_a.features.device
    loss_mask = 0.5 * (
        dice_loss(out_a.mask_logits, gt_mask_a, cfg.dice_smooth) + dice_loss(out_q.mask_logits, gt_mask_q, cfg.dice_smooth)
    )
    idx_a, idx_q, valid = pad_matches([(a.to(device), q.to(device)) for a, q in matches], cfg.max_matches, generator)
    fa = out_a.features.flatten(2).transpose(1, 2)  # (B, h·w, D)
    fq = out_q.features.flatten(2).transpose(1, 2)
    ma, mq = _gather(fa, idx_a), _gather(fq, idx_q)
    loss_pos = positive_loss(ma, mq, valid, cfg.mu_pos)

    tau = cfg.tau_at(w)
    loss_neg = 0.0
    for flat, matched, idx in ((fa, ma, idx_a), (fq, mq, idx_q)):
        pool = _negative_pool(b, h * w, cfg.neg_pool, generator).to(device)
        loss_neg = loss_neg + 0.5 * negative_loss(
            matched, flat_to_xy(idx, w), _gather(flat, pool), flat_to_xy(pool, w), valid, cfg.mu_neg, tau
        )
    loss = loss_mask + cfg.lambda_pos * loss_pos + cfg.lambda_neg * loss_neg
    return {"loss": loss, "loss_mask": loss_mask, "loss_pos": loss_pos, "loss_neg": loss_neg}
