"""Box quality of a localiser on a BOP dataset: one record per (instance, prompt), and their summary.

For every annotated instance with visible fraction ≥ ``min_visib`` of up to ``frames`` images per
scene (evenly spaced), the localiser gets the full frame and a prompt; its box is compared with
the box of the instance's ``mask_visib``. A record says whether a box came back, its IoU (0 when
none) and the seconds it took. With ``absent=True`` the prompt is one of an object that is not
in the image (from the same prompt table), and the right answer is no box.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from horyon.errors import HoryonInputError
from horyon.geometry.crop import box_from_mask

if TYPE_CHECKING:
    from horyon.core.contracts import Localisation


@dataclass
class LocalisationRecord:
    scene_id: int
    im_id: int
    obj_id: int
    prompt: str
    iou: float  # 0 when no box came back
    returned: bool  # a box came back
    score: float
    seconds: float
    best_candidate_iou: float | None = None  # the best IoU among the boxes it chose from; None: none shown


def box_iou_xywh(a: tuple, b: tuple) -> float:
    """IoU of two (x, y, w, h) boxes in pixels."""
    iw = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return float(inter / union) if union > 0 else 0.0


def best_candidate_iou(result: Localisation, gt_box: tuple) -> float | None:
    """The best IoU with ``gt_box`` among the boxes ``result`` chose from, or None when it shows
    none: how well the localiser could have done with the right choice."""
    candidates = result.candidates_xywh
    return max(box_iou_xywh(c, gt_box) for c in candidates) if candidates else None


def _candidates_right(records: list[LocalisationRecord], iou_threshold: float) -> np.ndarray | None:
    """Per record, whether a candidate box reaches the threshold (none shown counts as no), or None
    when no record shows candidates."""
    best = [r.best_candidate_iou for r in records]
    if all(b is None for b in best):
        return None
    return np.array([b is not None and b >= iou_threshold for b in best])


def evenly_spaced(ids: list[int], frames: int | None) -> list[int]:
    """At most ``frames`` of ``ids``, evenly spaced (all when None)."""
    if frames is None or frames >= len(ids):
        return list(ids)
    step = max(1, len(ids) // max(1, frames))
    return list(ids[::step][:frames])


def _absent_object(object_ids: np.ndarray, shown: list[int], rng: np.random.Generator) -> int | None:
    """A random one of ``object_ids`` that is not in ``shown`` (None when every object is shown)."""
    others = object_ids[~np.isin(object_ids, shown)]
    return int(others[rng.integers(others.size)]) if others.size else None


def score_localiser(
    localiser: Callable, ds: Any, prompt_for: Callable[[int], str], frames: int | None = None,
    min_visib: float = 0.5, absent: bool = False, seed: int = 0,
) -> list[LocalisationRecord]:
    """Records of ``localiser(frame, prompt, ViewHint())`` over ``ds`` (see the module doc).

    ``prompt_for(obj_id)`` gives the prompt of an object; with ``absent`` each instance is asked
    for a random object of the dataset that the image does not show (drawn from ``seed``).
    """
    from horyon.data.pairs import visible_fraction
    from horyon.core.contracts import ViewHint

    rng = np.random.default_rng(seed)
    object_ids = np.array(sorted(ds.object_ids()))
    out = []
    for scene in ds.scene_ids():
        for im in evenly_spaced(ds.image_ids(scene), frames):
            frame = None
            instances = ds.instances(scene, im)
            for inst in instances:
                if visible_fraction(ds, inst) < min_visib:
                    continue
                gt_box = box_from_mask(ds.mask(scene, im, inst.inst))
                if gt_box is None:
                    continue
                obj = _absent_object(object_ids, [i.obj_id for i in instances], rng) if absent else int(inst.obj_id)
                if obj is None:
                    continue
                frame = frame if frame is not None else ds.frame(scene, im)
                prompt = prompt_for(obj)
                t0 = time.perf_counter()
                res = localiser(frame, prompt, ViewHint())
                seconds = time.perf_counter() - t0
                returned = res.box_xywh is not None
                iou = box_iou_xywh(res.box_xywh, gt_box) if returned and not absent else 0.0
                out.append(LocalisationRecord(int(scene), int(im), int(inst.obj_id), prompt, iou, returned,
                                              float(res.score or 0.0), seconds,
                                              None if absent else best_candidate_iou(res, gt_box)))
    return out


def summarise(records: list[LocalisationRecord], iou_threshold: float = 0.5) -> dict[str, float]:
    """{"instances", "recall", "mean_iou", "no_box", "box_elsewhere", "median_s"} of ``records``;
    ``box_elsewhere``: a box came back with IoU below the threshold. With candidate boxes shown
    (:func:`best_candidate_iou`) also "candidate_recall": the share of records with a candidate
    box that reaches the threshold (a record without candidates counts as none), the recall a
    perfect choice among them would give."""
    if not records:
        return {"instances": 0}
    iou = np.array([r.iou for r in records])
    returned = np.array([r.returned for r in records])
    hit = iou >= iou_threshold
    out = {
        "instances": len(records),
        "recall": float(hit.mean()),
        "mean_iou": float(iou.mean()),
        "no_box": float((~returned).mean()),
        "box_elsewhere": float((returned & ~hit).mean()),
        "median_s": float(np.median([r.seconds for r in records])),
    }
    right = _candidates_right(records, iou_threshold)
    if right is not None:
        out["candidate_recall"] = float(right.mean())
    return out


def per_object(records: list[LocalisationRecord], iou_threshold: float = 0.5) -> dict[int, dict[str, float]]:
    """:func:`summarise` per object id."""
    objs = sorted({r.obj_id for r in records})
    return {o: summarise([r for r in records if r.obj_id == o], iou_threshold) for o in objs}


def records_to_json(records: list[LocalisationRecord]) -> list[dict]:
    return [asdict(r) for r in records]


def score_pairs(
    localiser: Callable, ds: Any, pairs: list[Any], prompt_for: Callable[[int], str], given_anchor: bool = False,
    absent: bool = False, seed: int = 0,
) -> list[LocalisationRecord]:
    """Records of localising both views of each pair together, as the pipeline does
    (``localiser.localise_pair`` when it has one, else each view alone).

    ``given_anchor``: the anchor's box (of its ``mask_visib``) is given and only the query is
    recorded (the half-known case); otherwise both views are recorded. ``absent``: each pair is
    asked for a random object of the dataset that neither view shows (drawn from ``seed``; a pair
    whose views show every object is left out), so "no box" is the right answer. ``seconds`` is
    the pair's time, split evenly over the views asked."""
    from horyon.core.contracts import ViewHint

    if absent and given_anchor:
        raise HoryonInputError("absent with given_anchor (--absent with --given-anchor-box): the given anchor box "
                               "would show the object; score absent pairs without it")
    rng = np.random.default_rng(seed)
    object_ids = np.array(sorted(ds.object_ids()))
    out = []
    for pair in pairs:
        views = ((pair.scene_a, pair.im_a, pair.inst_a), (pair.scene_q, pair.im_q, pair.inst_q))
        obj = (_absent_object(object_ids, [i.obj_id for s, im, _ in views for i in ds.instances(s, im)], rng)
               if absent else int(pair.obj_id))
        if obj is None:
            continue
        frames = [ds.frame(s, im) for s, im, _ in views]
        gt = [box_from_mask(ds.mask(s, im, inst)) for s, im, inst in views]
        if any(b is None for b in gt):
            continue
        hints = (ViewHint(box_xywh=tuple(float(v) for v in gt[0])) if given_anchor else ViewHint(), ViewHint())
        prompt = prompt_for(obj)
        t0 = time.perf_counter()
        pair_fn = getattr(localiser, "localise_pair", None)
        if pair_fn is not None:
            results = pair_fn(frames[0], frames[1], prompt, *hints)
        else:
            results = tuple(localiser(f, prompt, h) for f, h in zip(frames, hints))
        asked = [1] if given_anchor else [0, 1]
        seconds = (time.perf_counter() - t0) / len(asked)
        for k in asked:
            (s, im, _), res = views[k], results[k]
            returned = res.box_xywh is not None
            out.append(LocalisationRecord(int(s), int(im), int(pair.obj_id), prompt,
                                          box_iou_xywh(res.box_xywh, gt[k]) if returned and not absent else 0.0,
                                          returned, float(res.score or 0.0), seconds,
                                          None if absent else best_candidate_iou(res, gt[k])))
    return out


