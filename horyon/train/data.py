"""Training pairs from any BOP-format dataset: crops, feature-grid geometry, GT matches, augmentation.

Per view (anchor A, query Q): GT box = bbox of ``mask_visib`` → square crop (``crop_size`` S, margin) →
``rgb`` (3, S, S) float in [0, 1]; at the feature grid h = w = S/2 (nearest sampling): ``mask`` (h, w) bool,
``depth_m`` (h, w) float32 metres, ``K`` (3, 3) float64 intrinsics of the grid. The pair carries the GT
``T_a2q_m`` (4×4 float64, metres) = T_Q,m2c · T_A,m2c⁻¹ (true inverse) and GT matches ``(idx_a, idx_q)``
(flat indices ``v·w + u`` into the grids) from :func:`horyon.model.correspondences.gt_correspondences`.

Training items are augmented: flips (matches, masks, depth and K updated, so 3D agreement is kept) and
colour jitter (image path only; with the encoder cache a random pre-jittered copy is drawn instead).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from horyon.data.base import PoseDataset
from horyon.data.pairs import Pair
from horyon.errors import HoryonInputError
from horyon.geometry.crop import SquareCrop, box_from_mask, square_crop_from_box
from horyon.core.units import pose_mm_to_m, relative_pose
from horyon.train.augment import flip_intrinsics, flip_maps, photometric
from horyon.train.config import AugmentConfig, DataConfig

#: Prompt variants that say the object's name, the ones :attr:`DataConfig.rename` swaps it in.
NAMED_VARIANTS = ("standard", "generic")
#: Seeds the nouns each object is renamed with (with the object id; independent of the run's seed).
RENAME_SEED = 1223


def renamed_prompts(prompts: dict[int, dict[str, str]], obj_id: int, variant: str, choices: int) -> list[str]:
    """Object ``obj_id``'s ``variant`` prompt with its name swapped for each of ``choices`` nouns of
    the training half of :func:`~horyon.train.localiser_data.rename_vocabulary`, drawn once per
    object (seeded by :data:`RENAME_SEED` and the id, so every run and its encoder cache agree).
    Empty when the prompt does not say the name."""
    from horyon.train.localiser_data import rename_vocabulary, swap_name

    name = prompts.get(int(obj_id), {}).get("name", "")
    text = PairDataset.prompt_text(prompts, obj_id, variant)
    if not name or name not in text:
        return []
    nouns = rename_vocabulary()
    picks = np.random.default_rng([RENAME_SEED, int(obj_id)]).choice(len(nouns), size=min(int(choices), len(nouns)), replace=False)
    return [swap_name(text, name, nouns[int(i)]) for i in picks]


def view_key(view: tuple[int, int, int]) -> str:
    """Stable string key of a (scene, image, instance) view, e.g. ``"2-10-3"``."""
    return "-".join(str(int(v)) for v in view)


@dataclass
class ViewGeometry:
    """One cropped view. ``rgb`` (S, S, 3) uint8 (None when served from the encoder cache)."""

    rgb: np.ndarray | None
    mask: np.ndarray  # (h, w) bool, feature grid
    depth_m: np.ndarray  # (h, w) float32 metres, feature grid
    K: np.ndarray  # (3, 3) float64, feature grid
    T_m2c_mm: np.ndarray  # (4, 4) float64
    obj_id: int
    crop_px_per_src_px: float = 1.0  # resize factor of the crop (S / side of the square in the source image)


class ViewLoader:
    """Crops views out of a :class:`PoseDataset`, memoising up to ``memory_views`` of them."""

    def __init__(self, dataset: PoseDataset, crop_size: int, margin: float = 1.1, memory_views: int = 2048) -> None:
        self.dataset = dataset
        self.crop_size = int(crop_size)
        self.margin = float(margin)
        self.memory_views = int(memory_views)
        self._memo: OrderedDict[tuple[int, int, int], ViewGeometry] = OrderedDict()

    def __call__(self, view: tuple[int, int, int]) -> ViewGeometry:
        hit = self._memo.get(view)
        if hit is not None:
            self._memo.move_to_end(view)
            return hit
        geo = self.load(view)
        if self.memory_views > 0:
            self._memo[view] = geo
            if len(self._memo) > self.memory_views:
                self._memo.popitem(last=False)
        return geo

    def load(self, view: tuple[int, int, int]) -> ViewGeometry:
        scene, im, inst = view
        ds = self.dataset
        instances = ds.instances(scene, im)
        if not 0 <= inst < len(instances):
            raise HoryonInputError(f"{ds.name}: scene {scene} image {im} has no instance {inst}")
        frame = ds.frame(scene, im)
        mask = ds.mask(scene, im, inst, visible=True)
        box = box_from_mask(mask)
        if box is None:
            raise HoryonInputError(f"{ds.name}: scene {scene} image {im} instance {inst}: empty visible mask")
        crop = square_crop_from_box(box, self.crop_size, (frame.width, frame.height), margin=self.margin)
        grid = SquareCrop(crop.x0, crop.y0, crop.side, self.crop_size // 2)
        return ViewGeometry(
            rgb=crop.apply(frame.rgb, "linear"),
            mask=grid.apply(mask, "nearest"),
            depth_m=grid.apply(frame.depth_m, "nearest").astype(np.float32),
            K=grid.intrinsics(frame.intrinsics).K,
            T_m2c_mm=instances[inst].T_m2c_mm,
            obj_id=instances[inst].obj_id,
            crop_px_per_src_px=self.crop_size / crop.side,
        )


def relative_pose_m(T_a_m2c_mm: np.ndarray, T_q_m2c_mm: np.ndarray) -> np.ndarray:
    """T_A→Q (4×4 float64, translation in metres) from two model→camera poses in mm."""
    return pose_mm_to_m(relative_pose(T_a_m2c_mm, T_q_m2c_mm))


def pair_matches(
    a: ViewGeometry, q: ViewGeometry, T_a2q_m: np.ndarray, radius_m: float, max_matches: int, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """GT matches (flat indices into the feature grids) of an unflipped pair."""
    from horyon.model.correspondences import gt_correspondences

    return gt_correspondences(
        torch.from_numpy(a.depth_m),
        torch.from_numpy(a.mask),
        torch.from_numpy(a.K),
        torch.from_numpy(q.depth_m),
        torch.from_numpy(q.mask),
        torch.from_numpy(q.K),
        torch.from_numpy(T_a2q_m),
        radius_m=radius_m,
        max_matches=max_matches,
        generator=generator,
    )


class PairDataset(torch.utils.data.Dataset):
    """Items for :func:`collate_pairs`. ``train=True`` augments; validation items are deterministic.

    ``features`` (a :class:`horyon.train.cache.EncoderCache`) replaces images by cached encoder maps
    (``enc_a``/``enc_q``); otherwise items carry ``rgb_a``/``rgb_q`` (3, S, S) float in [0, 1].
    """

    def __init__(
        self,
        views: ViewLoader | Any,
        pairs: list[Pair],
        prompts: dict[int, dict[str, str]],
        data: DataConfig,
        augment: AugmentConfig | None,
        max_matches: int = 2000,
        features: Any | None = None,
        train: bool = True,
        seed: int = 0,
    ) -> None:
        self.views = views
        self.pairs = list(pairs)
        self.prompts = prompts
        self.data = data
        self.augment = augment if train else None
        self.max_matches = int(max_matches)
        self.features = features
        self.train = train
        self.seed = int(seed)
        self.epoch = 0
        self._renamed: dict[tuple[int, str], list[str]] = {}
        for p in self.pairs:
            self.prompt(p.obj_id, data.val_prompt_variant)  # fail early on a missing prompt

    def __len__(self) -> int:
        return len(self.pairs)

    def set_epoch(self, epoch: int) -> None:
        """Training draws depend on (seed, epoch, index): runs are reproducible and resumable."""
        self.epoch = int(epoch)

    def prompt(self, obj_id: int, variant: str) -> str:
        return self.prompt_text(self.prompts, obj_id, variant)

    def renamed(self, obj_id: int, variant: str) -> list[str]:
        """:func:`renamed_prompts` of the object (kept)."""
        key = (int(obj_id), variant)
        if key not in self._renamed:
            self._renamed[key] = renamed_prompts(self.prompts, obj_id, variant, self.data.rename_choices)
        return self._renamed[key]

    @staticmethod
    def prompt_text(prompts: dict[int, dict[str, str]], obj_id: int, variant: str) -> str:
        """The ``variant`` prompt of ``obj_id`` (``generic`` falls back to ``name``)."""
        entry = prompts.get(int(obj_id))
        if entry is None:
            raise HoryonInputError(f"prompts: no entry for object {obj_id} (prompts.json of the training dataset)")
        text = entry.get(variant) or (entry.get("name") if variant == "generic" else None)
        if not text:
            raise HoryonInputError(f"prompts: object {obj_id} has no {variant!r} prompt")
        return text

    def _generator(self, index: int) -> torch.Generator:
        g = torch.Generator()
        g.manual_seed((self.seed * 1_000_003 + self.epoch * 10_007 + index) % (2**63) if self.train else self.seed + index)
        return g

    def __getitem__(self, index: int) -> dict:
        pair = self.pairs[index]
        g = self._generator(index)
        a, q = self.views(pair.view_a), self.views(pair.view_q)
        T = relative_pose_m(a.T_m2c_mm, q.T_m2c_mm)
        idx_a, idx_q = pair_matches(a, q, T, self.data.match_radius_m, self.max_matches, g)
        if self.train:
            variants = self.data.prompt_variants
            variant = variants[int(torch.randint(len(variants), (1,), generator=g))]
        else:
            variant = self.data.val_prompt_variant
        prompt = self.prompt(pair.obj_id, variant)
        if self.train and self.data.rename > 0 and variant in NAMED_VARIANTS:  # no extra draws when off
            options = self.renamed(pair.obj_id, variant)
            if float(torch.rand(1, generator=g)) < self.data.rename and options:
                prompt = options[int(torch.randint(len(options), (1,), generator=g))]
        item: dict[str, Any] = {"pair_id": pair.pair_id, "obj_id": pair.obj_id, "prompt": prompt, "T_a2q_m": torch.from_numpy(T)}
        flips = self._draw_flips(g)
        for side, geo, idx, view, (hf, vf) in (
            ("a", a, idx_a, pair.view_a, flips[0]),
            ("q", q, idx_q, pair.view_q, flips[1]),
        ):
            item.update(self._view_item(side, geo, idx, view, prompt, hf, vf, g))
        return item

    def _draw_flips(self, g: torch.Generator) -> list[tuple[bool, bool]]:
        aug = self.augment
        if aug is None:
            return [(False, False), (False, False)]
        u = torch.rand(4, generator=g).tolist()
        fa = (u[0] < aug.hflip_p, u[1] < aug.vflip_p)
        fq = fa if aug.flip_mode == "pair" else (u[2] < aug.hflip_p, u[3] < aug.vflip_p)
        return [fa, fq]

    def _view_item(
        self, side: str, geo: ViewGeometry, idx: torch.Tensor, view: tuple, prompt: str, hflip: bool, vflip: bool, g: torch.Generator
    ) -> dict:
        from horyon.model.correspondences import flip_correspondences

        mask = torch.from_numpy(np.ascontiguousarray(geo.mask))
        depth = torch.from_numpy(np.ascontiguousarray(geo.depth_m))
        K = torch.from_numpy(geo.K.copy())
        h, w = mask.shape
        if self.features is not None:
            copies = self.features.copies if self.train else 1
            copy = int(torch.randint(copies, (1,), generator=g)) if self.train else 0
            image = self.features.image_maps(view_key(view), copy)  # dict name → (C, hs, ws)
        else:
            rgb = torch.from_numpy(np.ascontiguousarray(geo.rgb)).permute(2, 0, 1).float() / 255.0
            if self.augment is not None:
                rgb = photometric(rgb, self.augment, geo.crop_px_per_src_px, g)
            image = rgb
        idx = idx.long()
        for flip, horizontal in ((hflip, True), (vflip, False)):
            if not flip:
                continue
            mask, depth = flip_maps(mask, horizontal), flip_maps(depth, horizontal)
            K = flip_intrinsics(K, h, w, horizontal)
            idx = flip_correspondences(idx, h, w, horizontal)
            image = {k: flip_maps(v, horizontal) for k, v in image.items()} if isinstance(image, dict) else flip_maps(image, horizontal)
        out = {f"mask_{side}": mask, f"depth_{side}": depth, f"K_{side}": K, f"idx_{side}": idx, f"view_{side}": view_key(view)}
        if isinstance(image, dict):
            out[f"enc_{side}"] = image
            out[f"text_{side}"] = self.features.text(prompt)  # (L, D) features of the real tokens
        else:
            out[f"rgb_{side}"] = image
        return out


def count_matches(dataset: PairDataset, progress: bool = True) -> list[int]:
    """Unaugmented GT match count of every pair (flips do not change it)."""
    from horyon.train.progress import track

    counts = []
    for pair in track(dataset.pairs, "counting GT matches", enabled=progress):
        a, q = dataset.views(pair.view_a), dataset.views(pair.view_q)
        T = relative_pose_m(a.T_m2c_mm, q.T_m2c_mm)
        idx_a, _ = pair_matches(a, q, T, dataset.data.match_radius_m, dataset.max_matches, torch.Generator().manual_seed(0))
        counts.append(int(idx_a.numel()))
    return counts


def _pad_text(texts: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    L = max(t.shape[0] for t in texts)
    D = texts[0].shape[1]
    out = torch.zeros(len(texts), L, D, dtype=torch.float32)
    mask = torch.zeros(len(texts), L, dtype=torch.bool)
    for i, t in enumerate(texts):
        out[i, : t.shape[0]] = t.float()
        mask[i, : t.shape[0]] = True
    return out, mask


def collate_pairs(items: list[dict]) -> dict:
    """Stack per-view tensors; GT matches stay lists (one (N_i,) LongTensor per item); prompts a list."""
    batch: dict[str, Any] = {
        "pair_id": torch.tensor([it["pair_id"] for it in items]),
        "obj_id": torch.tensor([it["obj_id"] for it in items]),
        "prompt": [it["prompt"] for it in items],
        "T_a2q_m": torch.stack([it["T_a2q_m"] for it in items]),
    }
    for s in ("a", "q"):
        for k in ("mask", "depth", "K"):
            batch[f"{k}_{s}"] = torch.stack([it[f"{k}_{s}"] for it in items])
        batch[f"idx_{s}"] = [it[f"idx_{s}"] for it in items]
        batch[f"view_{s}"] = [it[f"view_{s}"] for it in items]
        if f"rgb_{s}" in items[0]:
            batch[f"rgb_{s}"] = torch.stack([it[f"rgb_{s}"] for it in items])
        else:
            names = items[0][f"enc_{s}"].keys()
            batch[f"enc_{s}"] = {n: torch.stack([it[f"enc_{s}"][n] for it in items]).float() for n in names}
            batch[f"text_{s}"], batch[f"text_mask_{s}"] = _pad_text([it[f"text_{s}"] for it in items])
    return batch
