"""``--crop self``: our own text-conditioned localiser finds the prompted object, no detector needed.

With ``proposals="depth"`` (the default) and a view whose depth shows objects on a support plane:

1. class-agnostic proposals from the depth (:mod:`horyon.localise.depth_proposals`);
2. the region scorer (:class:`~horyon.model.region_scorer.RegionScorer`, shipped as
   ``horyon-region-scorer.safetensors``) gives each proposal and "not here" a probability (with
   ``labels.weight`` > 0, after the ImageNet classifier's evidence that a proposal is what the
   prompt names is added to its logit: :mod:`horyon.localise.label_evidence`; off by default);
3. below ``min_region_confidence`` the result is "not found"; otherwise the best proposal's box.
   With both views to localise (:meth:`SelfLocaliser.localise_pair`) the two regions are chosen
   together and found or not found together (:mod:`horyon.localise.cross_view`).

Without such depth (no depth, no plane), or with ``proposals="none"``, the heat map decides.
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
from horyon.localise.cross_view import RegionFeatures
from horyon.weights import default_localiser_path, default_region_scorer_path
from horyon.core.frame import RGBDFrame

_LOADED: dict[tuple[str, float, str, str], Any] = {}
PROPOSAL_MODES = ("depth", "none")
PAIR_DECISIONS = ("pair", "view")


def _load_once(path: Path, device: str | torch.device, kind: str, load: Any) -> Any:
    """``load(path, device=device)``, once per process for each (file version, kind, device)."""
    key = (str(path.resolve()), path.stat().st_mtime, kind, str(torch.device(device)))
    if key not in _LOADED:
        _LOADED[key] = load(path, device=device)
    return _LOADED[key]


def load_region_scorer(checkpoint: str | Path, device: str | torch.device = "cpu") -> Any:
    """The region scorer of a checkpoint, loaded once per process."""
    from horyon.model.region_scorer import RegionScorer

    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise HoryonInputError(f"proposals='depth' needs a region-scorer checkpoint file; not found: {checkpoint}")
    return _load_once(path, device, "region scorer", RegionScorer.load)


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
    return _load_once(path, device, "localiser", LocaliserModel.load)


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
        for name in ("min_confidence", "relative_threshold", "min_region_confidence"):
            if not 0.0 < float(getattr(cfg, name)) < 1.0:
                raise HoryonInputError(f"{name} must be in (0, 1), got {getattr(cfg, name)}")
        if cfg.pair_min_confidence is not None and not 0.0 < float(cfg.pair_min_confidence) < 1.0:
            raise HoryonInputError(f"pair_min_confidence must be in (0, 1) or None, got {cfg.pair_min_confidence}")
        for name in ("cross_view_weight", "cross_view_embedding_weight", "cross_view_size_weight"):
            if float(getattr(cfg, name)) < 0:
                raise HoryonInputError(f"{name} must be ≥ 0, got {getattr(cfg, name)}")
        if not isinstance(cfg.pose_checked_pairs, int) or cfg.pose_checked_pairs < 1:
            raise HoryonInputError(f"pose_checked_pairs must be an integer ≥ 1, got {cfg.pose_checked_pairs!r}")
        if int(cfg.cross_view_candidates) < 1:
            raise HoryonInputError(f"cross_view_candidates must be ≥ 1, got {cfg.cross_view_candidates}")
        if cfg.pair_decision not in PAIR_DECISIONS:
            raise HoryonInputError(f"pair_decision must be one of {', '.join(PAIR_DECISIONS)}, got {cfg.pair_decision!r}")
        if cfg.proposals not in PROPOSAL_MODES:
            raise HoryonInputError(f"proposals must be one of {', '.join(PROPOSAL_MODES)}, got {cfg.proposals!r}")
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
        self.scorer = None
        if cfg.proposals == "depth":
            source = cfg.scorer or default_region_scorer_path()
            if source is None:
                raise HoryonInputError("proposals='depth' needs a region scorer (localiser.scorer=PATH): this install has none; "
                                       "or use localiser.proposals=none")
            self.scorer = load_region_scorer(source, device)
        self.min_region_confidence = float(cfg.min_region_confidence)
        self.pair_min_confidence = self.min_region_confidence if cfg.pair_min_confidence is None else float(cfg.pair_min_confidence)
        self.labels = None  # the proposal crops' classifier pass, for label evidence and cross-view features
        if self.scorer is not None and (cfg.labels.weight > 0 or cfg.cross_view_embedding_weight > 0):
            from horyon.localise.label_evidence import LabelEvidence

            self.labels = LabelEvidence(self.scorer.encoder.vision, self.scorer.sentence, cfg.labels)
        self._fingerprint = model_fingerprint(self.model) + (model_fingerprint(self.scorer) if self.scorer is not None else "")

    def cache_key(self, rgb: np.ndarray, prompt: str, depth_m: np.ndarray | None = None) -> str:
        fields = [image_digest(rgb), " ".join(prompt.split()), f"{self.min_confidence:.6g}", f"{self.relative_threshold:.6g}"]
        if self.scorer is not None:
            depth = b"" if depth_m is None else np.ascontiguousarray(depth_m, np.float32).tobytes()
            fields += [hashlib.sha1(depth).hexdigest(), f"{self.min_region_confidence:.6g}"]
            fields.append(repr(sorted(vars(self.config.labels).items())))
        fields.append(self._fingerprint)
        return hashlib.sha1("\n".join(["self-v4", *fields]).encode()).hexdigest()[:24]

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

    def scored_regions(self, frame: RGBDFrame, prompt: str) -> tuple[Any, np.ndarray, np.ndarray] | None:
        """(depth proposals, their descriptors (P, D), probabilities (P + 1,) with "not here" last),
        or None when the depth gives no proposals."""
        from horyon.localise.depth_proposals import depth_proposals, proposal_descriptors

        K = np.asarray(frame.intrinsics.K, np.float64)
        props = depth_proposals(frame.depth_m, K)
        if len(props) == 0:
            return None
        descriptors = proposal_descriptors(self.scorer, frame.rgb, frame.depth_m, K, props)
        bias = None
        if self.config.labels.weight > 0:
            bias = self.labels.region_bias(frame.rgb, props.labels, props.boxes_xywh, prompt)
        return props, descriptors, self.scorer.probabilities(descriptors, prompt, bias)

    def _region_answer(
        self, frame: RGBDFrame, prompt: str, props: Any, probs: np.ndarray, choice: int | None = None,
        pair_confidence: float | None = None, pair_threshold: float | None = None,
    ) -> Localisation:
        """The chosen (default: the most probable) proposal's box, or "not found" when no proposal
        reaches ``min_region_confidence`` (or, given, when the pair's confidence does not reach
        ``pair_threshold``, by default the same)."""
        confidence = float(probs[:-1].max())
        candidates = tuple(tuple(float(v) for v in b) for b in props.boxes_xywh)
        decisive = confidence if pair_confidence is None else pair_confidence
        bar = self.min_region_confidence if pair_confidence is None or pair_threshold is None else pair_threshold
        if decisive < bar:
            threshold = f"{decisive:.2f} < {bar:.2f}"
            reason = (f"not found (best of {len(props)} depth proposals {threshold}; not here {float(probs[-1]):.2f})"
                      if pair_confidence is None else
                      f"not found in the two views together (pair confidence {threshold}; this view's best of "
                      f"{len(props)} depth proposals {confidence:.2f})")
            return Localisation(None, score=decisive, reason=f"{frame.name}: {prompt!r} {reason}", candidates_xywh=candidates)
        k = int(np.argmax(probs[:-1])) if choice is None else int(choice)
        return Localisation(candidates[k], score=float(probs[k]), candidates_xywh=candidates)

    def localise_regions(self, frame: RGBDFrame, prompt: str) -> Localisation | None:
        """The region scorer's choice among the view's depth proposals, "not found" below
        ``min_region_confidence``, or None when the depth gives no proposals."""
        scored = self.scored_regions(frame, prompt)
        return None if scored is None else self._region_answer(frame, prompt, scored[0], scored[2])

    def localise_frame(self, frame: RGBDFrame, prompt: str) -> Localisation:
        """:meth:`localise_regions` where the depth gives proposals, else :meth:`localise` (the heat map)."""
        if self.scorer is not None:
            result = self.localise_regions(frame, prompt)
            if result is not None:
                return result
        return self.localise(frame.rgb, prompt, frame.name)

    def __call__(self, frame: RGBDFrame, prompt: str, hint: ViewHint) -> Localisation:
        """The view's own box when the caller gives one (a user's click), else :meth:`localise_frame` (cached)."""
        if hint.box_xywh is not None:
            return Localisation(tuple(float(v) for v in hint.box_xywh), score=1.0)
        key = self.cache_key(frame.rgb, prompt, frame.depth_m)
        cached = self.cache.get(key)
        if cached is not None:
            dets, reason = cached
            return Localisation(dets[0].box_xywh, dets[0].score) if dets else Localisation(None, 0.0, reason)
        result = self.localise_frame(frame, prompt)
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
            proposals=self.config.proposals,
            min_region_confidence=self.min_region_confidence,
            model=self._fingerprint,
        )
        return Localisation(dets[0].box_xywh, dets[0].score, candidates_xywh=result.candidates_xywh) if dets else result

    def _candidates(self, probs: np.ndarray) -> np.ndarray:
        """Indices of the ``cross_view_candidates`` most probable regions (``probs`` with "not here" last)."""
        return np.argsort(-np.asarray(probs[:-1]), kind="stable")[: int(self.config.cross_view_candidates)]

    def _features(self, frame: RGBDFrame, scored: tuple, regions: np.ndarray) -> RegionFeatures:
        """What the cross-view choice compares of the view's proposals ``regions``."""
        from horyon.localise.depth_proposals import region_extents_m

        props, descriptors, _ = scored
        embeddings = extents = None
        if self.labels is not None:
            boxes = [props.boxes_xywh[int(k)] for k in regions]
            embeddings = self.labels.embeddings(frame.rgb, props.labels, boxes, [int(k) + 1 for k in regions])
        if self.config.cross_view_size_weight > 0 and props.plane is not None:
            K = np.asarray(frame.intrinsics.K, np.float64)
            extents = region_extents_m(frame.depth_m, K, props.labels, len(props), props.plane)[regions]
        return RegionFeatures(descriptors[regions], embeddings, extents)

    def _reference(self, frame: RGBDFrame, box_xywh: tuple, scored: tuple | None) -> RegionFeatures:
        """:meth:`_features` of the object under a given box: the depth proposal that best fills
        the box (IoU ≥ 0.3), else the box's own pixels (then without a metric size: the box holds
        the background too)."""
        from horyon.localise.scoring import box_iou_xywh

        if scored is not None:
            ious = [box_iou_xywh(b, box_xywh) for b in scored[0].boxes_xywh]
            if max(ious) >= 0.3:
                return self._features(frame, scored, np.array([int(np.argmax(ious))]))
        x, y, w, h = (int(round(v)) for v in box_xywh)
        labels = np.zeros(frame.depth_m.shape, np.int32)
        labels[max(y, 0):max(y + h, 0), max(x, 0):max(x + w, 0)] = 1
        if not labels.any():
            raise HoryonInputError(f"{frame.name}: the given box {box_xywh} lies outside the image")
        embedding = None if self.labels is None else self.labels.embeddings(frame.rgb, labels, [tuple(box_xywh)])
        return RegionFeatures(self.scorer.descriptors(frame.rgb, labels, 1), embedding, None)

    def _similarity(self, a: RegionFeatures, q: RegionFeatures) -> np.ndarray:
        """(Ra, Rq) :func:`~horyon.localise.cross_view.region_similarity` of two sets of :meth:`_features`."""
        from horyon.localise.cross_view import region_similarity

        cfg = self.config
        weights = (cfg.cross_view_weight, cfg.cross_view_embedding_weight, cfg.cross_view_size_weight)
        return region_similarity(a, q, self.scorer.config.appearance_dim, *(float(w) for w in weights))

    def _alone(self, frame: RGBDFrame, prompt: str, hint: ViewHint, scored: tuple | None) -> Localisation:
        """One view by itself, as :meth:`__call__` decides it, from its already scored regions."""
        if hint.box_xywh is not None:
            return Localisation(tuple(float(v) for v in hint.box_xywh), score=1.0)
        if scored is None:
            return self.localise(frame.rgb, prompt, frame.name)
        return self._region_answer(frame, prompt, scored[0], scored[2])

    def localise_pair(
        self, anchor: RGBDFrame, query: RGBDFrame, prompt: str, anchor_hint: ViewHint, query_hint: ViewHint
    ) -> tuple[Localisation, Localisation]:
        """Both views at once (:mod:`horyon.localise.cross_view`): with no box, the two regions are
        chosen together among each view's ``cross_view_candidates`` most probable regions and, with
        ``pair_decision="pair"``, found or not found together; with one
        view's box (the half-known case), the other view's region is chosen with that box's
        appearance as reference and, with ``pair_decision="pair"``, found by the same pair rule with
        the given box at probability 1 (sqrt(p) ≥ the threshold). Without region scoring, or
        without proposals in a view, each view is localised alone."""
        return self.pair_candidates(anchor, query, prompt, anchor_hint, query_hint, 1)[0]

    def pair_candidates(
        self, anchor: RGBDFrame, query: RGBDFrame, prompt: str, anchor_hint: ViewHint, query_hint: ViewHint,
        k: int | None = None,
    ) -> list[tuple[Localisation, Localisation]]:
        """:meth:`localise_pair`'s answer first, then, where both views' regions are chosen
        together, the next best region pairs by the same pair score whose two views the pair rule
        also finds: at most ``k`` (None: ``pose_checked_pairs``) in all. The pose stage can judge
        them by their depth (``pose_checked_pairs``)."""
        from horyon.localise.cross_view import pair_confidence, ranked_pairs, reference_choice

        k = int(self.config.pose_checked_pairs if k is None else k)
        frames, hints = (anchor, query), (anchor_hint, query_hint)
        cfg = self.config
        similar = (cfg.cross_view_weight > 0 or cfg.cross_view_size_weight > 0
                   or (self.labels is not None and cfg.cross_view_embedding_weight > 0))
        if self.scorer is None or not similar or all(h.box_xywh is not None for h in hints):
            return [(self(anchor, prompt, anchor_hint), self(query, prompt, query_hint))]
        scored = [self.scored_regions(f, prompt) for f in frames]
        given = [h.box_xywh is not None for h in hints]
        if any(given) and scored[1 - given.index(True)] is not None:
            known = given.index(True)
            u = 1 - known
            props, _, probs = scored[u]
            cand = self._candidates(probs)
            similarity = self._similarity(self._reference(frames[known], hints[known].box_xywh, scored[known]),
                                          self._features(frames[u], scored[u], cand))
            j = int(cand[reference_choice(probs[:-1][cand], similarity[0], 1.0)])
            out = [self._alone(frames[known], prompt, hints[known], scored[known])] * 2
            given_box = pair_confidence(np.ones(1), probs, 0, j) if cfg.pair_decision == "pair" else None  # the user's box: p = 1
            out[u] = self._region_answer(frames[u], prompt, props, probs, j, given_box)
            return [(out[0], out[1])]
        if any(given) or scored[0] is None or scored[1] is None:  # each view alone, from what is computed
            return [tuple(self._alone(f, prompt, h, sc) for f, h, sc in zip(frames, hints, scored))]
        (props_a, _, p_a), (props_q, _, p_q) = scored
        ca, cq = self._candidates(p_a), self._candidates(p_q)
        similarity = self._similarity(self._features(anchor, scored[0], ca), self._features(query, scored[1], cq))
        bar = self.pair_min_confidence
        out = []
        for a, b in ranked_pairs(p_a[:-1][ca], p_q[:-1][cq], similarity, 1.0, k if cfg.pair_decision == "pair" else 1):
            i, j = int(ca[a]), int(cq[b])
            both = pair_confidence(p_a, p_q, i, j) if cfg.pair_decision == "pair" else None
            views = (self._region_answer(anchor, prompt, props_a, p_a, i, both, bar),
                     self._region_answer(query, prompt, props_q, p_q, j, both, bar))
            if not out or all(v.box_xywh is not None for v in views):
                out.append(views)
            if out[0][0].box_xywh is None:  # the chosen pair decides "not found" for all
                break
        return out
