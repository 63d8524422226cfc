"""Pose sources of an evaluation: where T_A→Q (mm) comes from for each pair (a pipeline method fed
with oracle hints, poses made elsewhere, or a sanity method), and cached access to the dataset's views."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from horyon.core.contracts import PoseMethod, ViewHint
from horyon.core.units import pose_m_to_mm
from horyon.data.base import PoseDataset
from horyon.data.pairs import Pair
from horyon.errors import HoryonInputError
from horyon.evaluate.sanity import SANITY_METHODS
from horyon.geometry.crop import box_from_mask


@dataclass
class Outcome:
    T_a2q_mm: np.ndarray | None
    reason: str = ""
    estimate: Any = None  # PoseEstimate of a real method


class Views:
    """Lazy, cached access to the images of a dataset (pairs reuse images a lot)."""

    def __init__(self, dataset: PoseDataset, cache_size: int = 32) -> None:
        self.dataset = dataset
        self.frame = lru_cache(maxsize=cache_size)(dataset.frame)
        self.mask = lru_cache(maxsize=4 * cache_size)(lambda s, i, k: dataset.mask(s, i, k, visible=True))
        self.query_depth = lru_cache(maxsize=cache_size)(self._query_depth)

    def _query_depth(self, scene: int, im: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(depth mm (H, W), K (3, 3), width) for scoring, without decoding the colour image when possible."""
        ds = self.dataset
        if hasattr(ds, "depth_mm") and hasattr(ds, "intrinsics"):
            depth = ds.depth_mm(scene, im)
            h, w = depth.shape
            return depth, ds.intrinsics(scene, im, w, h).K, w
        frame = self.frame(scene, im)
        return frame.depth_m.astype(np.float64) * 1000.0, frame.intrinsics.K, frame.width


def instance(dataset: PoseDataset, scene: int, im: int, inst: int):
    insts = dataset.instances(scene, im)
    if not 0 <= inst < len(insts):
        raise HoryonInputError(f"{dataset.root}: scene {scene} image {im} has no instance {inst}")
    return insts[inst]


class PoseSource:
    """Gives T_A→Q for a pair. ``load`` reads the inputs (dataset errors stop the run);
    ``__call__`` estimates (its exceptions fail only that pair)."""

    def load(self, pair: Pair, inst_a, inst_q, views: Views) -> Any:
        return None

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> Outcome:
        raise NotImplementedError


class SanitySource(PoseSource):
    def __init__(self, name: str) -> None:
        self.fn = SANITY_METHODS[name]

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> Outcome:
        return Outcome(self.fn(inst_a.T_m2c_mm, inst_q.T_m2c_mm))


class ExternalSource(PoseSource):
    def __init__(self, poses: dict[int, np.ndarray]) -> None:
        self.poses = poses

    def __call__(self, inputs: Any, pair: Pair, inst_a, inst_q, prompt: str | None) -> Outcome:
        T = self.poses.get(pair.pair_id)
        return Outcome(T) if T is not None else Outcome(None, "no prediction for this pair")


class MethodSource(PoseSource):
    """A :class:`~horyon.core.contracts.PoseMethod` fed with oracle hints as ``crop`` / ``mask`` ask."""

    def __init__(self, method: PoseMethod, crop: str, mask: str) -> None:
        self.method, self.crop, self.mask = method, crop, mask

    def _hint(self, views: Views, inst):
        hint = ViewHint()
        if self.crop == "oracle" or self.mask == "oracle":
            gt_mask = views.mask(inst.scene_id, inst.im_id, inst.inst)
            if self.crop == "oracle":
                box = box_from_mask(gt_mask) or inst.bbox_visib
                hint.box_xywh = None if box is None else tuple(float(v) for v in box)
            if self.mask == "oracle":
                hint.mask = gt_mask
        return hint

    def load(self, pair: Pair, inst_a, inst_q, views: Views) -> tuple:
        anchor = views.frame(pair.scene_a, pair.im_a)
        query = views.frame(pair.scene_q, pair.im_q)
        return anchor, query, self._hint(views, inst_a), self._hint(views, inst_q)

    def __call__(self, inputs: tuple, pair: Pair, inst_a, inst_q, prompt: str | None) -> Outcome:
        anchor, query, hint_a, hint_q = inputs
        est = self.method.estimate(anchor, query, prompt, hint_a, hint_q)
        if not est.success:
            return Outcome(None, est.reason or "method reported failure", est)
        for side, m, frame in (("anchor", est.mask_anchor, anchor), ("query", est.mask_query, query)):
            if m is not None and np.shape(m) != frame.depth_m.shape:
                return Outcome(None, f"predicted {side} mask has shape {np.shape(m)}, not the image's {frame.depth_m.shape}", est)
            if m is not None and not np.asarray(m).any():
                return Outcome(None, f"empty predicted {side} mask", est)
        return Outcome(pose_m_to_mm(est.T_a2q_m), "", est)


def method_source(opts: Any, out: Path, method: PoseMethod | None, pipeline: Any) -> MethodSource:
    """The source of a pipeline method: ``method`` as given, else a :class:`~horyon.pipeline.PoseEstimator`
    of the ``pipeline`` config whose text localiser keeps its boxes in OUTDIR/detections."""
    if method is None and pipeline is None:
        raise HoryonInputError(f"--method {opts.method}: unknown; expected {', '.join(SANITY_METHODS)} or a pipeline method")
    if method is None:
        from horyon.pipeline import PoseEstimator

        method = PoseEstimator(pipeline, cache_dir=str(out / "detections"))
    return MethodSource(method, opts.crop, opts.mask)
