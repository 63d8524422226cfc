"""Training-time quality measures on the feature grid: match precision and mask IoU.

Match precision: the fraction of *predicted* matches whose 3D points agree within ``threshold_m``
(1 cm) under the GT pose. Predicted matches follow the inference rule of
:class:`~horyon.correspond.config.HoryonMatchConfig` (by default its defaults: pixels with
sigmoid(mask logit) > ``mask_threshold`` in both views, nearest neighbours in feature space in
``both_directions``, d = ½(1 − cos) ≤ ``mu_t``, at most ``max_matches``), through the same
:func:`horyon.match.dense.match_dense_features`. A match whose pixel has no depth counts as wrong
(no 3D point to agree), and a pair with no match scores precision 0 (it is counted, never dropped).
Mask IoU is :func:`horyon.evaluate.metrics.mask_iou` (0 when both masks are empty).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from horyon.correspond.config import HoryonMatchConfig
from horyon.geometry.camera import backproject_pixels_torch


@dataclass
class PairScores:
    precision: float
    num_matches: int
    iou_a: float
    iou_q: float


def mask_iou(pred: torch.Tensor, gt: torch.Tensor) -> float:
    """IoU of two (h, w) bool masks, by the evaluation's definition."""
    from horyon.evaluate.metrics import mask_iou as evaluation_mask_iou

    return evaluation_mask_iou(pred.cpu().numpy(), gt.cpu().numpy())


def lift_flat(idx: torch.Tensor, depth_m: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat grid indices → ((N, 3) camera points in metres, (N,) bool valid depth)."""
    h, w = depth_m.shape
    uv = torch.stack([idx % w, idx // w], dim=1)
    pts = backproject_pixels_torch(uv, depth_m.double(), K.double())
    return pts, depth_m.flatten()[idx] > 0


@torch.no_grad()
def score_pair(
    feat_a: torch.Tensor,
    feat_q: torch.Tensor,
    logits_a: torch.Tensor,
    logits_q: torch.Tensor,
    gt_mask_a: torch.Tensor,
    gt_mask_q: torch.Tensor,
    depth_a_m: torch.Tensor,
    depth_q_m: torch.Tensor,
    K_a: torch.Tensor,
    K_q: torch.Tensor,
    T_a2q_m: torch.Tensor,
    threshold_m: float = 0.01,
    matching: HoryonMatchConfig | None = None,
) -> PairScores:
    """Precision of predicted matches and both masks' IoU for one pair: features (D, h, w) unit-norm,
    ``logits`` (h, w), GT masks (h, w) bool, depth (h, w) metres, K (3, 3) of the grid, ``T_a2q_m`` (4, 4) metres."""
    rule = matching or HoryonMatchConfig()
    pred_a, pred_q = logits_a.sigmoid() > rule.mask_threshold, logits_q.sigmoid() > rule.mask_threshold
    from horyon.match.dense import match_dense_features

    m = match_dense_features(feat_a, feat_q, pred_a, pred_q, mu_t=rule.mu_t, max_matches=rule.max_matches,
                             both_directions=rule.both_directions)
    ia, iq = m.idx_a, m.idx_q
    precision = 0.0
    if ia.numel():
        pa, va = lift_flat(ia, depth_a_m, K_a)
        pq, vq = lift_flat(iq, depth_q_m, K_q)
        T = T_a2q_m.double()
        err = torch.linalg.norm(pa @ T[:3, :3].T + T[:3, 3] - pq, dim=1)
        precision = ((err < threshold_m) & va & vq).double().mean().item()
    return PairScores(precision, int(ia.numel()), mask_iou(pred_a, gt_mask_a.bool()), mask_iou(pred_q, gt_mask_q.bool()))
