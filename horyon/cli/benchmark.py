"""``horyon benchmark``: the paper's Table II (REAL275, Toyota-Light, Linemod, YCB-Video) in one command."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    from horyon.data.prompts import PROMPT_TYPES
    from horyon.evaluate.sanity import SANITY_METHODS
    from horyon.pipeline.arguments import add_method_arguments
    from horyon.suites import PAPER_DATASETS, SUITES

    p = sub.add_parser(
        "benchmark",
        help="run a method on the paper's test sets and print Table II (AR, ADD, mIoU)",
        description="For each dataset found under --root (folder names: "
        + "; ".join(f"{s.name}: {'/'.join(s.folders)}" for s in SUITES.values())
        + "), make or reuse a seeded cross-scene pair list, evaluate (resumable, shardable) and print "
        "AR / ADD / mIoU per dataset and their average. Missing datasets are reported and skipped.",
    )
    p.add_argument("--root", required=True, help="folder holding the datasets")
    add_method_arguments(p, crop_default="oracle", mask_default="oracle", extra_methods=tuple(SANITY_METHODS), method_default=None)
    p.add_argument("--datasets", default=",".join(PAPER_DATASETS), help=f"comma list of {', '.join(SUITES)}")
    p.add_argument("--prompt-type", default="standard", choices=PROMPT_TYPES)
    p.add_argument("--prompts", help="prompts.json, or a folder of <dataset>.json, replacing the shipped prompts")
    p.add_argument("--pairs-per-dataset", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--min-visib", type=float, default=0.5, help="minimum visible fraction of both views")
    p.add_argument("--shard", metavar="i/n", help="evaluate a deterministic slice; combine with --merge")
    p.add_argument("--merge", action="store_true", help="merge finished shards under --out and print the table")
    p.add_argument("--limit", type=int, help="only the first N pairs per dataset (a partial table)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from horyon.errors import HoryonInputError
    from horyon.evaluate.options import parse_shard
    from horyon.pipeline.arguments import pipeline_overrides
    from horyon.suites import get_suite
    from horyon.suites.run import BenchmarkOptions, benchmark_markdown, merge_benchmark, run_benchmark

    names = tuple(n.strip() for n in args.datasets.split(",") if n.strip())
    for n in names:
        get_suite(n)
    if not args.merge and not args.method:
        raise HoryonInputError("--method is required (or --merge)")
    opts = BenchmarkOptions(
        root=Path(args.root), out=Path(args.out), method=args.method or "", datasets=names, crop=args.crop,
        mask=args.mask, prompt_type=args.prompt_type, prompts=Path(args.prompts) if args.prompts else None,
        pairs_per_dataset=args.pairs_per_dataset, seed=args.seed, min_visib=args.min_visib,
        overrides=pipeline_overrides(args), device=args.device,
        shard=parse_shard(args.shard) if args.shard else None,
        limit=args.limit, overwrite=args.overwrite, progress=not args.no_progress,
    )
    table = merge_benchmark(opts) if args.merge else run_benchmark(opts)
    print()
    print(benchmark_markdown(table))
    print(f"saved: {opts.out / 'benchmark.json'}, {opts.out / 'benchmark.md'}")
    ran = [r for r in table["datasets"] if r["status"] in ("done", "partial")]
    errors = [r for r in table["datasets"] if r["status"] == "error"]
    return 0 if ran and not errors else 1
