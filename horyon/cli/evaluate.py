"""``horyon evaluate``: score a method (or poses made elsewhere) on a pair list with the BOP metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from horyon.data.prompts import PROMPT_TYPES
from horyon.evaluate.sanity import SANITY_METHODS
from horyon.pipeline.arguments import add_method_arguments, pipeline_overrides
from horyon.pipeline.registry import DEFAULT_METHOD


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a method or external poses on a pair list (AR, ADD, mIoU)",
        description="Evaluate T_A→Q estimates on anchor/query pairs (from `horyon pairs`). Writes OUTDIR/config.json, "
        "per_pair.csv (resumable), results.json and results.md. Built-in sanity methods: gt, identity.",
    )
    p.add_argument("--dataset", help="BOP dataset folder")
    p.add_argument("--format", default="bop", choices=["bop", "real275"], help="dataset layout (default bop)")
    p.add_argument("--split", default=None, help="split folder (default: test for BOP, real_test for REAL275)")
    p.add_argument("--models", default="models_eval", help="model folder for the metrics (default models_eval)")
    p.add_argument("--pairs", help="pair list CSV (horyon pairs)")
    p.add_argument("--poses", help="predictions.csv: pair_id,r11..r33,tx_mm,ty_mm,tz_mm (T_A→Q, mm) made elsewhere "
                   "(instead of --method)")
    add_method_arguments(p, crop_default="oracle", mask_default="oracle", extra_methods=tuple(SANITY_METHODS), method_default=None)
    p.add_argument("--prompt-type", default="standard", choices=PROMPT_TYPES, help="prompt variant given to the method (default standard)")
    p.add_argument("--prompts", help="prompts.json to use instead of DATASET/prompts.json")
    p.add_argument("--out", required=True, help="output folder (resumed when rerun with the same config)")
    p.add_argument("--viz-pairs", type=int, default=0, metavar="N", help="save pictures of the first N pairs")
    p.add_argument("--shard", metavar="i/n", help="evaluate pairs i, i+n, i+2n, ... (0 <= i < n)")
    p.add_argument("--merge", nargs="+", metavar="OUTDIR", help="combine finished shard OUTDIRs into --out")
    p.add_argument("--overwrite", action="store_true", help="discard what --out holds")
    p.add_argument("--limit", type=int, help="evaluate only the first N pairs (of the shard); rerun without it to finish")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from horyon.errors import HoryonInputError
    from horyon.evaluate.runner import EvalOptions, merge_shards, parse_shard, print_summary, run_evaluation

    if args.merge:
        results = merge_shards([Path(d) for d in args.merge], Path(args.out), overwrite=args.overwrite)
        print_summary(results, Path(args.out))
        return 0
    if args.method and args.poses:
        raise HoryonInputError("give --method or --poses, not both")
    args.method = args.method or (None if args.poses else DEFAULT_METHOD)
    overrides = pipeline_overrides(args)
    missing = [f"--{k}" for k in ("dataset", "pairs") if not getattr(args, k)]
    if missing:
        raise HoryonInputError(f"{' and '.join(missing)} required (or --merge OUTDIR ...)")
    opts = EvalOptions(
        dataset=Path(args.dataset),
        pairs=Path(args.pairs),
        out=Path(args.out),
        method=args.method,
        poses=Path(args.poses) if args.poses else None,
        split=args.split,
        format=args.format,
        models=args.models,
        crop=args.crop,
        mask=args.mask,
        overrides=overrides,
        device=args.device,
        prompt_type=args.prompt_type,
        prompts=Path(args.prompts) if args.prompts else None,
        viz_pairs=args.viz_pairs,
        shard=parse_shard(args.shard) if args.shard else None,
        limit=args.limit,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    results = run_evaluation(opts)
    print_summary(results, opts.out)
    return 0
