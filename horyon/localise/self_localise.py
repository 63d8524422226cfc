"""``--crop self``: our own text-conditioned localiser finds the prompted object, no detector needed.

Steps, per view:

1. the whole image, longer side resized to the model's input size S and the rest zero-padded
   (:func:`~horyon.geometry.crop.full_crop`), goes through the localiser
   (:class:`~horyon.model.localiser.LocaliserModel`, shipped as ``horyon-localiser.safetensors``),
   which returns a heat map of the prompt at S/4 × S/4;
2. its peak probability is the confidence: below ``min_confidence`` the result is a failure,
   "not found", never a random box;
3. otherwise the 8-connected component around the peak of the cells above
   ``relative_threshold`` × peak gives the box, mapped back to full-image pixels; the pipeline
   then cuts the square crop there for its high-resolution pass.

Any module with ``config.image_size`` (or ``config.crop_size``) and ``forward(images, prompts)
-> .mask_logits (B, 1, M, M)`` can drive it, e.g. a Horyon head's own coarse mask.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from horyon.errors import HoryonInputError
from horyon.geometry.crop import SquareCrop, full_crop
from horyon.localise.gdino import Detection, DetectionCache, image_digest
from horyon.core.config import with_overrides
from horyon.core.contracts import Localisation, ViewHint
from horyon.localise.config import SelfLocaliserConfig
from horyon.weights import default_localiser_path
from horyon.core.frame import RGBDFrame

_LOADED: dict[tuple[str, float, str], Any] = {}


def load_localiser_model(checkpoint: str | Path, device: str | torch.device = "cpu") -> Any:
    """The model of a localiser checkpoint (or of a Horyon head checkpoint, whose coarse mask then
    localises), loaded once per process."""
    from horyon.model import load_model
    from horyon.model.localiser import CHECKPOINT_FORMAT, LocaliserModel, checkpoint_format

    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise HoryonInputError(f"--crop self needs a localiser checkpoint file; not found: {checkpoint}")
    if checkpoint_format(path) != CHECKPOINT_FORMAT:
        return load_model(path, device=str(torch.device(device)))
    key = (str(path.resolve()), path.stat().st_mtime, str(torch.device(device)))
    if key not in _LOADED:
        _LOADED[key] = LocaliserModel.load(path, device=device)
    return _LOADED[key]


def peak_component(prob: np.ndarray, relative_threshold: float = 0.5) -> tuple[tuple[int, int, int, int], np.ndarray, float]:
    """((x, y, w, h) in heat-map cells, component (M, M) bool, peak) of the 8-connected component
    around the peak of ``prob`` among the cells ≥ ``relative_threshold`` × peak.

    Several cells at the peak value: the component with the most cells wins.
    """
    peak = float(prob.max())
    _, labels, stats, _ = cv2.connectedComponentsWithStats((prob >= relative_threshold * peak).astype(np.uint8), connectivity=8)
    at_peak = np.unique(labels[prob >= peak])
    at_peak = at_peak[at_peak > 0]
    best = int(at_peak[np.argmax(stats[at_peak, cv2.CC_STAT_AREA])])
    keys = (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
    return tuple(int(stats[best, k]) for k in keys), labels == best, peak


def mask_box_to_full(
    box_xywh_mask: tuple[float, float, float, float], mask_size: int, crop: SquareCrop, image_wh: tuple[int, int]
) -> tuple[float, float, float, float] | None:
    """A box in mask pixels (a ``mask_size``² map over the crop) → full-image pixels, clipped to the image.

    Mask pixel ``i`` covers crop coordinates ``[i·f, (i+1)·f)`` with ``f = crop.size / mask_size``.
    None when the box lies entirely in the crop's padding.
    """
    x, y, w, h = (float(v) for v in box_xywh_mask)
    f = crop.size / float(mask_size)
    corners = crop.crop_to_full(np.array([[x, y], [x + w, y + h]]) * f)
    W, H = image_wh
    x0, y0 = np.clip(corners[0], 0.0, [W, H])
    x1, y1 = np.clip(corners[1], 0.0, [W, H])
    if x1 <= x0 or y1 <= y0:
        return None
    return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))


def model_fingerprint(model: Any) -> str:
    """Identity of a model's predictions: its config and trainable weights (``head`` when it has one)."""
    h = hashlib.sha1()
    config = getattr(model, "config", None)
    to_dict = getattr(config, "to_dict", None)
    h.update(json.dumps(to_dict() if callable(to_dict) else repr(config), sort_keys=True, default=str).encode())
    weights = getattr(model, "head", model)
    if isinstance(weights, torch.nn.Module):
        for name, value in weights.state_dict().items():
            h.update(name.encode())
            h.update(value.detach().cpu().reshape(-1).contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


class SelfLocaliser:
    """Self-localisation (``--crop self``), see the module doc; options in
    :class:`~horyon.localise.config.SelfLocaliserConfig` (``config`` and/or keyword overrides).

    ``model``: an already loaded localiser (or any module as in the module doc), else the config's
    checkpoint, else the packaged localiser (loaded once per process). ``cache_dir`` keeps the
    boxes as JSON per (image, prompt, thresholds, model weights).
    """

    name = "self"
    crop_margin: float | None = None  # the pipeline's margin

    def __init__(
        self,
        model: Any = None,
        config: SelfLocaliserConfig | None = None,
        device: str | torch.device = "cpu",
        cache_dir: str | Path | None = None,
        **overrides: Any,
    ) -> None:
        self.config = cfg = with_overrides(config or SelfLocaliserConfig(), overrides, "self localiser")
        for name in ("min_confidence", "relative_threshold"):
            if not 0.0 < float(getattr(cfg, name)) < 1.0:
                raise HoryonInputError(f"{name} must be in (0, 1), got {getattr(cfg, name)}")
        if model is not None and cfg.checkpoint is not None:
            raise HoryonInputError("SelfLocaliser: give a model or a checkpoint, not both")
        if model is None:
            source = cfg.checkpoint or default_localiser_path()
            if source is None:
                raise HoryonInputError("--crop self needs a localiser checkpoint (--localiser PATH): this install has none")
            model = load_localiser_model(source, device)
        self.model = model
        config = self.model.config
        self.input_size = int(getattr(config, "image_size", None) or config.crop_size)
        self.min_confidence = float(cfg.min_confidence)
        self.relative_threshold = float(cfg.relative_threshold)
        self.cache = DetectionCache(cache_dir)
        self._fingerprint = model_fingerprint(self.model)

    def cache_key(self, rgb: np.ndarray, prompt: str) -> str:
        fields = [image_digest(rgb), " ".join(prompt.split()), f"{self.min_confidence:.6g}", f"{self.relative_threshold:.6g}"]
        fields.append(self._fingerprint)
        return hashlib.sha1("\n".join(["self-v2", *fields]).encode()).hexdigest()[:24]

    def _device(self) -> torch.device:
        try:
            return next(self.model.parameters()).device
        except (AttributeError, StopIteration):
            return torch.device("cpu")

    @torch.no_grad()
    def predict_mask(self, rgb: np.ndarray, prompt: str) -> tuple[np.ndarray, SquareCrop]:
        """Heat-map probabilities (M, M) float32 over the whole-image crop, and that crop."""
        H, W = rgb.shape[:2]
        crop = full_crop((W, H), self.input_size)
        image = torch.from_numpy(np.ascontiguousarray(crop.apply(rgb, "area")))
        image = image.permute(2, 0, 1)[None].float().div(255.0).to(self._device())
        if hasattr(self.model, "eval"):
            self.model.eval()
        logits = self.model(image, [prompt]).mask_logits
        if logits.ndim != 4 or logits.shape[:2] != (1, 1) or logits.shape[2] != logits.shape[3]:
            raise HoryonInputError(f"model mask logits must be (1, 1, M, M), got {tuple(logits.shape)}")
        return torch.sigmoid(logits[0, 0].float()).cpu().numpy(), crop

    def localise(self, rgb: np.ndarray, prompt: str, image_name: str = "view") -> Localisation:
        """The box around the heat map's peak, in full-image pixels, or "not found" (see the module doc)."""
        prob, crop = self.predict_mask(rgb, prompt)
        box_cells, _, peak = peak_component(prob, self.relative_threshold)
        if peak < self.min_confidence:
            return Localisation(
                None, score=peak,
                reason=f"{image_name}: {prompt!r} not found (localiser confidence {peak:.2f} < {self.min_confidence:.2f})",
            )
        box = mask_box_to_full(box_cells, prob.shape[0], crop, (rgb.shape[1], rgb.shape[0]))
        if box is None:
            return Localisation(None, score=0.0, reason=f"{image_name}: the heat map's peak lies only in the padding")
        return Localisation(box, score=peak)

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation:
        """The view's own box when the caller gives one (a user's click), else :meth:`localise` (cached)."""
        if hint.box_xywh is not None:
            return Localisation(tuple(float(v) for v in hint.box_xywh), score=1.0)
        key = self.cache_key(frame.rgb, prompt)
        cached = self.cache.get(key)
        if cached is not None:
            dets, reason = cached
            return Localisation(dets[0].box_xywh, dets[0].score) if dets else Localisation(None, 0.0, reason)
        result = self.localise(frame.rgb, prompt, frame.name)
        dets = []
        if result.box_xywh is not None:
            x, y, w, h = result.box_xywh
            dets = [Detection((x, y, x + w, y + h), result.score, "")]
        self.cache.put(
            key,
            dets,
            reason=result.reason,
            localiser=self.name,
            image=frame.name,
            image_sha1=image_digest(frame.rgb),
            image_wh=[frame.width, frame.height],
            prompt=prompt,
            min_confidence=self.min_confidence,
            relative_threshold=self.relative_threshold,
            model=self._fingerprint,
        )
        return Localisation(dets[0].box_xywh, dets[0].score) if dets else result
