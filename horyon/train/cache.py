"""On-disk cache of the frozen encoders' outputs, so a CPU epoch costs only fusion + decoder.

Layout of ``DIR``::

    meta.json              what the cache was built for (encoder config, crop, jitter, dataset); checked on reuse
    index.json             view key → shard file; rewritten atomically after each finished shard
    shards/NNNNN.safetensors   per view: ``{key}/c{copy}/{map}`` float16 image maps (copy 0 unjittered,
                           copies 1.. colour-jittered and, when set, under a camera look, blurred and noised), ``{key}/mask|depth_m|K|T_m2c_mm|obj_id`` geometry
    text.safetensors + text.json   token features (L_real, D) float32 per prompt string

Colour jitter and degradation cannot be applied to cached features, hence the ``copies`` pre-jittered versions per view.
Flips can: mirroring every cached map (and the mask, depth, K and matches, as :mod:`horyon.train.data`
does) is an exact mirror of the head's input. It is not bit-identical to encoding a mirrored image (CNN
filters are not mirror-symmetric), but it is a consistent mirrored sample, which is what the
augmentation needs. Building is resumable: finished shards are skipped on the next run.
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text
from horyon.train.augment import photometric
from horyon.train.config import AugmentConfig, CacheConfig
from horyon.train.data import ViewGeometry, ViewLoader, view_key
from horyon.train.progress import track

MAP_NAMES = ("fusion", "s8", "s4", "s2")
FORMAT = 1


def cache_fingerprint(model_config: dict, crop_margin: float, cache: CacheConfig, augment: AugmentConfig, dataset: str, seed: int) -> dict:
    """Everything the cached tensors depend on; a cache is reused only when this matches."""
    encoder_keys = ("family", "crop_size", "use_xfeat_skip", "max_text_tokens", "gdino_name_or_path", "gdino_config")
    fp = {
        "format": FORMAT,
        "encoder": {k: model_config.get(k) for k in encoder_keys},
        "crop_margin": float(crop_margin),
        "copies": int(cache.copies),
        "jitter": [augment.brightness, augment.contrast, augment.saturation, augment.hue],
        "dataset": dataset,
        "seed": int(seed),
    }
    if augment.degrades:  # absent when off: older caches stay valid
        fp["degrade"] = [augment.blur_sigma_px, augment.noise_std]
    if augment.camera_look > 0:
        fp["camera_look"] = augment.camera_look
    return fp


def _atomic_save(tensors: dict[str, torch.Tensor], path: Path) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


class EncoderCache:
    """Read side of a built cache. ``views`` (a callable view → :class:`ViewGeometry`) replaces the dataset."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        meta_path, index_path = self.root / "meta.json", self.root / "index.json"
        if not meta_path.is_file() or not index_path.is_file():
            raise HoryonInputError(f"encoder cache {self.root}: missing meta.json/index.json (build it first)")
        self.meta = json.loads(meta_path.read_text())
        self.index: dict[str, str] = json.loads(index_path.read_text())
        self.copies = int(self.meta["copies"])
        text_names = self.root / "text.json"
        self._text_ids: dict[str, int] = (
            {p: i for i, p in enumerate(json.loads(text_names.read_text()))} if text_names.is_file() else {}
        )
        self._handles: dict[str, Any] = {}
        self._text: dict[str, torch.Tensor] | None = None

    def _shard(self, key: str):
        name = self.index.get(key)
        if name is None:
            raise HoryonInputError(f"encoder cache {self.root}: view {key} is not cached (rebuild the cache)")
        handle = self._handles.get(name)
        if handle is None:
            handle = self._handles[name] = safe_open(str(self.root / "shards" / name), framework="pt")
        return handle

    def image_maps(self, key: str, copy: int) -> dict[str, torch.Tensor]:
        """Cached maps of view ``key``, copy ``copy``: name → (C, h_s, w_s) float16."""
        h = self._shard(key)
        return {n: h.get_tensor(f"{key}/c{copy}/{n}") for n in MAP_NAMES}

    def text(self, prompt: str) -> torch.Tensor:
        """(L_real, D) float32 token features of ``prompt`` (padding removed)."""
        if self._text is None:
            from safetensors.torch import load_file

            path = self.root / "text.safetensors"
            self._text = load_file(str(path)) if path.is_file() else {}
        i = self._text_ids.get(prompt)
        if i is None:
            raise HoryonInputError(f"encoder cache {self.root}: prompt {prompt!r} is not cached (rebuild the cache)")
        return self._text[f"t{i}"]

    def views(self, view: tuple[int, int, int]) -> ViewGeometry:
        """Cached geometry of a (scene, image, instance) view (``rgb`` is None)."""
        key = view_key(view)
        h = self._shard(key)
        return ViewGeometry(
            rgb=None,
            mask=h.get_tensor(f"{key}/mask").numpy().astype(bool),
            depth_m=h.get_tensor(f"{key}/depth_m").numpy(),
            K=h.get_tensor(f"{key}/K").numpy(),
            T_m2c_mm=h.get_tensor(f"{key}/T_m2c_mm").numpy(),
            obj_id=int(h.get_tensor(f"{key}/obj_id").item()),
        )

    def __getstate__(self) -> dict:  # safetensors handles do not pickle (DataLoader workers): reopen lazily
        state = dict(self.__dict__)
        state["_handles"] = {}
        return state


