"""The pose estimator: localise → crop → correspond → mask filter → lift → register → refine.

Every stage is looked up by name (:mod:`horyon.pipeline.registry`) from the typed
:class:`~horyon.pipeline.config.PipelineConfig`; nothing here is specific to a baseline or to the
Horyon model. :class:`PoseEstimator` is the object, :func:`estimate_pose` its functional form.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from typing import Any, Iterator

import numpy as np

from horyon.core.contracts import Correspondences, CropView, Localisation, Localiser, PoseEstimate, ViewHint
from horyon.errors import HoryonInputError
from horyon.geometry.camera import backproject_depth_map
from horyon.geometry.crop import SquareCrop, box_from_mask, square_crop_from_box
from horyon.geometry.pose import invert_pose
from horyon.pipeline.config import DEFAULT_CROP_SIZE_PX, PipelineConfig
from horyon.pipeline.lift import (
    crop_mask_to_full, crop_uv_to_full_pixels, in_mask, lift_pixel_matches, match_subsets, object_extent_m,
)
from horyon.pipeline.registry import AUTO, make_correspondences, make_localiser
from horyon.core.frame import RGBDFrame

STAGES = ("localise", "crop", "correspond", "lift", "register", "refine")

Box = tuple[float, float, float, float]


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0


def auto_crop(anchor_hint: ViewHint, query_hint: ViewHint) -> str:
    """The crop mode ``auto`` picks: ``"box"`` when both views have a box or a mask, else ``"self"``
    (the offline localiser finds the prompted object from the text)."""
    known = [h.box_xywh is not None or h.mask is not None for h in (anchor_hint, query_hint)]
    return "box" if all(known) else "self"


def auto_mask(anchor_hint: ViewHint, query_hint: ViewHint) -> str:
    """The mask mode ``auto`` picks: ``"oracle"`` (filter by the given masks) when a view has one, else ``"none"``."""
    return "oracle" if anchor_hint.mask is not None or query_hint.mask is not None else "none"


class PoseEstimator:
    """A :class:`~horyon.core.contracts.PoseMethod` assembled from the stages ``config`` names.

    Args:
        config: which stages run and their options (default: :class:`PipelineConfig`'s).
        localiser / correspondences: ready-made stage objects, used instead of the config's names
            (tests, or callers that share one loaded model between estimators).
        cache_dir: where text-driven localisers keep their boxes (None: in memory only).
    """

    def __init__(
        self,
        config: PipelineConfig | None = None,
        localiser: Localiser | None = None,
        correspondences: Correspondences | None = None,
        cache_dir: str | None = None,
    ) -> None:
        self.config = config = config or PipelineConfig()
        self._localisers: dict[str, Any] = {}
        if localiser is not None:
            self._localisers[config.localiser.method] = localiser
        self.cache_dir = cache_dir
        corr = config.correspondences
        self.correspondences = correspondences or make_correspondences(corr.method, corr.options, device=config.device)
        if config.mask == "predicted" and not getattr(self.correspondences, "predicts_masks", False):
            raise HoryonInputError(
                f"mask mode 'predicted' needs a method that predicts masks; {corr.method!r} does not "
                "(use mask 'oracle' with given masks, or 'none')"
            )
        native = getattr(self.correspondences, "crop_size_px", None) or getattr(self.correspondences, "crop_size", None)
        self.crop_size_px = int(config.crop.size_px or native or DEFAULT_CROP_SIZE_PX)
        self.name = corr.method

    def localiser(self, name: str) -> Localiser:
        """The localiser of crop mode ``name``, built on first use (bad hints are refused before a model loads)."""
        if name not in self._localisers:
            loc = self.config.localiser
            options = loc.options if loc.method in (name, AUTO) else None
            self._localisers[name] = make_localiser(name, options, device=self.config.device, cache_dir=self.cache_dir)
        return self._localisers[name]

    # -- stages ---------------------------------------------------------------------------------
    def _crop(self, frame: RGBDFrame, box: Box, hint: ViewHint, localiser: Localiser, mask_mode: str) -> CropView:
        cfg = self.config.crop
        margin = getattr(localiser, "crop_margin", None) or cfg.margin
        crop: SquareCrop = square_crop_from_box(box, self.crop_size_px, (frame.width, frame.height), margin=margin, border=cfg.border)
        mask = crop.apply(hint.mask, "nearest") if mask_mode == "oracle" else None
        return CropView(frame=frame, crop=crop, rgb=crop.apply(frame.rgb, "linear"), mask=mask)

    @staticmethod
    def _check_hint(frame: RGBDFrame, hint: ViewHint, role: str, mask_mode: str) -> str:
        """Validate a hint against its frame; return a failure reason ('' when usable)."""
        if hint.mask is not None:
            if hint.mask.shape != (frame.height, frame.width):
                raise HoryonInputError(
                    f"{role} ({frame.name}): mask is {hint.mask.shape[1]}x{hint.mask.shape[0]}, "
                    f"image is {frame.width}x{frame.height}"
                )
            if mask_mode == "oracle" and not hint.mask.any():
                return f"{role} ({frame.name}): the object mask is empty"
        elif mask_mode == "oracle":
            raise HoryonInputError(f"{role} ({frame.name}): mask mode 'oracle' needs a mask for this view (or use mask 'none')")
        return ""

    def _register(self, lifted, subset: np.ndarray | None, threshold_m: float, alternatives: bool = True):
        """The registration of the lifted matches (``subset``: a bool selection, None: all);
        without ``alternatives`` only its best hypothesis is refined and returned."""
        from horyon.registration import register

        reg_cfg = self.config.registration
        options = reg_cfg.options
        if not alternatives and getattr(options, "hypotheses", 1) > 1:
            options = dataclasses.replace(options, hypotheses=1)
        pick = slice(None) if subset is None else subset
        return register(
            lifted.points_anchor_m[pick],
            lifted.points_query_m[pick],
            method=reg_cfg.method,
            inlier_threshold_m=threshold_m,
            weights=None if lifted.weights is None else lifted.weights[pick],
            seed=reg_cfg.seed,
            min_inliers=reg_cfg.min_inliers,
            options=options,
        )

    def _register_all(self, lifted, subsets: list[np.ndarray | None], threshold_m: float, alternatives: list[bool]) -> list:
        """The registrations of ``subsets``, in their order. With ``parallel`` and several
        torch threads they run side by side, one thread each (as many at once as torch had threads;
        its count is set back after): their small products use the cores better that way than one at
        a time over all of them. Each is seeded on its own, so the order they finish in changes
        nothing (docs/REGISTRATION.md: the same poses as one after the other on lmo-s2 and synthetic validation)."""
        import torch

        jobs = list(zip(subsets, alternatives))
        threads = torch.get_num_threads()
        if not self.config.parallel or threads < 2 or len(jobs) < 2:
            return [self._register(lifted, subset, threshold_m, alt) for subset, alt in jobs]
        from concurrent.futures import ThreadPoolExecutor

        torch.set_num_threads(1)
        try:
            with ThreadPoolExecutor(min(threads, len(jobs))) as pool:
                return list(pool.map(lambda job: self._register(lifted, job[0], threshold_m, job[1]), jobs))
        finally:
            torch.set_num_threads(threads)

    def _refine_all(self, clouds: Any, points: list[np.ndarray], starts: list, anchor: RGBDFrame, query: RGBDFrame,
                    threshold_m: float) -> tuple[list[int], list[tuple[np.ndarray, bool, float]]]:
        """Each start refined on the clouds (ICP; side by side as for :meth:`_register_all`), those
        within ``refine.reuse_within`` of an earlier start once: which refinement each start takes,
        and per refinement (pose, accepted, fitness less the free-space violations with ``refine.free_space``)."""
        import torch

        from horyon.registration.icp import refine_all_on_clouds
        from horyon.registration.refined_starts import RefinedStarts

        cfg = self.config.refine
        reuse, distinct, refined_as = RefinedStarts(points[0], cfg.reuse_within * threshold_m), [], []
        for T in starts:
            T = np.asarray(T, dtype=np.float64)
            known = reuse.find(T)
            if known is None:
                known = len(distinct)
                reuse.add(T, known)
                distinct.append(T)
            refined_as.append(known)
        workers = torch.get_num_threads() if self.config.parallel else 1
        depth = []
        for icp in refine_all_on_clouds(clouds, distinct, threshold_m, workers):
            score = icp.fitness
            if cfg.free_space:
                score -= _free_space_violations(points, icp.T_a2q_m, anchor, query, threshold_m)
            depth.append((icp.T_a2q_m, icp.accepted, score))
        return refined_as, depth

    def _runner_ups(self, clouds: Any, subset: np.ndarray | None, n: int) -> bool:
        """Whether the registration of ``subset`` (None: all ``n`` matches) returns runner-up
        hypotheses: only with clouds to refine them on, and as ``refine.runner_ups`` says."""
        rule = self.config.refine.runner_ups
        if clouds is None:
            return False
        return subset is None or rule == "all" or (rule == "minority" and 2 * int(subset.sum()) < n)

    def _localise(self, localiser: Localiser, frame: RGBDFrame, prompt: str, hint: ViewHint, role: str) -> Localisation:
        try:
            return localiser(frame, prompt, hint)
        except HoryonInputError as exc:
            raise HoryonInputError(f"{role}: {exc}") from exc

    # -- entry points ---------------------------------------------------------------------------
    def __call__(
        self,
        anchor: RGBDFrame,
        query: RGBDFrame,
        prompt: str,
        anchor_box: Box | None = None,
        query_box: Box | None = None,
        anchor_mask: np.ndarray | None = None,
        query_mask: np.ndarray | None = None,
    ) -> PoseEstimate:
        """T_A→Q (4×4 float64, metres) of the prompted object between two RGB-D frames.

        Boxes are full-image ``(x, y, w, h)`` pixels, masks (H, W) bool; both are checked against
        the frames. With crop mode ``auto`` (the default) a box or mask for both views gives crop
        ``"box"`` (a mask's tight box when no box is given), otherwise the offline localiser finds
        the object from the text in each view without one. With mask mode ``auto`` given masks
        filter the matches. Failures come back as ``success=False`` with a reason; bad input
        raises :class:`~horyon.errors.HoryonInputError`.
        """
        if not isinstance(anchor, RGBDFrame) or not isinstance(query, RGBDFrame):
            raise HoryonInputError("anchor and query must be horyon.RGBDFrame objects")
        if not isinstance(prompt, str) or not prompt.strip():
            raise HoryonInputError(f"prompt must be a non-empty string naming the object, got {prompt!r}")
        hints = [
            ViewHint(
                box_xywh=None if box is None else _check_box(box, frame, f"{side}_box"),
                mask=None if m is None else _check_mask(m, frame, f"{side}_mask"),
            )
            for frame, box, m, side in ((anchor, anchor_box, anchor_mask, "anchor"), (query, query_box, query_mask, "query"))
        ]
        method = self.config.localiser.method
        if method == "self" or (method == AUTO and auto_crop(*hints) == "self"):
            for h in hints:  # a view with a mask keeps its mask's box; the localiser finds the others
                if h.box_xywh is None and h.mask is not None:
                    h.box_xywh = tuple(float(v) for v in box_from_mask(h.mask))
        return self.estimate(anchor, query, prompt, hints[0], hints[1])

    def estimate(
        self,
        anchor: RGBDFrame,
        query: RGBDFrame,
        prompt: str,
        anchor_hint: ViewHint | None = None,
        query_hint: ViewHint | None = None,
    ) -> PoseEstimate:
        """T_A→Q (metres) from already checked hints (the :class:`PoseMethod` form the evaluation calls).

        A localiser that offers several region pairs (``pair_candidates``, the self localiser's
        ``pose_checked_pairs`` > 1) gets a pose from each; the successful one with the highest
        depth-check score (:meth:`_pose`) is returned. The first pair decides "not found"."""
        cfg = self.config
        hint_a, hint_q = anchor_hint or ViewHint(), query_hint or ViewHint()
        crop_mode = auto_crop(hint_a, hint_q) if cfg.localiser.method == AUTO else cfg.localiser.method
        mask_mode = auto_mask(hint_a, hint_q) if cfg.mask == AUTO else cfg.mask
        timings: dict[str, float] = {s: 0.0 for s in STAGES}
        for frame, hint, role in ((anchor, hint_a, "anchor"), (query, hint_q, "query")):
            reason = self._check_hint(frame, hint, role, mask_mode)
            if reason:
                return PoseEstimate.failure(reason, timings_s=timings)

        with _timed(timings, "localise"):
            localiser = self.localiser(crop_mode)
            candidates = self._localise_pair(localiser, anchor, query, prompt, hint_a, hint_q)
        loc_a, loc_q = candidates[0]
        for loc, role in ((loc_a, "anchor"), (loc_q, "query")):
            if loc.box_xywh is None:
                return PoseEstimate.failure(f"{role}: {loc.reason or 'the object was not found'}", timings_s=timings)
        best, best_score = None, -np.inf
        compare = len(candidates) > 1  # the depth check tells the region pairs apart
        for loc_a, loc_q in candidates:
            estimate, score = self._pose(anchor, query, prompt, hint_a, hint_q, loc_a, loc_q, localiser, mask_mode, timings, compare)
            if best is None or (estimate.success and (not best.success or score > best_score)):
                best, best_score = estimate, score
        return best

    def _localise_pair(
        self, localiser: Localiser, anchor: RGBDFrame, query: RGBDFrame, prompt: str, hint_a: ViewHint, hint_q: ViewHint,
    ) -> list[tuple[Localisation, Localisation]]:
        """The views' localisations, best first: several region pairs when the localiser offers
        them (``pair_candidates``), else its one answer."""
        candidates = getattr(localiser, "pair_candidates", None)
        if candidates is not None:
            return candidates(anchor, query, prompt, hint_a, hint_q)
        pair = getattr(localiser, "localise_pair", None)
        if pair is not None:  # a localiser that chooses both views' regions together
            return [pair(anchor, query, prompt, hint_a, hint_q)]
        return [(self._localise(localiser, anchor, prompt, hint_a, "anchor"),
                 self._localise(localiser, query, prompt, hint_q, "query"))]

    def _pose(
        self, anchor: RGBDFrame, query: RGBDFrame, prompt: str, hint_a: ViewHint, hint_q: ViewHint,
        loc_a: Localisation, loc_q: Localisation, localiser: Localiser, mask_mode: str, timings: dict[str, float],
        compare: bool = False,
    ) -> tuple[PoseEstimate, float]:
        """The pose from two found boxes, and its depth check's score (ICP fitness less free-space
        violations plus match support; 0 without the refinement, −inf on failure). With ``compare``
        (poses from different region pairs) the fitness counted is the lower of its two directions
        (:func:`~horyon.registration.icp.mutual_fitness`), so that a part of the object matched to
        the whole of it does not pass for a fit."""
        cfg = self.config
        boxes = (loc_a.box_xywh, loc_q.box_xywh)
        with _timed(timings, "crop"):
            view_a = self._crop(anchor, loc_a.box_xywh, hint_a, localiser, mask_mode)
            view_q = self._crop(query, loc_q.box_xywh, hint_q, localiser, mask_mode)

        with _timed(timings, "correspond"):
            cm = self.correspondences(view_a, view_q, prompt)
            cm.check_rows(getattr(self.correspondences, "name", type(self.correspondences).__name__))

        with _timed(timings, "lift"):
            pred_a = None if cm.mask_anchor is None else crop_mask_to_full(view_a.crop, cm.mask_anchor, anchor.depth_m.shape)
            pred_q = None if cm.mask_query is None else crop_mask_to_full(view_q.crop, cm.mask_query, query.depth_m.shape)
            common = dict(boxes=boxes, mask_anchor=pred_a, mask_query=pred_q, timings_s=timings)
            if mask_mode == "predicted" and (pred_a is None or pred_q is None or not pred_a.any() or not pred_q.any()):
                return PoseEstimate.failure("the method predicted no object mask", **common), -np.inf
            filters = {"oracle": (hint_a.mask, hint_q.mask), "predicted": (pred_a, pred_q)}.get(mask_mode, (None, None))
            pix_a = crop_uv_to_full_pixels(view_a.crop, cm.uv_anchor)
            pix_q = crop_uv_to_full_pixels(view_q.crop, cm.uv_query)
            keep = in_mask(filters[0], pix_a) & in_mask(filters[1], pix_q)
            n_in_mask = int(keep.sum())
            kept = cm.select(keep)
            lifted = lift_pixel_matches(pix_a[keep], pix_q[keep], kept.scores, anchor, query, kept.weights, kept.sources, kept.mutual)
        n = len(lifted.scores)
        matches = dict(matches_anchor_uv=lifted.pixels_anchor, matches_query_uv=lifted.pixels_query, n_matches=n)
        if n < cfg.min_matches:
            if n_in_mask >= cfg.min_matches:
                reason = f"no valid depth at the matches: {n_in_mask} matches inside the masks, {n} with depth in both views"
            else:
                reason = f"too few matches: {n} (need {cfg.min_matches}; {len(cm.scores)} before the mask filter)"
            return PoseEstimate.failure(reason, inliers=np.zeros(n, dtype=bool), **matches, **common), -np.inf

        reg_cfg = cfg.registration
        threshold_m = reg_cfg.inlier_threshold_m
        if reg_cfg.threshold_fraction is not None or reg_cfg.threshold_cap_fraction is not None:
            extent_m = object_extent_m(lifted.points_anchor_m)
            if reg_cfg.threshold_fraction is not None:
                threshold_m = reg_cfg.threshold_fraction * extent_m
            if reg_cfg.threshold_cap_fraction is not None:
                threshold_m = min(threshold_m, reg_cfg.threshold_cap_fraction * extent_m)
            if not threshold_m > 0:
                return PoseEstimate.failure("the matches have no 3D extent (all at one point)", **matches, **common), -np.inf
        # the object's pixels: the masks that filtered the matches, else the masks the method predicted
        surface = filters if filters[0] is not None and filters[1] is not None else (pred_a, pred_q)
        clouds = None
        if cfg.refine.method == "icp" and surface[0] is not None and surface[1] is not None:
            from horyon.registration.icp import object_clouds

            with _timed(timings, "refine"):
                points = [backproject_depth_map(f.depth_m, f.intrinsics.K, m)[0] for f, m in zip((anchor, query), surface)]
                clouds = object_clouds(*points, cfg.refine.options)
        subsets: list[np.ndarray | None] = [None]  # None: all matches
        if clouds is not None and cfg.refine.per_source:
            subsets += match_subsets(lifted, cfg.min_matches, cfg.refine.mutual_subsets)
        with _timed(timings, "register"):  # runner-up hypotheses only where they are refined (below)
            registered = self._register_all(lifted, subsets, threshold_m, [self._runner_ups(clouds, s, n) for s in subsets])
        union, best = registered[0], None  # the union's failure is the one reported when no candidate succeeds
        # the runner-up hypotheses asked for above are refined too: the depth tells them apart
        hypotheses = [(subset, h) for subset, c in zip(subsets, registered) if c.success for h in (c, *c.alternatives)]
        if clouds is not None:
            with _timed(timings, "refine"):
                refined_as, depth = self._refine_all(clouds, points, [h.transform for _, h in hypotheses], anchor, query, threshold_m)
        for i, (subset, hypothesis) in enumerate(hypotheses):
            T, accepted, score = np.asarray(hypothesis.transform, dtype=np.float64), False, 0.0
            if clouds is not None:
                T, accepted, score = depth[refined_as[i]]
                if cfg.refine.match_support:
                    score += cfg.refine.match_support * float(np.mean(hypothesis.inliers))
            if best is None or score > best[4]:  # strictly better: the union's best wins ties
                best = (hypothesis, subset, T, accepted, score)  # (hypothesis, its subset, refined pose, accepted, score)
        if best is None:
            reg, T_a2q_m, refined, inliers, score = union, np.eye(4), False, np.asarray(union.inliers, dtype=bool), -np.inf
        else:
            reg, subset, T_a2q_m, refined, score = best
            if compare and clouds is not None:
                from horyon.registration.icp import mutual_fitness

                with _timed(timings, "refine"):
                    forward, backward = mutual_fitness(clouds, T_a2q_m, threshold_m)
                score -= max(0.0, forward - backward)
            inliers = np.zeros(n, dtype=bool)
            inliers[slice(None) if subset is None else subset] = np.asarray(reg.inliers, dtype=bool)
        return PoseEstimate(
            T_a2q_m=T_a2q_m,
            success=bool(reg.success),
            refined=refined,
            reason="" if reg.success else f"registration failed: {reg.reason}",
            n_inliers=int(inliers.sum()),
            inliers=inliers,
            inlier_threshold_m=float(threshold_m),
            **matches,
            **common,
        ), score


def _free_space_violations(
    points: list[np.ndarray], T_a2q_m: np.ndarray, anchor: RGBDFrame, query: RGBDFrame, margin_m: float
) -> float:
    """The share of the anchor's object points that ``T_a2q_m`` puts in front of the query's depth,
    plus the same for the query's points in the anchor view (:mod:`horyon.registration.free_space`)."""
    from horyon.registration.free_space import free_space_violations

    return (free_space_violations(points[0], T_a2q_m, query.depth_m, query.intrinsics.K, margin_m)
            + free_space_violations(points[1], invert_pose(T_a2q_m), anchor.depth_m, anchor.intrinsics.K, margin_m))


def estimate_pose(
    anchor: RGBDFrame,
    query: RGBDFrame,
    prompt: str,
    anchor_box: Box | None = None,
    query_box: Box | None = None,
    anchor_mask: np.ndarray | None = None,
    query_mask: np.ndarray | None = None,
    config: PipelineConfig | None = None,
) -> PoseEstimate:
    """Functional form of :class:`PoseEstimator`: ``PoseEstimator(config)(anchor, query, prompt, ...)``.

    Build ``config`` with :func:`~horyon.pipeline.config.pipeline_config`, e.g.
    ``pipeline_config(method="sift", overrides=["registration.max_seeds=32"])``.
    """
    return PoseEstimator(config)(anchor, query, prompt, anchor_box, query_box, anchor_mask, query_mask)


def _check_box(box: Any, frame: RGBDFrame, what: str) -> Box:
    try:
        x, y, w, h = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise HoryonInputError(f"{what}: expected 4 numbers x,y,w,h, got {box!r}") from exc
    if not np.all(np.isfinite([x, y, w, h])) or w <= 0 or h <= 0:
        raise HoryonInputError(f"{what}: expected finite x,y,w,h with w,h > 0, got {box!r}")
    W, H = frame.width, frame.height
    if x < -0.5 or y < -0.5 or x + w > W + 0.5 or y + h > H + 0.5:
        raise HoryonInputError(f"{what}: box x={x:g},y={y:g},w={w:g},h={h:g} lies (partly) outside the {W}x{H} image")
    return (x, y, w, h)


def _check_mask(mask: Any, frame: RGBDFrame, what: str) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != (frame.height, frame.width):
        raise HoryonInputError(f"{what}: mask shape {m.shape} does not match the {frame.width}x{frame.height} image")
    m = m.astype(bool)
    if not m.any():
        raise HoryonInputError(f"{what}: the mask is empty (no object pixel)")
    return m
