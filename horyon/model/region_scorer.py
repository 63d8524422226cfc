"""The region scorer: which of a view's proposals (if any) the prompt describes.

Given class-agnostic proposals (:mod:`horyon.localise.depth_proposals`) it scores each region
against the prompt, and adds one "not here" option:

1. a descriptor per region (:func:`region_descriptors`): the share of each of the basic colour
   names among its pixels (:func:`horyon.synth.colors.pixel_colour_names`, at full resolution),
   their mean and spread of RGB, the frozen EfficientNet-Lite0 features averaged over the region
   at the strides in ``cnn_strides`` (the whole image seen at ``image_size``), the region's
   log area share and log aspect ratio, and with ``geometry`` its metric size from the depth
   (:func:`~horyon.localise.depth_proposals.region_extents_m`: height above the support plane,
   footprint extents; logs of millimetres);
2. the prompt: MiniLM-L6 token features, mean-pooled;
3. region r and text t are embedded (two MLPs) and a third MLP scores ``[r ⊙ t, r, t]``;
   the "not here" logit is an MLP of t alone (a learned constant instead scored lower on
   synthetic validation and no better on lmo-s2: docs/MODEL_CARD.md);
4. a softmax over the regions and "not here": the best region's probability is the confidence.
   With ``members`` > 1, that many heads (different initialisations, each trained on its own
   batches) are averaged at the logits: a single head's lmo-s2 recall moves by ±0.09 with its seed
   (±0.03 on renders); the mean of four is steadier and 0.01–0.13 better on unseen synthetic
   objects, not measurably better on lmo-s2 (docs/MODEL_CARD.md).

Pooling over an exact region keeps the evidence of small objects, which a stride-16 heat map
blurs into its neighbours, and choosing among a handful of regions is an easier task than
drawing a mask. Output: logits (B, P + 1), the last column "not here".
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from horyon.errors import HoryonInputError
from horyon.geometry.crop import full_crop
from horyon.synth.colors import COLOUR_NAMES, exposure_gained, pixel_colour_names

CHECKPOINT_FORMAT = "horyon-region-scorer-v1"
GEOMETRY_DIM = 4
_CNN_CHANNELS = {4: 24, 8: 40, 16: 112}  # EfficientNet-Lite0's widths at its strides


@dataclass
class RegionScorerConfig:
    """Architecture of the region scorer. ``image_size``: the padded square the encoder sees (a
    multiple of 32); ``cnn_strides``: which encoder maps are pooled into the descriptor;
    ``colour_exposure``: when set, the colour columns are read from the image under the one gain
    that brings its median value to this (:func:`~horyon.synth.colors.exposure_gained`; the CNN
    sees the image as it is)."""

    image_size: int = 320
    cnn_strides: tuple[int, ...] = (8,)
    hidden: int = 128
    max_text_tokens: int = 32
    geometry: bool = False
    members: int = 1
    colour_exposure: float | None = None

    def __post_init__(self) -> None:
        if self.image_size <= 0 or self.image_size % 32:
            raise HoryonInputError(f"RegionScorerConfig.image_size must be a positive multiple of 32, got {self.image_size}")
        self.cnn_strides = tuple(int(s) for s in self.cnn_strides)
        if self.members < 1:
            raise HoryonInputError(f"RegionScorerConfig.members must be ≥ 1, got {self.members}")
        if self.colour_exposure is not None and not 0.0 < self.colour_exposure <= 1.0:
            raise HoryonInputError(f"RegionScorerConfig.colour_exposure must be in (0, 1] or None, got {self.colour_exposure}")
        bad = [s for s in self.cnn_strides if s not in _CNN_CHANNELS]
        if bad:
            raise HoryonInputError(f"RegionScorerConfig.cnn_strides: {bad} not among {sorted(_CNN_CHANNELS)}")

    @property
    def appearance_dim(self) -> int:
        """The descriptor's leading columns that say what a region looks like (colour and CNN
        features), before its area, aspect and metric size."""
        return len(COLOUR_NAMES) + 6 + sum(_CNN_CHANNELS[s] for s in self.cnn_strides)

    @property
    def descriptor_dim(self) -> int:
        return self.appearance_dim + 2 + (GEOMETRY_DIM if self.geometry else 0)

    def to_dict(self) -> dict[str, Any]:
        from horyon.core.config import to_dict

        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RegionScorerConfig":
        from horyon.core.config import from_dict

        return from_dict(cls, data, "RegionScorerConfig")


def _per_label_mean(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n, C) mean of ``values`` (N, C) per label 1…n (label 0 is left out)."""
    count = np.maximum(np.bincount(labels, minlength=n + 1)[1:], 1).astype(np.float64)
    sums = np.stack([np.bincount(labels, values[:, c], minlength=n + 1)[1:] for c in range(values.shape[1])], 1)
    return sums / count[:, None]