def summarise_pairs(records: list[LocalisationRecord], iou_threshold: float = 0.5) -> dict[str, float]:
    """{"pairs", "both_found", "both_returned", "none_returned"} of :func:`score_pairs` records of
    both views (anchor, query, anchor, ...): the share of pairs whose two boxes both have IoU ≥ the
    threshold (a pair the pose stage can use), whose two views both returned a box, and whose
    views returned none (the right answer for absent-object prompts). With
    candidate boxes shown also "both_candidates_right": the share of pairs with a right candidate
    in both views (as :func:`summarise`'s ``candidate_recall``)."""
    if len(records) % 2:
        raise ValueError("summarise_pairs needs the records of both views of each pair")
    hit = np.array([r.iou >= iou_threshold for r in records]).reshape(-1, 2)
    returned = np.array([r.returned for r in records]).reshape(-1, 2)
    out = {"pairs": int(hit.shape[0]), "both_found": float(hit.all(1).mean()) if hit.size else 0.0,
           "both_returned": float(returned.all(1).mean()) if returned.size else 0.0,
           "none_returned": float((~returned).all(1).mean()) if returned.size else 0.0}
    right = _candidates_right(records, iou_threshold)
    if right is not None:
        out["both_candidates_right"] = float(right.reshape(-1, 2).all(1).mean())
    return out

