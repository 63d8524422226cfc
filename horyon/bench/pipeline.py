"""``horyon bench pipeline``: median seconds per pair, per method and per stage.

``--crop oracle`` (default): oracle crop and mask. ``--crop self``: no box and no mask, the offline
localiser finds the object from the dataset's standard prompt in both whole images, and the method's
predicted masks filter the matches (no filter for methods that predict none): the default pipeline a
user without boxes runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

from horyon.pipeline.arguments import add_overrides_and_device, check_device

NAME = "pipeline"
HELP = "median seconds per anchor/query pair for each method and stage (oracle crop + mask, or --crop self)"
TARGET_S = {("xfeat", "oracle"): 0.2, ("horyon", "oracle"): 0.5, ("horyon", "self"): 1.0}  # seconds per pair
VARIANTS = {
    "sift": ("sift", []),
    "xfeat": ("xfeat", []),
    "xfeat-lighterglue": ("xfeat", ["correspondences.matcher=lighterglue"]),
    "horyon": ("horyon", []),  # the shipped checkpoint with the default matching and registration
    "horyon-dense": ("horyon", ["correspondences.sparse=none"]),  # without the added XFeat matches
    # the paper's matching rule (anchor -> query, C = 2000, dense only) and the former 32 SC² seeds (docs/MODEL_CARD.md)
    "horyon-paper-rule": ("horyon", ["correspondences.max_matches=2000", "correspondences.both_directions=false",
                                     "correspondences.sparse=none", "registration.max_seeds=32"]),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True, help="BOP dataset folder")
    p.add_argument("--pairs", type=Path, help="pair list CSV (horyon pairs); default: draw --n pairs with seed 0")
    p.add_argument("--n", type=int, default=40, help="pairs timed per method (default 40)")
    p.add_argument("--warmup", type=int, default=3, help="untimed pairs first (model loading, caches)")
    p.add_argument("--methods", default="sift,xfeat,xfeat-lighterglue,horyon", help=f"comma list of {sorted(VARIANTS)}")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: on a shared 2-core machine 2 threads oversubscribe)")
    p.add_argument("--crop", choices=["oracle", "self"], default="oracle",
                   help="oracle crop + mask (default), or the offline localiser with predicted masks")
    add_overrides_and_device(p)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch
    from rich.console import Console
    from rich.progress import track
    from rich.table import Table

    from horyon.data.bop import BopDataset
    from horyon.data.pairs import make_pairs, read_pairs
    from horyon.errors import HoryonInputError
    from horyon.pipeline import PoseEstimator, ViewHint, pipeline_config
    from horyon.pipeline.pipeline import STAGES

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in VARIANTS]
    if unknown:
        raise HoryonInputError(f"--methods: unknown {unknown}; expected some of {sorted(VARIANTS)}")
    check_device(args.device)
    torch.set_num_threads(args.threads)
    ds = BopDataset(args.dataset)
    pairs = read_pairs(args.pairs) if args.pairs else make_pairs(ds, args.n + args.warmup, seed=0)
    pairs = pairs[: args.n + args.warmup]
    # load every view first: reading PNGs is not part of the pipeline's time
    views = {}
    oracle = args.crop == "oracle"
    prompts = None if oracle else ds.prompt_table
    for p in track(pairs, description="loading views"):
        for s, im, k in ((p.scene_a, p.im_a, p.inst_a), (p.scene_q, p.im_q, p.inst_q)):
            if (s, im, k) not in views:
                views[(s, im, k)] = (ds.frame(s, im), ViewHint(mask=ds.mask(s, im, k)) if oracle else ViewHint())
    console = Console(width=200)
    load = os.getloadavg()[0]
    table = Table(
        title=f"pipeline seconds per pair: median of {len(pairs) - args.warmup} pairs of {ds.name}, "
        f"{'oracle crop + mask' if oracle else 'self crop (offline localiser), predicted masks'}, "
        f"{args.threads} torch threads, {os.cpu_count()} CPUs, load average {load:.1f} at start"
    )
    for col in ("method", *STAGES, "total", "p90 total", "success", "target"):
        table.add_column(col, justify="right")
    for label in methods:
        name, variant = VARIANTS[label]
        crop_size = [f"crop.size_px={args.crop_size}"] if args.crop_size else []
        overrides = variant + crop_size + list(args.overrides)
        config = pipeline_config(name, "oracle" if oracle else "self", "oracle" if oracle else "none", overrides, args.device)
        method = PoseEstimator(config)
        if not oracle and getattr(method.correspondences, "predicts_masks", False):
            method = PoseEstimator(pipeline_config(base=config, mask="predicted"), correspondences=method.correspondences)
        per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
        totals, ok = [], 0
        for i, p in enumerate(track(pairs, description=label)):
            (fa, ha), (fq, hq) = views[(p.scene_a, p.im_a, p.inst_a)], views[(p.scene_q, p.im_q, p.inst_q)]
            t0 = time.perf_counter()
            prompt = "object" if prompts is None else prompts.prompt_for(p.obj_id, "standard")
            est = method.estimate(fa, fq, prompt, ha, hq)
            total = time.perf_counter() - t0
            if i < args.warmup:
                continue
            totals.append(total)
            ok += est.success
            for s in STAGES:
                per_stage[s].append(est.timings_s.get(s, 0.0))
        med = statistics.median(totals)
        target = TARGET_S.get((label, args.crop))
        verdict = "" if target is None else f"≤{target:.2f} {'yes' if med <= target else 'NO'}"
        table.add_row(
            label, *(f"{statistics.median(per_stage[s]):.4f}" for s in STAGES),
            f"{med:.4f}", f"{float(np.percentile(totals, 90)):.4f}", f"{ok}/{len(totals)}", verdict,
        )
    console.print(table)
    if load > (os.cpu_count() or 1):
        console.print(f"note: the machine was busy (load {load:.1f} > {os.cpu_count()} CPUs): times are upper bounds")
    return 0