def _per_label_shares(labels: np.ndarray, classes: np.ndarray, n: int, k: int) -> np.ndarray:
    """(n, k) share of each class 0…k−1 among the pixels of each label 1…n: the mean of the
    classes' one-hot rows, counted in one pass."""
    counts = np.bincount(labels * k + classes, minlength=(n + 1) * k).reshape(n + 1, k)[1:].astype(np.float64)
    return counts / np.maximum(counts.sum(1), 1.0)[:, None]


def _per_label_cell_mean(labels: np.ndarray, cells: np.ndarray, cell_values: np.ndarray, n: int) -> np.ndarray:
    """(n, C) mean over each label's pixels of the value of the cell each pixel lies in:
    ``cells`` (N,) flat indices into ``cell_values`` (G, C). Pixels are counted per label and
    cell, then the counts weight the cells' values (one (n, G) × (G, C) product)."""
    g = len(cell_values)
    counts = np.bincount(labels * g + cells, minlength=(n + 1) * g).reshape(n + 1, g)[1:].astype(np.float64)
    return (counts @ cell_values.astype(np.float64)) / np.maximum(counts.sum(1), 1.0)[:, None]


def geometry_columns(extents_m: np.ndarray) -> np.ndarray:
    """(n, 4) descriptor columns from :func:`~horyon.localise.depth_proposals.region_extents_m`:
    log(size / 100 mm) / 2, clipped at 1 mm."""
    return (np.log(np.maximum(np.asarray(extents_m, np.float64), 1e-3) / 0.1) / 2.0).astype(np.float32)


