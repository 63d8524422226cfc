"""``--crop gdino``: the GroundingDINO open-vocabulary detector finds the prompt's box.

Boxes are in full-image continuous pixels (pixel ``u`` covers ``[u, u+1)``, see
:mod:`horyon.core.frame`): GroundingDINO predicts boxes normalised to the image it saw, so scaling
by the original ``(W, H)`` undoes the processor's resize exactly. A box counts when its score
(max token probability) is > ``box_threshold`` and at least one word token of the prompt has
probability > ``text_threshold`` (GroundingDINO's phrase rule; special tokens and '.' do not
count). Detections are cached per (image content, prompt, thresholds, detector), in memory and,
with ``cache_dir``, as one JSON file per key (an evaluation OUTDIR keeps its detections).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from horyon.errors import HoryonInputError
from horyon.io.images import atomic_write_text
from horyon.core.config import with_overrides
from horyon.localise.config import GdinoConfig
from horyon.weights.gdino import GroundingDino, load_grounding_dino
from horyon.model.encoders.gdino import normalise_prompt
from horyon.core.contracts import ViewHint
from horyon.core.contracts import Localisation
from horyon.core.frame import RGBDFrame

CACHE_VERSION = 1


@dataclass(frozen=True)
class Detection:
    """One scored box: ``box_xyxy`` (x0, y0, x1, y1) full-image continuous pixels, clipped to the image."""

    box_xyxy: tuple[float, float, float, float]
    score: float
    label: str

    @property
    def box_xywh(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.box_xyxy
        return (x0, y0, x1 - x0, y1 - y0)


def boxes_to_full_image(pred_boxes_cxcywh: torch.Tensor, image_wh: tuple[int, int]) -> torch.Tensor:
    """(Q, 4) normalised (cx, cy, w, h) → (Q, 4) (x0, y0, x1, y1) full-image pixels, clipped to the image."""
    W, H = float(image_wh[0]), float(image_wh[1])
    cx, cy, w, h = pred_boxes_cxcywh.double().unbind(-1)
    xyxy = torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=-1)
    xyxy = xyxy * xyxy.new_tensor([W, H, W, H])
    return torch.stack(
        [xyxy[:, 0].clamp(0, W), xyxy[:, 1].clamp(0, H), xyxy[:, 2].clamp(0, W), xyxy[:, 3].clamp(0, H)], dim=-1
    )


def select_detections(
    logits: torch.Tensor,
    pred_boxes: torch.Tensor,
    input_ids: torch.Tensor,
    image_wh: tuple[int, int],
    box_threshold: float,
    text_threshold: float,
    word_token: torch.Tensor,
    decode,
) -> list[Detection]:
    """GroundingDINO post-processing for one image, best first.

    ``logits`` (Q, T_max) token logits, ``pred_boxes`` (Q, 4) normalised cxcywh, ``input_ids``
    (T,) the prompt's tokens, ``word_token`` (T,) bool marks tokens that name something,
    ``decode(ids) -> str`` the tokenizer's decoder.
    """
    n_text = min(int(input_ids.shape[0]), int(logits.shape[-1]))
    probs = torch.sigmoid(logits.float())
    scores = probs.max(dim=-1).values
    word = word_token[:n_text]
    word_probs = probs[:, :n_text][:, word]
    named = (word_probs > text_threshold).any(dim=-1)  # False for every box when the prompt has no word
    boxes = boxes_to_full_image(pred_boxes, image_wh)
    keep = (scores > box_threshold) & named & (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    word_ids = input_ids[:n_text][word]
    out = []
    for q in torch.nonzero(keep).flatten().tolist():
        label = decode(word_ids[word_probs[q] > text_threshold].tolist()).strip()
        out.append(Detection(tuple(float(v) for v in boxes[q].tolist()), float(scores[q]), label))
    return sorted(out, key=lambda d: -d.score)


def image_digest(rgb: np.ndarray) -> str:
    """Content hash of an image (shape, dtype and pixels)."""
    h = hashlib.sha1(f"{rgb.shape}|{rgb.dtype}".encode())
    h.update(np.ascontiguousarray(rgb).tobytes())
    return h.hexdigest()


class DetectionCache:
    """Detections per key: in memory and, with ``directory``, one JSON file per key (atomic writes).

    A file that is damaged, of another format version or of another key is ignored (recomputed and
    rewritten), never trusted.
    """

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory) if directory is not None else None
        self._memory: dict[str, tuple[list[Detection], str]] = {}

    def path(self, key: str) -> Path | None:
        return self.directory / f"{key}.json" if self.directory is not None else None

    def get(self, key: str) -> tuple[list[Detection], str] | None:
        """(detections best first, reason) stored under ``key``, or None."""
        if key in self._memory:
            return self._memory[key]
        path = self.path(key)
        if path is None or not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
            if data.get("version") != CACHE_VERSION or data.get("key") != key:
                return None
            dets = [
                Detection(tuple(float(v) for v in d["box_xyxy"]), float(d["score"]), str(d["label"]))
                for d in data["detections"]
            ]
            entry = (dets, str(data.get("reason", "")))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError):
            return None
        self._memory[key] = entry
        return entry

    def put(self, key: str, detections: list[Detection], reason: str = "", **fields) -> None:
        """Store ``detections`` (and ``fields``: what produced them, for people reading the file)."""
        self._memory[key] = (detections, reason)
        path = self.path(key)
        if path is None:
            return
        record = {"version": CACHE_VERSION, "key": key, **fields, "reason": reason}
        record["detections"] = [asdict(d) for d in detections]
        atomic_write_text(path, json.dumps(record, indent=1))


class GroundingDinoLocaliser:
    """GroundingDINO localiser (``--crop gdino --detector PATH_OR_ID``); options in
    :class:`~horyon.localise.config.GdinoConfig` (``config`` and/or keyword overrides).

    ``loaded``: an already loaded :class:`~horyon.weights.gdino.GroundingDino`, else the config's
    ``detector`` (a local folder or hub id, loaded once per process and shared with the ``gdino``
    encoder family when it names the same source). ``cache_dir``: where detections are kept as
    JSON, one file per (image, prompt, thresholds, detector).
    """

    name = "gdino"
    crop_margin: float | None = None  # the pipeline's margin

    def __init__(
        self,
        config: GdinoConfig | None = None,
        loaded: GroundingDino | None = None,
        device: str | torch.device = "cpu",
        cache_dir: str | Path | None = None,
        **overrides: Any,
    ) -> None:
        self.config = cfg = with_overrides(config or GdinoConfig(), overrides, "gdino localiser")
        for what in ("box_threshold", "text_threshold"):
            if not 0.0 <= float(getattr(cfg, what)) < 1.0:
                raise HoryonInputError(f"{what} must be in [0, 1), got {getattr(cfg, what)}")
        self.box_threshold = float(cfg.box_threshold)
        self.text_threshold = float(cfg.text_threshold)
        self.loaded = loaded if loaded is not None else load_grounding_dino(cfg.detector)
        self.device = torch.device(device)
        self.loaded.detector.to(self.device)
        self.cache = DetectionCache(cache_dir)
        tokenizer = self.loaded.processor.tokenizer
        special = {tokenizer.cls_token_id, tokenizer.sep_token_id, tokenizer.pad_token_id}
        special |= set(tokenizer.convert_tokens_to_ids([".", "?"]))
        self._special_ids = torch.tensor(sorted(i for i in special if i is not None))

    def cache_key(self, rgb: np.ndarray, prompt: str) -> str:
        """The detections' identity: image content, normalised prompt, thresholds, detector."""
        fields = [image_digest(rgb), normalise_prompt(prompt), f"{self.box_threshold:.6g}", f"{self.text_threshold:.6g}"]
        fields.append(self.loaded.source)
        return hashlib.sha1("\n".join(fields).encode()).hexdigest()[:24]

    @torch.no_grad()
    def _run(self, rgb: np.ndarray, prompt: str) -> list[Detection]:
        processor = self.loaded.processor
        inputs = processor(images=rgb, text=normalise_prompt(prompt), return_tensors="pt")
        device = next(self.loaded.detector.parameters()).device  # follows a shared model that moved
        inputs = {k: v.to(device) for k, v in inputs.items()}
        out = self.loaded.detector(**inputs)
        input_ids = inputs["input_ids"][0].cpu()
        word = ~torch.isin(input_ids, self._special_ids)
        return select_detections(
            out.logits[0].cpu(),
            out.pred_boxes[0].cpu(),
            input_ids,
            (rgb.shape[1], rgb.shape[0]),
            self.box_threshold,
            self.text_threshold,
            word,
            processor.tokenizer.decode,
        )

    def detect(self, rgb: np.ndarray, prompt: str, image_name: str = "") -> list[Detection]:
        """All boxes above the thresholds for ``prompt`` in ``rgb`` (H, W, 3) uint8, best first."""
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise HoryonInputError(f"{image_name or 'image'}: expected an (H, W, 3) uint8 RGB array")
        key = self.cache_key(rgb, prompt)
        cached = self.cache.get(key)
        if cached is not None:
            return cached[0]
        dets = self._run(rgb, prompt)
        self.cache.put(
            key,
            dets,
            localiser=self.name,
            image=image_name,
            image_sha1=image_digest(rgb),
            image_wh=[int(rgb.shape[1]), int(rgb.shape[0])],
            prompt=normalise_prompt(prompt),
            box_threshold=self.box_threshold,
            text_threshold=self.text_threshold,
            detector=self.loaded.source,
        )
        return dets

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation:
        dets = self.detect(frame.rgb, prompt, image_name=frame.name)
        if not dets:
            return Localisation(
                None,
                score=0.0,
                reason=(
                    f"{frame.name}: no box above threshold (box {self.box_threshold}, text {self.text_threshold}) "
                    f"from GroundingDINO for prompt {normalise_prompt(prompt)!r}"
                ),
            )
        best = dets[0]
        return Localisation(best.box_xywh, score=best.score)