@torch.no_grad()
def _encode_text(model: Any, prompts: list[str], device: torch.device) -> list[torch.Tensor]:
    encoder = model.encoder
    text_encoder = getattr(encoder, "text_encoder", None)
    if text_encoder is not None:
        text, mask = text_encoder(prompts)
    else:  # generic path: the image branch is independent of the prompt, so a tiny blank image suffices
        blank = torch.zeros(len(prompts), 3, 32, 32, device=device)
        out = model.encode(blank, prompts)
        text, mask = out.text, out.text_mask
    return [text[i][mask[i]].float().cpu() for i in range(len(prompts))]


@torch.no_grad()
def build_cache(
    model: Any,
    loader: ViewLoader,
    views: list[tuple[int, int, int]],
    prompts: list[str],
    root: str | Path,
    cache: CacheConfig,
    augment: AugmentConfig,
    fingerprint: dict,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> EncoderCache:
    """Encode every view (``cache.copies`` versions) and prompt; resume where a previous run stopped.

    ``model`` is a :class:`horyon.model.horyon.HoryonModel` (only its frozen encoder runs).
    """
    root = Path(root)
    (root / "shards").mkdir(parents=True, exist_ok=True)
    meta_path, index_path = root / "meta.json", root / "index.json"
    if meta_path.is_file():
        old = json.loads(meta_path.read_text())
        if old != fingerprint:
            raise HoryonInputError(
                f"encoder cache {root} was built for other settings ({_diff(old, fingerprint)}); "
                "use another cache.dir or delete it"
            )
    else:
        atomic_write_text(meta_path, json.dumps(fingerprint, indent=1))
    index: dict[str, str] = json.loads(index_path.read_text()) if index_path.is_file() else {}
    device = torch.device(device)
    model.encoder.to(device).eval()

    todo = sorted({tuple(int(x) for x in v) for v in views if view_key(v) not in index})
    n = max(1, int(cache.views_per_shard))
    chunks = [todo[i : i + n] for i in range(0, len(todo), n)]
    first = len({*index.values()})
    for c, chunk in enumerate(track(chunks, f"encoder cache ({len(todo)} views left)", enabled=progress)):
        tensors = _encode_chunk(model, loader, chunk, cache, augment, seed, device)
        name = f"{first + c:05d}.safetensors"
        _atomic_save(tensors, root / "shards" / name)
        index.update({view_key(v): name for v in chunk})
        atomic_write_text(index_path, json.dumps(index))

    _update_text(model, sorted(set(prompts)), root, device, cache.batch_size)
    return EncoderCache(root)


def _encode_chunk(
    model: Any, loader: ViewLoader, chunk: list, cache: CacheConfig, augment: AugmentConfig, seed: int, device: torch.device
) -> dict[str, torch.Tensor]:
    geos = [loader(v) for v in chunk]
    keys = [view_key(v) for v in chunk]
    out: dict[str, torch.Tensor] = {}
    for key, geo in zip(keys, geos):
        out[f"{key}/mask"] = torch.from_numpy(geo.mask.astype(np.uint8))
        out[f"{key}/depth_m"] = torch.from_numpy(np.ascontiguousarray(geo.depth_m, dtype=np.float32))
        out[f"{key}/K"] = torch.from_numpy(np.ascontiguousarray(geo.K, dtype=np.float64))
        out[f"{key}/T_m2c_mm"] = torch.from_numpy(np.ascontiguousarray(geo.T_m2c_mm, dtype=np.float64))
        out[f"{key}/obj_id"] = torch.tensor([geo.obj_id], dtype=torch.int64)
    images = []
    for key, geo in zip(keys, geos):
        rgb = torch.from_numpy(np.ascontiguousarray(geo.rgb)).permute(2, 0, 1).float() / 255.0
        for copy in range(cache.copies):
            if copy == 0:
                images.append((key, copy, rgb))
                continue
            g = torch.Generator().manual_seed(seed * 7919 + zlib.crc32(key.encode()) * 31 + copy)
            images.append((key, copy, photometric(rgb, augment, geo.crop_px_per_src_px, g)))
    bs = max(1, int(cache.batch_size))
    for i in range(0, len(images), bs):
        part = images[i : i + bs]
        batch = torch.stack([im for _, _, im in part]).to(device)
        enc = model.encode(batch, ["object"] * len(part))
        maps = [enc.fusion_map, *enc.skips]
        for j, (key, copy, _) in enumerate(part):
            for name, m in zip(MAP_NAMES, maps):
                out[f"{key}/c{copy}/{name}"] = m[j].to(torch.float16).cpu()
    return out


def _update_text(model: Any, prompts: list[str], root: Path, device: torch.device, batch_size: int) -> None:
    from safetensors.torch import load_file

    names_path, tensors_path = root / "text.json", root / "text.safetensors"
    names: list[str] = json.loads(names_path.read_text()) if names_path.is_file() else []
    tensors = load_file(str(tensors_path)) if tensors_path.is_file() and names else {}
    missing = [p for p in prompts if p not in set(names)]
    if not missing:
        return
    for i in range(0, len(missing), max(1, batch_size)):
        part = missing[i : i + batch_size]
        for p, t in zip(part, _encode_text(model, part, device)):
            tensors[f"t{len(names)}"] = t
            names.append(p)
    _atomic_save(tensors, tensors_path)
    atomic_write_text(names_path, json.dumps(names))


def _diff(old: dict, new: dict) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return ", ".join(f"{k}: {old.get(k)!r} vs {new.get(k)!r}" for k in keys)
