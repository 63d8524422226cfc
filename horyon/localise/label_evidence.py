"""ImageNet label evidence: does a proposal look like what the prompt names?

The region scorer learns from renders only; the frozen EfficientNet-Lite0 it already loads was
trained on real photos, and its 1000-way ImageNet classifier ships with it. Where the prompt names
something in that label set (a power drill, a coffee mug, a banana), the classifier recognises it in
a real image better than anything learned from procedural objects. The bridge between the prompt
and the labels is the same MiniLM sentence space the scorer uses:

1. each proposal becomes a square crop around its box (side ``context`` × the longer box side),
   its pixels outside the proposal set to grey, resized to ``crop_px`` (:func:`masked_square_crops`);
2. the classifier gives each crop a distribution p_k over the 1000 labels;
3. the prompt gives a distribution w over the labels: a softmax of the cosine similarity of its
   sentence embedding with each label's first lemma, at ``temperature`` (:func:`label_weights`);
4. the evidence of proposal k is ``clip(log(1000 · p_k · w), 0, max_log_ratio)``
   (:func:`label_log_ratio`): how much more the crop looks like the prompt's labels than a crop
   with a flat label distribution would. It is one-sided on purpose: most objects a user names are
   not ImageNet labels, so the classifier may vouch for a region but never veto one;
5. ``weight`` × evidence is added to the region scorer's logits (not to "not here").

The same pass gives each crop the classifier's pooled 1280-d features (:meth:`LabelEvidence.embeddings`):
what the network makes of the object, which the cross-view choice compares between the two views
(:mod:`horyon.localise.cross_view`).

Cost: one classifier pass per proposal at ``crop_px``² (EfficientNet-Lite0 at 128² ≈ 0.13 GFLOP
a crop); the class distributions of the last few images are kept, so other prompts on the same
image (a benchmark's instances, both views of several pairs) reuse them. The label embeddings
are computed once per text encoder.

Labels: ``horyon/assets/imagenet-labels.tsv``, the ImageNet-1k WordNet synsets in the classifier's
output order with their lemmas (WordNet's names, as listed in timm's ``imagenet_synset_to_lemma``).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from functools import lru_cache
from typing import Callable

import cv2
import numpy as np
import torch

from horyon.errors import HoryonInputError
from horyon.localise.config import LabelEvidenceOptions
from horyon.weights import ASSETS

IMAGENET_LABELS = ASSETS / "imagenet-labels.tsv"
NUM_LABELS = 1000
BACKGROUND_GREY = 124  # the TF-Lite input mean: a masked-out pixel reads as zero to the network


@lru_cache(maxsize=1)
def imagenet_label_names() -> tuple[str, ...]:
    """The 1000 ImageNet labels' first lemmas, in the classifier's output order."""
    rows = [line.rstrip("\n").split("\t") for line in IMAGENET_LABELS.read_text(encoding="utf-8").splitlines()]
    if len(rows) != NUM_LABELS or any(len(r) != 2 for r in rows):
        raise HoryonInputError(f"{IMAGENET_LABELS}: expected {NUM_LABELS} lines 'synset<TAB>lemmas'")
    return tuple(r[1].split(",")[0].strip() for r in rows)


def masked_square_crops(
    rgb: np.ndarray, labels: np.ndarray, boxes_xywh: list, crop_px: int, context: float = 1.2,
    ids: list[int] | None = None,
) -> np.ndarray:
    """(P, crop_px, crop_px, 3) uint8: proposal k (pixels ``labels == ids[k]``, default k + 1) in a
    square of side ``context`` × its box's longer side, centred on the box; other pixels and the
    outside grey.

    ``rgb`` (H, W, 3) uint8, ``labels`` (H, W) int, ``boxes_xywh`` P boxes in pixels. Each crop
    reads only the pixels under its square, so the cost follows the boxes' size, not the image's."""
    if rgb.shape[:2] != labels.shape:
        raise HoryonInputError(f"label evidence: image {rgb.shape[:2]} and labels {labels.shape} differ in size")
    ids = [k + 1 for k in range(len(boxes_xywh))] if ids is None else [int(i) for i in ids]
    if len(ids) != len(boxes_xywh):
        raise HoryonInputError(f"label evidence: {len(ids)} label ids for {len(boxes_xywh)} boxes")
    H, W = labels.shape
    out = np.empty((len(boxes_xywh), crop_px, crop_px, 3), np.uint8)
    for k, ((x, y, w, h), label) in enumerate(zip(boxes_xywh, ids)):  # a handful of proposals per image
        side = max(float(w), float(h), 1.0) * context
        scale = crop_px / side
        x0, y0 = x + w / 2.0 - side / 2.0, y + h / 2.0 - side / 2.0
        c0, r0 = max(int(np.floor(x0)) - 2, 0), max(int(np.floor(y0)) - 2, 0)
        c1, r1 = min(int(np.ceil(x0 + side)) + 2, W), min(int(np.ceil(y0 + side)) + 2, H)
        out[k] = BACKGROUND_GREY
        if c1 <= c0 or r1 <= r0:
            continue
        patch = np.where((labels[r0:r1, c0:c1] == label)[..., None], rgb[r0:r1, c0:c1], np.uint8(BACKGROUND_GREY))
        M = np.array([[scale, 0.0, (c0 - x0) * scale], [0.0, scale, (r0 - y0) * scale]])
        out[k] = cv2.warpAffine(np.ascontiguousarray(patch), M, (crop_px, crop_px), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=(BACKGROUND_GREY,) * 3)
    return out


def label_weights(prompt_embedding: torch.Tensor, label_embeddings: torch.Tensor, temperature: float) -> torch.Tensor:
    """(L,) softmax over labels of cos(prompt (D,), label (L, D)) / temperature."""
    p = torch.nn.functional.normalize(prompt_embedding.float(), dim=-1)
    e = torch.nn.functional.normalize(label_embeddings.float(), dim=-1)
    return torch.softmax(e @ p / temperature, dim=0)


def label_log_ratio(class_probs: torch.Tensor, weights: torch.Tensor, max_log_ratio: float) -> torch.Tensor:
    """(P,) ``clip(log(L · class_probs (P, L) @ weights (L,)), 0, max_log_ratio)``: 0 for a flat
    class distribution, log L when a region is surely the label the prompt names."""
    expected = class_probs.double() @ weights.double()
    return torch.log(expected * class_probs.shape[-1]).clamp(0.0, max_log_ratio).float()


def _image_key(rgb: np.ndarray, labels: np.ndarray, boxes_xywh: list, ids: list[int] | None) -> str:
    h = hashlib.sha1(np.ascontiguousarray(rgb).tobytes())
    h.update(np.ascontiguousarray(labels, np.int32).tobytes())
    h.update(repr(([tuple(float(v) for v in b) for b in boxes_xywh], ids)).encode())
    return h.hexdigest()


class LabelEvidence:
    """Steps 1–5 of the module doc for one view: :meth:`region_bias` and :meth:`embeddings`.

    ``network``: the frozen EfficientNet-Lite0, or any module with ``pooled_features(images
    (B, 3, S, S) RGB in [0, 1]) -> (B, C)`` and ``classify((B, C)) -> (B, 1000)`` ImageNet logits;
    ``sentence``: prompts → (B, D) sentence embeddings (the region scorer's)."""

    def __init__(self, network: torch.nn.Module, sentence: Callable[[list[str]], torch.Tensor],
                 options: LabelEvidenceOptions | None = None, keep_images: int = 8) -> None:
        self.network = network
        self.sentence = sentence
        self.options = options or LabelEvidenceOptions()
        self._labels: torch.Tensor | None = None
        self._outputs: OrderedDict[str, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()
        self._keep = keep_images

    def label_embeddings(self) -> torch.Tensor:
        """(1000, D) sentence embeddings of the label names, computed on first use."""
        if self._labels is None:
            with torch.no_grad():
                self._labels = self.sentence(list(imagenet_label_names())).float()
        return self._labels

    @torch.no_grad()
    def crop_outputs(
        self, rgb: np.ndarray, labels: np.ndarray, boxes_xywh: list, ids: list[int] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(P, C) pooled features and (P, 1000) label probabilities of each proposal's masked crop
        (:func:`masked_square_crops`; kept for the last few images)."""
        key = _image_key(rgb, labels, boxes_xywh, ids)
        if key in self._outputs:
            self._outputs.move_to_end(key)
            return self._outputs[key]
        o = self.options
        crops = masked_square_crops(rgb, labels, boxes_xywh, o.crop_px, o.context, ids)
        device = next(self.network.parameters()).device
        images = torch.from_numpy(crops).permute(0, 3, 1, 2).float().div(255.0).to(device)
        pooled = self.network.eval().pooled_features(images)
        logits = self.network.classify(pooled)
        if logits.shape != (len(boxes_xywh), NUM_LABELS):
            raise HoryonInputError(f"label evidence: the classifier must give (P, {NUM_LABELS}) logits, got {tuple(logits.shape)}")
        out = (pooled.float().cpu(), torch.softmax(logits.float().cpu(), dim=1))
        self._outputs[key] = out
        while len(self._outputs) > self._keep:
            self._outputs.popitem(last=False)
        return out

    def embeddings(self, rgb: np.ndarray, labels: np.ndarray, boxes_xywh: list, ids: list[int] | None = None) -> np.ndarray:
        """(P, C) float32 pooled classifier features of the proposals ``labels == ids[k]`` (default k + 1)."""
        if not boxes_xywh:
            return np.zeros((0, 0), np.float32)
        return self.crop_outputs(rgb, labels, boxes_xywh, ids)[0].numpy()

    @torch.no_grad()
    def region_bias(self, rgb: np.ndarray, labels: np.ndarray, boxes_xywh: list, prompt: str) -> np.ndarray:
        """(P,) float32 ``weight`` × evidence (module doc, step 4) of the proposals ``labels == k + 1``."""
        if not boxes_xywh:
            return np.zeros(0, np.float32)
        o = self.options
        w = label_weights(self.sentence([prompt])[0], self.label_embeddings(), o.temperature)
        ratio = label_log_ratio(self.crop_outputs(rgb, labels, boxes_xywh)[1], w, o.max_log_ratio)
        return (o.weight * ratio).numpy().astype(np.float32)
