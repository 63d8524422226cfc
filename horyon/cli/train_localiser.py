"""``horyon train-localiser --config FILE [key=value ...] [--resume]``: train the whole-image localiser.

Examples::

    horyon train-localiser --config configs/localiser.yaml                  # the shipped recipe
    horyon train-localiser --config configs/localiser.yaml steps=200 output_dir=runs/loc-try
    horyon train-localiser --config configs/localiser.yaml --resume         # continue from state.pt

The recipe, its data and its cost: docs/MODEL_CARD.md ("The localiser").
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-localiser", help="train the text-conditioned whole-image localiser (--crop self)")
    p.add_argument("--config", required=True, help="YAML recipe (e.g. configs/localiser.yaml)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="override recipe entries, e.g. steps=500 mix.negative=0.3")
    p.add_argument("--resume", action="store_true", help="continue the run in output_dir from its state.pt")
    p.add_argument("--output-dir", help="shorthand for output_dir=DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from horyon.train.localiser import load_localiser_config, train_localiser

    overrides = list(args.overrides) + ([f"output_dir={args.output_dir}"] if args.output_dir else [])
    cfg = load_localiser_config(args.config, overrides)
    result = train_localiser(cfg, resume=args.resume, progress=not args.no_progress)
    print(f"trained {result.steps} steps in {result.wall_s:.0f} s; localiser: {result.checkpoint}")
    if result.history:
        print(f"last validation: {result.history[-1]}")
    return 0
