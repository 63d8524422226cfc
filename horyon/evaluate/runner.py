"""The evaluation loop behind ``horyon evaluate``: score a method (or external poses) on a pair list.

For each pair the pose source gives T_A→Q (4×4, mm); the query estimate is T_A→Q · T_A(gt) and is
scored against T_Q(gt) with the BOP'19 metrics and ADD(S)-0.1d (:mod:`horyon.evaluate.scoring`).

OUTDIR holds ``config.json`` (written first), ``per_pair.csv`` (one row appended and flushed per
finished pair), then ``results.json`` and ``results.md`` (atomic, at the end). Rerunning into the
same OUTDIR resumes from ``per_pair.csv``; the summary is always computed from that file's rows in
pair-list order, so an interrupted-and-resumed run ends with the same numbers as an uninterrupted
one. A different config refuses unless ``overwrite``, which deletes only in a folder holding a
horyon evaluation (:mod:`horyon.evaluate.run_folder`). One run at a time per OUTDIR: a second one
fails at once (its lock, :mod:`horyon.evaluate.run_lock`). ``shard=(i, n)`` evaluates pairs i, i+n,
i+2n, … of the list; :func:`~horyon.evaluate.shards.merge_shards` combines the shards' OUTDIRs.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from horyon.core.units import pose_mm_to_m, relative_pose
from horyon.data.base import PoseDataset
from horyon.data.pairs import Pair, read_pairs
from horyon.errors import HoryonInputError
from horyon.evaluate.options import EvalOptions, check_options, parse_shard
from horyon.evaluate.predictions import read_predictions, write_predictions
from horyon.evaluate.records import PER_PAIR_HEADER, PairRow, read_per_pair
from horyon.evaluate.report import print_table
from horyon.evaluate.run_folder import finalise, make_config, portable_locations, prepare_outdir
from horyon.evaluate.sanity import SANITY_METHODS
from horyon.evaluate.shards import merge_shards
from horyon.evaluate.sources import ExternalSource, MethodSource, Outcome, SanitySource, Views, instance, method_source
from horyon.pipeline.registry import TEXT_LOCALISERS

__all__ = [
    "EvalOptions", "finalise", "merge_shards", "parse_shard", "portable_locations", "print_summary",
    "read_per_pair", "read_predictions", "run_evaluation", "write_predictions",
]


def _object_names(dataset: PoseDataset) -> dict[int, str]:
    try:
        return {k: v.get("name", str(k)) for k, v in dataset.prompts().items()}
    except HoryonInputError:
        return {}


def _validate_pairs(dataset: PoseDataset, pairs: list[Pair], pairs_path: Path) -> None:
    for p in pairs:
        for scene, im, inst in ((p.scene_a, p.im_a, p.inst_a), (p.scene_q, p.im_q, p.inst_q)):
            obj = instance(dataset, scene, im, inst).obj_id
            if obj != p.obj_id:
                raise HoryonInputError(
                    f"{pairs_path}: pair {p.pair_id}: scene {scene} image {im} instance {inst} is object {obj}, "
                    f"not {p.obj_id} (was the pair list made for this dataset?)"
                )


def _open_dataset(opts: EvalOptions) -> PoseDataset:
    from horyon.data import DATASET_FORMATS, open_dataset

    split = opts.split or DATASET_FORMATS.get(opts.format, "test")
    return open_dataset(opts.dataset, split, opts.format, opts.models, opts.prompts)


def run_evaluation(opts: EvalOptions, method: Any = None, dataset: PoseDataset | None = None) -> dict:
    """Run (or resume) an evaluation into ``opts.out``; returns the ``results.json`` dictionary.

    ``method`` may be a ready :class:`~horyon.core.contracts.PoseMethod` (its ``name`` is recorded) instead
    of building ``opts.method`` by name; ``dataset`` may be any :class:`PoseDataset` (default: BOP reader).
    The run holds OUTDIR's lock (:mod:`horyon.evaluate.run_lock`): a second run there fails at once.
    """
    from horyon.evaluate.run_lock import run_folder_lock

    if method is not None:
        opts = dataclasses.replace(opts, method=getattr(method, "name", type(method).__name__))
    pipeline = check_options(opts)
    with run_folder_lock(Path(opts.out)):
        return _run_evaluation(opts, method, dataset, pipeline)


def _run_evaluation(opts: EvalOptions, method: Any, dataset: PoseDataset | None, pipeline: Any) -> dict:
    from horyon.evaluate.scoring import ObjectEvalModel, ScoreSettings

    out = Path(opts.out)
    dataset = dataset or _open_dataset(opts)
    all_pairs = read_pairs(opts.pairs)
    shard_pairs = all_pairs if opts.shard is None else all_pairs[opts.shard[0] :: opts.shard[1]]
    selection = shard_pairs[: opts.limit] if opts.limit else shard_pairs
    _validate_pairs(dataset, selection, Path(opts.pairs))

    if opts.poses is not None:
        poses = read_predictions(opts.poses)
        unknown = sorted(set(poses) - {p.pair_id for p in all_pairs})
        if unknown:
            raise HoryonInputError(f"{opts.poses}: pair ids not in {opts.pairs}: {unknown[:10]}")
        source = ExternalSource(poses)
    elif opts.method in SANITY_METHODS and method is None:
        source = SanitySource(opts.method)
    else:
        source = method_source(opts, out, method, pipeline)
    prompts = None
    if isinstance(source, MethodSource) and _uses_prompts(source.method, opts.crop):
        prompts = _prompt_table(dataset, opts)
        prompts.check([p.obj_id for p in selection], opts.prompt_type)
    viz = None
    if opts.viz_pairs:
        from horyon.viz import save_pair_pictures as viz

    config = make_config(opts, dataset, len(all_pairs), getattr(source, "method", None))
    prepare_outdir(out, config, opts.overwrite)

    per_pair = out / "per_pair.csv"
    rows = read_per_pair(per_pair, repair=True)
    allowed = {p.pair_id for p in shard_pairs}
    stray = [r["pair_id"] for r in rows if int(r["pair_id"]) not in allowed]
    if stray:
        raise HoryonInputError(f"{per_pair}: rows for pairs outside this pair list / shard: {stray[:10]}")
    done = {int(r["pair_id"]) for r in rows}
    todo = [p for p in selection if p.pair_id not in done]

    settings = ScoreSettings()
    models: dict[int, Any] = {}
    views = Views(dataset)
    viz_ids = {p.pair_id for p in selection[: opts.viz_pairs]}
    new_file = not per_pair.is_file() or per_pair.stat().st_size == 0
    t_start = time.perf_counter()
    n_failed_now = 0
    with per_pair.open("a", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        if new_file:
            writer.writerow(PER_PAIR_HEADER)
            fh.flush()
        bar = _progress(len(selection), len(selection) - len(todo), opts.progress)
        for pair in todo:
            t0 = time.perf_counter()
            inst_a = instance(dataset, pair.scene_a, pair.im_a, pair.inst_a)
            inst_q = instance(dataset, pair.scene_q, pair.im_q, pair.inst_q)
            model = models.get(pair.obj_id)
            if model is None:
                model = models[pair.obj_id] = ObjectEvalModel.from_parts(
                    dataset.model_mesh(pair.obj_id, "eval"), dataset.object_info(pair.obj_id)
                )
            prompt = prompts.prompt_for(pair.obj_id, opts.prompt_type) if prompts is not None else None
            outcome, scores, ious = _evaluate_pair(source, pair, inst_a, inst_q, views, prompt, model, settings)
            failed = outcome.T_a2q_mm is None
            row = PairRow.from_scores(pair, outcome.T_a2q_mm, outcome.reason, time.perf_counter() - t0, scores, ious, outcome.estimate)
            writer.writerow(row.to_csv())
            fh.flush()
            n_failed_now += failed
            if viz is not None and pair.pair_id in viz_ids:
                _save_viz(viz, out / "viz", pair, dataset, views, outcome, inst_a, inst_q)
            bar.update(1)
            bar.set_postfix(failed=n_failed_now, refresh=False)
        bar.close()
    elapsed = time.perf_counter() - t_start

    results = finalise(out, config, selection, _object_names(dataset), n_total=len(shard_pairs))
    if todo:
        print(f"evaluated {len(todo)} pairs in {elapsed:.1f} s ({len(todo) / max(elapsed, 1e-9):.1f} pairs/s)")
    return results


def _evaluate_pair(source, pair: Pair, inst_a, inst_q, views: Views, prompt, model, settings):
    """(outcome, PairScores, (iou_a, iou_q)) of one pair; any failure of the source scores 0 with its reason."""
    from horyon.evaluate.metrics import mask_iou
    from horyon.evaluate.scoring import PairScores, score_pose

    inputs = source.load(pair, inst_a, inst_q, views)
    try:
        outcome = source(inputs, pair, inst_a, inst_q, prompt)
    except Exception as exc:  # a method crashing on one pair fails that pair, not the run
        outcome = Outcome(None, f"{type(exc).__name__}: {exc}")
    if outcome.T_a2q_mm is not None and not _is_pose(outcome.T_a2q_mm):
        outcome = Outcome(None, "invalid pose (not a finite 4x4 homogeneous transform)", outcome.estimate)
    if outcome.T_a2q_mm is None:
        return outcome, PairScores.failed(add_type="adi" if model.is_symmetric else "add"), (None, None)
    depth_q, K_q, width = views.query_depth(pair.scene_q, pair.im_q)
    T_est = outcome.T_a2q_mm @ inst_a.T_m2c_mm
    scores = score_pose(model, T_est, inst_q.T_m2c_mm, depth_q, K_q, width, settings)
    return outcome, scores, _ious(outcome.estimate, views, inst_a, inst_q, mask_iou)


def _is_pose(T: np.ndarray) -> bool:
    T = np.asarray(T)
    return T.shape == (4, 4) and bool(np.all(np.isfinite(T))) and bool(np.all(np.abs(T[3] - [0, 0, 0, 1]) < 1e-9))


def _ious(est, views: Views, inst_a, inst_q, mask_iou) -> tuple[float | None, float | None]:
    if est is None:
        return (None, None)
    out = []
    for pred, inst in ((est.mask_anchor, inst_a), (est.mask_query, inst_q)):
        out.append(None if pred is None else mask_iou(pred, views.mask(inst.scene_id, inst.im_id, inst.inst)))
    return tuple(out)


def _uses_prompts(method: Any, crop: str) -> bool:
    """Whether the method reads the prompt: a text-driven localiser, or a correspondence stage whose
    ``uses_prompt`` is not False (SIFT† and XFeat† need no prompt table at all)."""
    stage = getattr(method, "correspondences", None)
    return crop in TEXT_LOCALISERS or getattr(stage, "uses_prompt", True)


def _prompt_table(dataset: PoseDataset, opts: EvalOptions):
    from horyon.data.prompts import Prompts

    if opts.prompts is not None:
        return Prompts.from_file(opts.prompts)
    table = getattr(dataset, "prompt_table", None)
    return table if table is not None else Prompts.from_dict(dataset.prompts(), source=f"{dataset.root} prompts")


def _progress(total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="pair", desc="evaluate", disable=not enabled, dynamic_ncols=True)


def _save_viz(viz, folder: Path, pair: Pair, dataset, views: Views, outcome: Outcome, inst_a, inst_q) -> None:
    from horyon.core.contracts import PoseEstimate

    est = outcome.estimate
    if est is None:
        if outcome.T_a2q_mm is None:
            est = PoseEstimate.failure(outcome.reason)
        else:
            est = PoseEstimate(T_a2q_m=pose_mm_to_m(outcome.T_a2q_mm), success=True)
    T_gt_m = pose_mm_to_m(relative_pose(inst_a.T_m2c_mm, inst_q.T_m2c_mm))
    try:
        viz(
            folder, pair.pair_id, views.frame(pair.scene_a, pair.im_a), views.frame(pair.scene_q, pair.im_q), est,
            model_mesh_mm=dataset.model_mesh(pair.obj_id, "full"), T_a_m2c_mm=inst_a.T_m2c_mm, T_gt_a2q_m=T_gt_m,
            anchor_mask=views.mask(inst_a.scene_id, inst_a.im_id, inst_a.inst),
            query_mask=views.mask(inst_q.scene_id, inst_q.im_id, inst_q.inst),
        )
    except Exception as exc:  # pictures are a by-product: never lose an evaluation to them
        print(f"warning: pictures for pair {pair.pair_id} failed: {type(exc).__name__}: {exc}")


def print_summary(results: dict, out: Path) -> None:
    print_table(results)
    print(f"results: {Path(out) / 'results.json'} ({Path(out) / 'results.md'}, {Path(out) / 'per_pair.csv'})")
