"""Horyon-lite as a correspond stage: each crop goes through the model, and the pixels inside the
object masks (predicted, or the oracle hint masks when the pipeline gives them) are matched densely
(:func:`~horyon.match.dense.match_dense_features`); with ``sparse="xfeat"`` XFeat† matches inside
the same masks are added (:mod:`horyon.correspond.hybrid`)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch

from horyon.core.config import with_overrides
from horyon.core.contracts import CropMatches, CropView
from horyon.correspond.config import HoryonMatchConfig, XFeatConfig
from horyon.correspond.hybrid import concatenate_matches, sparse_matches_in_masks
from horyon.errors import HoryonInputError
from horyon.match.dense import grid_to_crop_uv, match_dense_features, resample_mask_nearest
from horyon.model import load_model
from horyon.weights import default_checkpoint_path


SPARSE_METHODS = ("none", "xfeat")


class HoryonCorrespondences:
    """The Horyon model as describe + match stage (predicts masks); options in
    :class:`~horyon.correspond.config.HoryonMatchConfig` (``config`` and/or keyword overrides).

    ``model``: an already loaded model (else the config's checkpoint, loaded once per process).
    Crops of any size are resized to the model's ``crop_size`` (expose it as the pipeline's
    crop size to avoid the resize). With a hint mask in the CropView (oracle masks) the features
    are filtered by it; the returned masks are always the model's predictions.
    """

    name = "horyon"
    predicts_masks = True
    uses_prompt = True  # whether the text changes the matches

    def __init__(self, config: HoryonMatchConfig | None = None, device: str = "cpu", model: Any = None, **overrides: Any) -> None:
        self.config = cfg = with_overrides(config or HoryonMatchConfig(), overrides, "horyon")
        if model is None:
            checkpoint = cfg.checkpoint or default_checkpoint_path()
            if checkpoint is None:
                raise HoryonInputError(
                    "method 'horyon' needs --checkpoint PATH: this install has no packaged checkpoint "
                    "(train one with `horyon train`)"
                )
            model = load_model(checkpoint, device=device)
        self.model = model.eval()
        self.device = torch.device(device)
        self.mu_t, self.mask_threshold = float(cfg.mu_t), float(cfg.mask_threshold)
        self.max_matches = None if cfg.max_matches is None else int(cfg.max_matches)
        self.both_directions = bool(cfg.both_directions)
        self.crop_size = int(model.config.crop_size)
        if cfg.sparse not in SPARSE_METHODS:
            raise HoryonInputError(f"horyon sparse must be one of {list(SPARSE_METHODS)}, got {cfg.sparse!r}")
        if int(cfg.sparse_crop_px) < 32:
            raise HoryonInputError(f"horyon sparse_crop_px must be at least 32 pixels, got {cfg.sparse_crop_px}")
        self.sparse_crop_px = int(cfg.sparse_crop_px)
        if not (np.isfinite(cfg.sparse_weight) and cfg.sparse_weight > 0):
            raise HoryonInputError(f"horyon sparse_weight must be a positive number, got {cfg.sparse_weight}")
        self.sparse_weight = float(cfg.sparse_weight)
        self.sparse = None
        if cfg.sparse == "xfeat":
            from horyon.correspond.xfeat import XFeatCorrespondences

            self.sparse = XFeatCorrespondences(XFeatConfig(), device=device)  # its defaults keep keypoints inside the masks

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
        dense = CropMatches(
            uv_anchor=grid_to_crop_uv(m.idx_a, h, w, size_a),
            uv_query=grid_to_crop_uv(m.idx_q, h, w, size_q),
            scores=(1.0 - m.distance).cpu().numpy().astype(np.float64),
            mask_anchor=resample_mask_nearest(predicted[0], size_a, size_a),
            mask_query=resample_mask_nearest(predicted[1], size_q, size_q),
            mutual=m.mutual.cpu().numpy(),
        )
        if self.sparse is None:
            return dense
        mask_a = anchor.mask if anchor.mask is not None else dense.mask_anchor
        mask_q = query.mask if query.mask is not None else dense.mask_query
        return concatenate_matches(dense, sparse_matches_in_masks(self.sparse, anchor, query, mask_a, mask_q, self.sparse_crop_px), self.sparse_weight)
