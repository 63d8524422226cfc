"""``horyon train-localiser`` and ``horyon train-region-scorer``: train the two parts of ``--crop self``.

Examples::

    horyon train-localiser --config configs/localiser.yaml                  # the shipped heat-map localiser
    horyon train-localiser --config configs/localiser.yaml steps=200 output_dir=runs/loc-try
    horyon train-localiser --config configs/localiser.yaml --resume         # continue from state.pt
    horyon train-region-scorer --config configs/region_scorer.yaml          # the shipped region scorer

The recipes, their data and their cost: docs/MODEL_CARD.md ("The localiser").
"""

from __future__ import annotations

import argparse


def _add(sub: argparse._SubParsersAction, name: str, help: str, example: str, func) -> None:
    p = sub.add_parser(name, help=help)
    p.add_argument("--config", required=True, help=f"YAML recipe (e.g. {example})")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="override recipe entries, e.g. steps=500 mix.negative=0.3")
    p.add_argument("--resume", action="store_true", help="continue the run in output_dir from its state.pt")
    p.add_argument("--output-dir", help="shorthand for output_dir=DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=func)


def register(sub: argparse._SubParsersAction) -> None:
    _add(sub, "train-localiser", "train the text-conditioned whole-image heat-map localiser (--crop self)",
         "configs/localiser.yaml", run)
    _add(sub, "train-region-scorer", "train the region scorer that picks the prompted object among depth proposals (--crop self)",
         "configs/region_scorer.yaml", run_region_scorer)


def _overrides(args: argparse.Namespace) -> list[str]:
    return list(args.overrides) + ([f"output_dir={args.output_dir}"] if args.output_dir else [])


def run(args: argparse.Namespace) -> int:
    from horyon.train.localiser import load_localiser_config, train_localiser

    result = train_localiser(load_localiser_config(args.config, _overrides(args)), resume=args.resume, progress=not args.no_progress)
    print(f"trained {result.steps} steps in {result.wall_s:.0f} s; localiser: {result.checkpoint}")
    if result.history:
        print(f"last validation: {result.history[-1]}")
    return 0


def run_region_scorer(args: argparse.Namespace) -> int:
    from horyon.train.region_scorer import load_region_scorer_config, train_region_scorer

    cfg = load_region_scorer_config(args.config, _overrides(args))
    result = train_region_scorer(cfg, resume=args.resume, progress=not args.no_progress)
    print(f"trained {result.steps} steps in {result.wall_s:.0f} s; region scorer: {result.checkpoint}")
    return 0
