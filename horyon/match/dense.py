"""Dense matching with the Horyon model's features: a ``Correspondences`` stage of the pipeline.

Each crop goes through the model; pixels inside the object masks (predicted, or the oracle
hint masks when the pipeline gives them) are matched by nearest neighbour in feature space,
pairs with d = ½(1 − cos) > μT are rejected and at most C are kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from horyon.errors import HoryonInputError
from horyon.pipeline.stages import CropMatches, CropView


@dataclass
class DenseMatches:
    """Matches between two feature grids: flat row-major indices and distances d ∈ [0, 1]."""

    idx_a: torch.Tensor  # (N,) long
    idx_q: torch.Tensor  # (N,) long
    distance: torch.Tensor  # (N,) float
    mutual: torch.Tensor  # (N,) bool, q's nearest anchor feature is a as well


def match_dense_features(
    features_a: torch.Tensor,
    features_q: torch.Tensor,
    mask_a: torch.Tensor,
    mask_q: torch.Tensor,
    mu_t: float = 0.25,
    max_matches: int | None = 2000,
    chunk: int = 4096,
    both_directions: bool = False,
) -> DenseMatches:
    """Nearest-neighbour matches between A's and Q's masked features.

    features_* (D, h, w) unit-norm; mask_* (h, w) bool. Every masked anchor pixel takes its
    nearest masked query pixel (cosine, matrix products in chunks of ``chunk`` rows); with
    ``both_directions`` every masked query pixel also takes its nearest masked anchor pixel (the
    same products give it; a mutual pair is listed once). Pairs with d = ½(1 − cos) > ``mu_t``
    are rejected. When more than ``max_matches`` remain (None: no cap), mutual nearest neighbours
    go first and each group is ordered by distance: a mutual pair is far less often an outlier, and
    the registration (spectral consistency) needs a clean inlier core more than it needs many
    one-sided pairs; the lowest distance breaks ties because it ranks the reliability of the rest.
    """
    fa = features_a.flatten(1).T  # (h·w, D)
    fq = features_q.flatten(1).T
    ia = torch.nonzero(mask_a.flatten()).squeeze(1)
    iq = torch.nonzero(mask_q.flatten()).squeeze(1)
    empty = torch.zeros(0, dtype=torch.long, device=fa.device)
    if len(ia) == 0 or len(iq) == 0:
        return DenseMatches(empty, empty.clone(), torch.zeros(0, device=fa.device), torch.zeros(0, dtype=torch.bool, device=fa.device))
    a, q = fa[ia], fq[iq]
    best_sim = torch.empty(len(a), device=a.device)
    best_q = torch.empty(len(a), dtype=torch.long, device=a.device)
    col_sim = torch.full((len(q),), -2.0, device=a.device)
    col_a = torch.zeros(len(q), dtype=torch.long, device=a.device)
    for start in range(0, len(a), chunk):
        sim = a[start : start + chunk] @ q.T  # (c, Nq)
        best_sim[start : start + chunk], best_q[start : start + chunk] = sim.max(dim=1)
        s, i = sim.max(dim=0)
        better = s > col_sim
        col_sim = torch.where(better, s, col_sim)
        col_a = torch.where(better, i + start, col_a)
    mutual = col_a[best_q] == torch.arange(len(a), device=a.device)
    src_a, src_q, sim = torch.arange(len(a), device=a.device), best_q, best_sim
    if both_directions:
        one_sided_q = best_q[col_a] != torch.arange(len(q), device=a.device)  # Q → A pairs not already listed
        src_a = torch.cat([src_a, col_a[one_sided_q]])
        src_q = torch.cat([src_q, torch.nonzero(one_sided_q).squeeze(1)])
        sim = torch.cat([sim, col_sim[one_sided_q]])
        mutual = torch.cat([mutual, torch.zeros(int(one_sided_q.sum()), dtype=torch.bool, device=a.device)])
    distance = 0.5 * (1.0 - sim)
    keep = torch.nonzero(distance <= mu_t).squeeze(1)
    # rank: mutual first, then by distance (distance ∈ [0, 1], so +1 moves one-sided pairs behind)
    order = torch.argsort(distance[keep] + (~mutual[keep]).float(), stable=True)[:max_matches]
    keep = keep[order]
    return DenseMatches(ia[src_a[keep]], iq[src_q[keep]], distance[keep], mutual[keep])


def grid_to_crop_uv(idx: torch.Tensor, h: int, w: int, size: int) -> np.ndarray:
    """Flat indices of an h×w grid covering an S×S crop → (N, 2) continuous crop coords of the cell centres."""
    idx = idx.cpu().numpy()
    row, col = idx // w, idx % w
    return np.stack([(col + 0.5) * size / w, (row + 0.5) * size / h], axis=1).astype(np.float64)


def resample_mask_nearest(mask: np.ndarray, h: int, w: int) -> np.ndarray:
    """(H, W) bool → (h, w) bool sampling the source pixel under each target cell's centre."""
    H, W = mask.shape
    rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
    cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
    return mask[rows[:, None], cols[None, :]].astype(bool)