def region_descriptors(
    rgb: np.ndarray, labels: np.ndarray, n: int, cnn_maps: dict[int, torch.Tensor], image_size: int,
    colour_rgb: np.ndarray | None = None,
) -> np.ndarray:
    """(n, D) float32 descriptors (module doc, step 1, without the geometry columns) of the regions
    1…n of ``labels`` (H, W) int.

    ``rgb`` (H, W, 3) uint8; ``cnn_maps[s]`` (C, S/s, S/s) encoder features of the whole image
    seen at ``image_size`` S (:func:`~horyon.geometry.crop.full_crop`), for each pooled stride;
    ``colour_rgb`` (H, W, 3) uint8, when given, the image the colour columns (names, RGB mean and
    spread) are read from instead of ``rgb``."""
    from scipy.ndimage import find_objects

    H, W = labels.shape
    colour_rgb = rgb if colour_rgb is None else colour_rgb
    if rgb.shape[:2] != (H, W) or colour_rgb.shape[:2] != (H, W):
        raise HoryonInputError(f"region descriptors: image {rgb.shape[:2]} (colour {colour_rgb.shape[:2]}) and labels "
                               f"{labels.shape} differ in size")
    lab = labels.reshape(-1).astype(np.int64)
    inside = lab > 0
    lab_in = lab[inside]
    pixels = colour_rgb.reshape(-1, 3)[inside]
    x = pixels.astype(np.float64) / 255.0
    mean = _per_label_mean(lab_in, x, n)
    std = np.sqrt(np.maximum(_per_label_mean(lab_in, x * x, n) - mean * mean, 0.0))
    parts = [_per_label_shares(lab_in, pixel_colour_names(pixels), n, len(COLOUR_NAMES)), mean - 0.5, std]
    crop = full_crop((W, H), image_size)
    ys, xs = np.divmod(np.nonzero(inside)[0], W)
    uv = crop.full_to_crop(np.stack([xs + 0.5, ys + 0.5], 1))
    for s in sorted(cnn_maps):
        fmap = cnn_maps[s].detach().float().cpu().numpy()
        g = fmap.shape[-1]
        cx, cy = (np.clip(uv // s, 0, g - 1).astype(np.int64)).T
        parts.append(_per_label_cell_mean(lab_in, cy * g + cx, fmap.reshape(len(fmap), -1).T, n))
    area = np.maximum(np.bincount(lab_in, minlength=n + 1)[1:], 1) / float(H * W)
    extent = np.ones((n, 2))  # (width, height) of each region's pixel box; 1 for a region without pixels
    for i, box in enumerate(find_objects(labels, max_label=n)):
        if box is not None:
            extent[i] = box[1].stop - box[1].start, box[0].stop - box[0].start
    parts.append(np.stack([np.log(area) / 5.0, np.log(extent[:, 0] / extent[:, 1])], 1))
    return np.concatenate(parts, 1).astype(np.float32)


class RegionScorerHead(nn.Module):
    """The trainable part: ``forward(regions (B, P, D), valid (B, P) bool, text (B, T)) -> (B, P + 1)``."""

    def __init__(self, config: RegionScorerConfig, text_dim: int) -> None:
        super().__init__()
        h = config.hidden
        self.region = nn.Sequential(nn.Linear(config.descriptor_dim, h), nn.GELU(), nn.Linear(h, h))
        self.text = nn.Sequential(nn.Linear(text_dim, h), nn.GELU(), nn.Linear(h, h))
        self.score = nn.Sequential(nn.Linear(3 * h, h), nn.GELU(), nn.Linear(h, 1))
        self.absent = nn.Sequential(nn.Linear(h, h), nn.GELU(), nn.Linear(h, 1))

    def forward(self, regions: torch.Tensor, valid: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        r = self.region(regions)
        t = self.text(text)
        tr = t[:, None].expand_as(r)
        z = self.score(torch.cat([r * tr, r, tr], -1))[..., 0].masked_fill(~valid, -1e4)
        return torch.cat([z, self.absent(t)], 1)


class RegionScorerEnsemble(nn.Module):
    """``members`` heads with the head's interface; the logits are the members' mean."""

    def __init__(self, config: RegionScorerConfig, text_dim: int) -> None:
        super().__init__()
        self.members = nn.ModuleList(RegionScorerHead(config, text_dim) for _ in range(config.members))

    def forward(self, regions: torch.Tensor, valid: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(regions, valid, text) for m in self.members]).mean(0)


def head_members(head: nn.Module) -> list[nn.Module]:
    """The heads to train: an ensemble's members, or the head itself."""
    return list(head.members) if isinstance(head, RegionScorerEnsemble) else [head]


class RegionScorer(nn.Module):
    """The head with the frozen encoders it needs; :meth:`probabilities` scores one view's regions."""

    def __init__(self, config: RegionScorerConfig, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        if encoder is None:
            from horyon.model.config import HoryonConfig
            from horyon.model.encoders import build_encoder

            encoder = build_encoder(HoryonConfig(family="lite", crop_size=config.image_size, max_text_tokens=config.max_text_tokens))
        self.encoder = encoder
        # one head keeps the state-dict layout of single-head checkpoints
        head_type = RegionScorerHead if config.members == 1 else RegionScorerEnsemble
        self.head = head_type(config, int(encoder.text_dim))

    @torch.no_grad()
    def sentence(self, prompts: list[str]) -> torch.Tensor:
        """(B, T) mean-pooled MiniLM token features of the prompts."""
        text, mask = self.encoder.text_encoder(list(prompts))
        m = mask.to(text.dtype)[..., None]
        return (text * m).sum(1) / m.sum(1).clamp_min(1.0)

    def prompt_embedding(self, prompt: str) -> torch.Tensor:
        """(1, T) :meth:`sentence` of one prompt. Both views of a pair (and a benchmark's many views)
        share a prompt; the text encoder keeps its recent prompts' features
        (:class:`~horyon.model.encoders.lite.MiniLMTextEncoder`), so it is encoded once."""
        return self.sentence([prompt])

    @torch.no_grad()
    def cnn_maps(self, rgb: np.ndarray) -> dict[int, torch.Tensor]:
        """{stride: (C, S/s, S/s)} encoder features of the whole image (longer side S, zero-padded)."""
        if not self.config.cnn_strides:
            return {}
        H, W = rgb.shape[:2]
        crop = full_crop((W, H), self.config.image_size)
        image = torch.from_numpy(np.ascontiguousarray(crop.apply(rgb, "area"))).permute(2, 0, 1)[None].float().div(255.0)
        maps = self.encoder.vision.features(image, max_stride=max(self.config.cnn_strides))
        return {s: maps[s][0] for s in self.config.cnn_strides}

    def descriptors(self, rgb: np.ndarray, labels: np.ndarray, n: int, extents_m: np.ndarray | None = None) -> np.ndarray:
        """(n, D) descriptors of the regions 1…n of ``labels``. With ``geometry`` in the config,
        ``extents_m`` (n, 4) from :func:`~horyon.localise.depth_proposals.region_extents_m`; None
        (a region not cut from the depth, such as a user's box) gives zero geometry columns."""
        target = self.config.colour_exposure
        colour_rgb = None if target is None else exposure_gained(rgb, target)
        d = region_descriptors(rgb, labels, n, self.cnn_maps(rgb), self.config.image_size, colour_rgb)
        if not self.config.geometry:
            return d
        geo = np.zeros((n, GEOMETRY_DIM), np.float32) if extents_m is None else geometry_columns(extents_m)
        return np.concatenate([d, geo], 1)

    @torch.no_grad()
    def probabilities(self, descriptors: np.ndarray, prompt: str, region_bias: np.ndarray | None = None) -> np.ndarray:
        """(P + 1,) softmax over the P regions and "not here" (last); ``region_bias`` (P,) is added
        to the regions' logits first (e.g. :mod:`horyon.localise.label_evidence`)."""
        d = torch.from_numpy(np.asarray(descriptors, np.float32))[None]
        logits = self.head.eval()(d, torch.ones(d.shape[:2], dtype=torch.bool), self.prompt_embedding(prompt))[0]
        if region_bias is not None:
            bias = torch.as_tensor(np.asarray(region_bias, np.float32))
            if bias.shape != (d.shape[1],):
                raise HoryonInputError(f"region_bias must have one value per region ({d.shape[1]}), got {tuple(bias.shape)}")
            logits = torch.cat([logits[:-1] + bias, logits[-1:]])
        return torch.softmax(logits, 0).numpy()

    def save(self, path: str | Path, overwrite: bool = False, metadata: dict[str, str] | None = None) -> Path:
        """The head's weights as safetensors, the config (JSON) in the metadata; atomic, no silent overwrite."""
        from horyon.model.horyon import write_head

        meta = {"format": CHECKPOINT_FORMAT, "region_scorer_config": json.dumps(self.config.to_dict())}
        return write_head(path, self.head, {**meta, **(metadata or {})}, overwrite)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu", encoder: nn.Module | None = None) -> "RegionScorer":
        from horyon.model.horyon import load_head_state, read_head

        state, meta = read_head(path)
        if meta.get("format") != CHECKPOINT_FORMAT:
            raise HoryonInputError(f"{path} is not a horyon region-scorer checkpoint (format {meta.get('format')!r})")
        config = RegionScorerConfig.from_dict(json.loads(meta["region_scorer_config"]))
        return load_head_state(cls(config, encoder=encoder), state, path, "region-scorer checkpoint").to(device).eval()


def scorer_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over regions + "not here"; ``target`` (B,) region index, or −1 for "not here"."""
    absent = torch.full_like(target, logits.shape[1] - 1)
    return F.cross_entropy(logits, torch.where(target < 0, absent, target))
