"""Training views for the whole-image localiser: frozen-encoder outputs cached once, prompts sampled per step.

Each view of a BOP-format dataset (``horyon synth``) is resized as the localiser sees it at
inference (:func:`~horyon.geometry.crop.full_crop`), encoded once, and kept in memory as float16:
stride-16 map, stride-8 and stride-4 skips, and the colour cues at strides 16, 8 and 4
(:func:`~horyon.model.localiser.colour_cues`). Each annotated
target gives a heat target: the share of each stride-4 cell covered by its ``mask_visib``.

A training sample is (view, prompt, target): a present object's prompt with its heat target, or
a prompt the view cannot answer with an empty target — an object absent from the view, or a
present object's misleading prompt (its wrong colour).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from horyon.errors import HoryonInputError
from horyon.geometry.crop import full_crop
from horyon.model.encoders.base import EncoderOutput
from horyon.model.localiser import LocaliserModel, colour_cues


@dataclass
class ViewTargets:
    """Targets of one view: object ids, their heat targets (n, M, M) float16 and visible fractions."""

    obj_ids: list[int]
    heat: torch.Tensor
    visib: list[float]


@dataclass
class EncodedViews:
    """Cached encoder outputs of N views (float16) and their targets; ``prompts[obj_id][kind]``."""

    fusion_map: torch.Tensor  # (N, C16, S/16, S/16)
    skip8: torch.Tensor  # (N, C8, S/8, S/8)
    skip4: torch.Tensor  # (N, C4, S/4, S/4)
    cue16: torch.Tensor  # (N, 3 + n, S/16, S/16) colour cues
    cue8: torch.Tensor  # (N, n, S/8, S/8)
    cue4: torch.Tensor  # (N, n, S/4, S/4)
    targets: list[ViewTargets]
    prompts: dict[int, dict[str, str]]

    def __len__(self) -> int:
        return len(self.targets)


def heat_target(mask: np.ndarray, heat_size: int) -> np.ndarray:
    """(H, W) bool mask → (heat_size, heat_size) float32: the share of each cell of the padded
    whole-image square that the mask covers."""
    H, W = mask.shape
    return full_crop((W, H), heat_size).apply(mask.astype(np.float32), "area")


def whole_image(rgb: np.ndarray, image_size: int) -> torch.Tensor:
    """(H, W, 3) uint8 → (3, S, S) float in [0, 1]: longer side resized to S, the rest zero-padded."""
    H, W = rgb.shape[:2]
    crop = full_crop((W, H), image_size).apply(rgb, "area")
    return torch.from_numpy(np.ascontiguousarray(crop)).permute(2, 0, 1).float().div(255.0)


OBJECT_KEY_STRIDE = 1_000_000


def training_views(roots: list[Path], split: str) -> tuple[list[tuple[Any, int, int, int]], dict[int, dict[str, str]]]:
    """Every view of the datasets as (dataset, scene, image, key offset), and the prompts by object
    key ``offset + obj_id`` with offset = dataset index × :data:`OBJECT_KEY_STRIDE`: two synthetic
    datasets both number their (different) objects from 1."""
    from horyon.data.bop import BopDataset

    views, prompts = [], {}
    for index, root in enumerate(roots):
        ds = BopDataset(Path(root), split=split)
        offset = index * OBJECT_KEY_STRIDE
        views += [(ds, s, im, offset) for s in ds.scene_ids() for im in ds.image_ids(s)]
        prompts.update({offset + int(k): v for k, v in ds.prompts().items()})
    if not views:
        raise HoryonInputError(f"no views found in {[str(r) for r in roots]} (split {split!r})")
    return views, prompts


def encode_views(
    roots: list[Path], split: str, model: LocaliserModel, batch_size: int = 16, max_views: int | None = None,
    progress: bool = True, camera_look: float = 0.0, seed: int = 0,
) -> EncodedViews:
    """Encode every view of the datasets in ``roots`` (their obj ids must not collide).

    ``camera_look``: the share of views shown under a random camera look
    (:func:`~horyon.synth.camera_look.apply_camera_look`), drawn per view from ``(seed, index)``.
    """
    import cv2

    from horyon.synth.camera_look import apply_camera_look

    if not 0.0 <= camera_look <= 1.0:
        raise HoryonInputError(f"camera_look must be in [0, 1], got {camera_look}")

    views, prompts = training_views(roots, split)
    if max_views is not None:
        views = views[:max_views]
    S, M = model.config.image_size, model.config.heat_size
    maps: dict[str, list[torch.Tensor]] = {k: [] for k in MAP_KEYS}
    targets = []
    bar = tqdm(total=len(views), desc="encoding views", unit="view", disable=not progress)
    for start in range(0, len(views), batch_size):
        chunk = views[start : start + batch_size]
        images = []
        for k, (ds, s, im, key_offset) in enumerate(chunk):
            rgb = cv2.cvtColor(cv2.imread(str(ds.rgb_path(s, im)), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            rng = np.random.default_rng([seed, start + k])
            if camera_look > 0.0 and rng.random() < camera_look:
                rgb = apply_camera_look(rgb, rng)
            images.append(whole_image(rgb, S))
            insts = ds.instances(s, im)
            heat = [heat_target(ds.mask(s, im, i.inst) > 0, M) for i in insts]
            targets.append(ViewTargets(
                [key_offset + int(i.obj_id) for i in insts],
                torch.from_numpy(np.stack(heat)).half() if heat else torch.zeros(0, M, M, dtype=torch.float16),
                [float(ds.visible_fraction(s, im, i.inst)) for i in insts],
            ))
        batch = torch.stack(images)
        enc = model.encoder.vision.features(batch, max_stride=16)
        for key, value in zip(MAP_KEYS, (enc[16], enc[8], enc[4], *colour_cues(batch))):
            maps[key].append(value.half())
        bar.update(len(chunk))
    bar.close()
    return EncodedViews(*(torch.cat(maps[k]) for k in MAP_KEYS), targets, prompts)


PROMPT_KINDS = ("standard", "no_name", "generic")
MAP_KEYS = ("fusion_map", "skip8", "skip4", "cue16", "cue8", "cue4")  # the EncodedViews tensors, in order


@dataclass
class SampleMix:
    """How samples are drawn: ``negative`` share with an absent object's prompt, ``misleading`` share
    with a present object's misleading prompt (both empty targets); the rest a present object
    (visible fraction ≥ ``min_visib``) under a prompt kind drawn with ``kind_weights``.

    ``rename``: the share of standard and misleading prompts (present, absent or misleading
    samples alike) whose object name is swapped for a random one of :func:`rename_vocabulary`.
    The synthetic objects have a dozen names and a user's have any; with every name seen in
    training tied to its shapes, an unknown name ("hole puncher") reads as evidence that the
    object is not there. Swapped names teach that a name the scorer does not know says nothing,
    and that the colour and material words still decide."""

    negative: float = 0.25
    misleading: float = 0.15
    min_visib: float = 0.1
    kind_weights: tuple[float, float, float] = (0.6, 0.2, 0.2)
    rename: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.rename <= 1.0:
            raise HoryonInputError(f"mix.rename must be a share in [0, 1], got {self.rename}")
        self.kind_weights = tuple(float(w) for w in self.kind_weights)
        if len(self.kind_weights) != 3 or min(self.kind_weights) < 0 or sum(self.kind_weights) <= 0:
            raise HoryonInputError(f"mix.kind_weights: need 3 non-negative weights (standard, no_name, generic), "
                                   f"not all 0; got {list(self.kind_weights)}")
        if not (0.0 <= self.negative and 0.0 <= self.misleading and self.negative + self.misleading <= 1.0):
            raise HoryonInputError(f"mix: negative and misleading shares must be ≥ 0 and sum to ≤ 1, got "
                                   f"{self.negative}, {self.misleading}")


@lru_cache(maxsize=2)
def rename_vocabulary(held_out: bool = False) -> tuple[str, ...]:
    """Object names for :attr:`SampleMix.rename`: the distinct first lemmas of the ImageNet labels
    ("tench", "goldfish", ...), every other one (499 names); ``held_out`` gives the rest, names
    that training never swaps in, for validating on unknown names."""
    from horyon.localise.label_evidence import imagenet_label_names

    return tuple(dict.fromkeys(imagenet_label_names()))[int(held_out)::2]


def swap_name(prompt: str, name: str, new: str) -> str:
    """``prompt`` with its last ``name`` replaced by ``new`` (unchanged without ``name``):
    "pink plastic mug" → "pink plastic goldfish"."""
    head, found, tail = prompt.rpartition(name)
    return head + new + tail if found else prompt


def draw_samples(views: EncodedViews, n: int, mix: SampleMix, rng: np.random.Generator) -> list[tuple[int, str, int]]:
    """``n`` samples (view index, prompt, target index or −1 for an empty target)."""
    all_ids = np.array(sorted(views.prompts))
    weights = np.asarray(mix.kind_weights, float) / np.sum(mix.kind_weights)
    names = rename_vocabulary() if mix.rename > 0 else ()

    def prompt(obj: int, kind: str) -> str:
        entry = views.prompts[obj]
        text, name = entry[kind], entry.get("name", "")
        if names and kind in ("standard", "misleading") and name and name in text and rng.random() < mix.rename:
            return swap_name(text, name, names[int(rng.integers(len(names)))])
        return text

    out = []
    while len(out) < n:
        v = int(rng.integers(len(views)))
        t = views.targets[v]
        visible = [k for k, f in enumerate(t.visib) if f >= mix.min_visib]
        r = rng.random()
        if r < mix.negative or not visible:
            absent = all_ids[~np.isin(all_ids, t.obj_ids)]
            if absent.size == 0:
                continue
            obj = int(absent[rng.integers(absent.size)])
            out.append((v, prompt(obj, PROMPT_KINDS[rng.choice(3, p=weights)]), -1))
        elif r < mix.negative + mix.misleading:
            k = visible[int(rng.integers(len(visible)))]
            out.append((v, prompt(t.obj_ids[k], "misleading"), -1))
        else:
            k = visible[int(rng.integers(len(visible)))]
            out.append((v, prompt(t.obj_ids[k], PROMPT_KINDS[rng.choice(3, p=weights)]), k))
    return out


class TextCache:
    """MiniLM token features per distinct prompt, computed once."""

    def __init__(self, text_encoder: torch.nn.Module) -> None:
        self.encoder = text_encoder
        self.cache: dict[str, torch.Tensor] = {}

    @torch.no_grad()
    def batch(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        new = sorted({p for p in prompts if p not in self.cache})
        for i in range(0, len(new), 64):
            text, mask = self.encoder(new[i : i + 64])
            for k, p in enumerate(new[i : i + 64]):
                self.cache[p] = text[k, : int(mask[k].sum())].clone()
        feats = [self.cache[p] for p in prompts]
        L = max(f.shape[0] for f in feats)
        text = torch.zeros(len(feats), L, feats[0].shape[1])
        mask = torch.zeros(len(feats), L, dtype=torch.bool)
        for k, f in enumerate(feats):
            text[k, : f.shape[0]] = f
            mask[k, : f.shape[0]] = True
        return text, mask


def collate(views: EncodedViews, samples: list[tuple[int, str, int]], text: TextCache) -> tuple[EncoderOutput, list[torch.Tensor], torch.Tensor]:
    """(encoder output, colour cues, heat targets (B, 1, M, M) float32) of ``samples``."""
    idx = torch.tensor([s[0] for s in samples])
    M = views.skip4.shape[-1]
    heat = torch.zeros(len(samples), 1, M, M)
    for b, (v, _, k) in enumerate(samples):
        if k >= 0:
            heat[b, 0] = views.targets[v].heat[k].float()
    t, m = text.batch([s[1] for s in samples])
    enc = EncoderOutput(views.fusion_map[idx].float(), [views.skip8[idx].float(), views.skip4[idx].float()], t, m)
    cues = [views.cue16[idx].float(), views.cue8[idx].float(), views.cue4[idx].float()]
    return enc, cues, heat