class HoryonCorrespondences:
    """The Horyon model as describe + match stage (predicts masks).

    Args:
        checkpoint: a :meth:`HoryonModel.save` file; None = the packaged checkpoint.
        device: torch device for the model.
        mu_t: reject pairs with feature distance above this (paper: 0.25).
        max_matches: C, the most matches returned; None = every pair within ``mu_t``.
        mask_threshold: predicted mask = sigmoid(logits) > this.
        both_directions: also match each query pixel to its nearest anchor pixel.
    The paper matches anchor → query only and keeps C = 2000 of a 192×192 map; ``max_matches=2000,
    both_directions=False`` is that rule. Horyon-lite's 96×96 map holds about 4,000 masked pixels
    per view at ~5–10 % inliers, and every cap lost pose accuracy on lmo-s2 while the union of both
    directions gained (docs/MODEL_CARD.md, "Inference settings"), hence these defaults.
    Crops of any size are resized to the model's ``crop_size`` (expose it as the pipeline's
    crop size to avoid the resize). With a hint mask in the CropView (oracle masks) the features
    are filtered by it; the returned masks are always the model's predictions.
    """

    name = "horyon"
    predicts_masks = True
    uses_prompt = True  # whether the text changes the matches

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        device: str = "cpu",
        mu_t: float = 0.25,
        max_matches: int | None = None,
        mask_threshold: float = 0.5,
        both_directions: bool = True,
        model=None,
    ) -> None:
        from horyon.model import default_checkpoint_path, load_model

        if model is None:
            if checkpoint is None:
                checkpoint = default_checkpoint_path()
                if checkpoint is None:
                    raise HoryonInputError(
                        "method 'horyon' needs --checkpoint PATH: no trained checkpoint ships with this install yet "
                        "(train one with `horyon train`)"
                    )
            model = load_model(checkpoint, device=device)
        self.model = model.eval()
        self.device = torch.device(device)
        self.mu_t, self.mask_threshold = float(mu_t), float(mask_threshold)
        self.max_matches = None if max_matches is None else int(max_matches)
        self.both_directions = bool(both_directions)
        self.crop_size = int(model.config.crop_size)

    def _image_tensor(self, view: CropView) -> torch.Tensor:
        rgb = np.asarray(view.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
            raise HoryonInputError(f"{view.frame.name}: crop must be (S, S, 3) RGB, got {rgb.shape}")
        if rgb.shape[0] != self.crop_size:
            interp = cv2.INTER_AREA if rgb.shape[0] > self.crop_size else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (self.crop_size, self.crop_size), interpolation=interp)
        return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0

    @torch.no_grad()
    def __call__(self, anchor: CropView, query: CropView, prompt: str) -> CropMatches:
        images = torch.stack([self._image_tensor(anchor), self._image_tensor(query)]).to(self.device)
        out = self.model(images, [prompt, prompt])
        h, w = out.features.shape[-2:]
        predicted = (torch.sigmoid(out.mask_logits[:, 0]) > self.mask_threshold).cpu().numpy()
        filters = [
            torch.from_numpy(resample_mask_nearest(v.mask, h, w) if v.mask is not None else predicted[i]).to(self.device)
            for i, v in enumerate((anchor, query))
        ]
        m = match_dense_features(
            out.features[0], out.features[1], filters[0], filters[1], self.mu_t, self.max_matches,
            both_directions=self.both_directions,
        )
        size_a, size_q = anchor.rgb.shape[0], query.rgb.shape[0]
        return CropMatches(
            uv_anchor=grid_to_crop_uv(m.idx_a, h, w, size_a),
            uv_query=grid_to_crop_uv(m.idx_q, h, w, size_q),
            scores=(1.0 - m.distance).cpu().numpy().astype(np.float64),
            mask_anchor=resample_mask_nearest(predicted[0], size_a, size_a),
            mask_query=resample_mask_nearest(predicted[1], size_q, size_q),
        )
