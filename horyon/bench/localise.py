"""``horyon bench localise``: box quality and speed of ``--crop self`` / ``--crop gdino`` against the GT boxes.

For every annotated instance (visible fraction ≥ ``--min-visib``) of up to ``--frames`` images per
scene, the localiser gets the full frame and the object's prompt (:mod:`horyon.localise.scoring`).
Prints, overall and per object: recall@0.5 (box IoU ≥ 0.5), mean IoU, the share with no box
returned and the share with a box elsewhere (IoU < 0.5), and the median seconds per image; for the
region scorer also "a candidate right": the share of instances for which one of the depth
proposals it chose among has IoU ≥ 0.5 (the recall a perfect choice would give; when it is low,
the proposals fail, not the scorer).
``--prompts FILE`` replaces the dataset's prompt table (e.g. prompts of objects that are not in
the scene: then "no box" is the right answer); ``--absent`` asks each instance for another object
of the table that the image does not show (with ``--pairs``: that neither view shows; the pair
line's "no box in either" is then the share rejected). ``--set KEY=VALUE`` sets any option of the localiser
(:mod:`horyon.localise.config`). ``--json OUT`` writes the summary and every record.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from horyon.errors import HoryonInputError

NAME = "localise"
HELP = "box recall@0.5 / no-box share / s per image of the self or GroundingDINO localiser on a BOP dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from horyon.data.prompts import PROMPT_TYPES

    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset folder")
    p.add_argument("--split", default="test")
    from horyon.pipeline.registry import TEXT_LOCALISERS

    p.add_argument("--crop", choices=sorted(TEXT_LOCALISERS), default="self")
    p.add_argument("--localiser", help="localiser checkpoint for --crop self (default: the packaged one)")
    p.add_argument("--detector", help="GroundingDINO folder or hub id for --crop gdino")
    p.add_argument("--prompt-type", default="standard", choices=list(PROMPT_TYPES))
    p.add_argument("--prompts", type=Path, help="prompts.json (obj_id → prompt types) used instead of the dataset's")
    p.add_argument("--absent", action="store_true", help="ask for an object of the table that the image (with --pairs: neither view) does not show")
    p.add_argument("--frames", type=int, default=25, help="images per scene, evenly spaced (default 25)")
    p.add_argument("--pairs", type=Path, help="pair list (horyon pairs): localise both views of each pair together, "
                   "as the pipeline does, and score both")
    p.add_argument("--given-anchor-box", action="store_true", help="with --pairs: the anchor's box is given (the "
                   "half-known case) and only the query is scored")
    p.add_argument("--limit", type=int, help="with --pairs: the first N pairs only")
    p.add_argument("--min-visib", type=float, default=0.5)
    p.add_argument("--min-confidence", type=float, help="--crop self: peak probability below which nothing is found")
    p.add_argument("--proposals", choices=("depth", "none"), help="--crop self: pick among depth proposals with the "
                   "region scorer (default depth), or use the heat map alone")
    p.add_argument("--scorer", help="--crop self: region-scorer checkpoint (default: the packaged one)")
    p.add_argument("--min-region-confidence", type=float, help="--crop self: region probability below which nothing is found")
    p.add_argument("--cross-view-weight", type=float, help="--crop self with --pairs: weight of the two views' appearance "
                   "descriptors' similarity in choosing their regions together")
    p.add_argument("--cross-view-embedding-weight", type=float, help="--crop self with --pairs: weight of their ImageNet-"
                   "classifier features' similarity (both weights 0 = each view alone)")
    p.add_argument("--pair-decision", choices=("pair", "view"), help="--crop self with --pairs: both views found or not "
                   "found together (pair, the default), or each by its own confidence (view)")
    p.add_argument("--label-weight", type=float, help="--crop self: weight of the ImageNet classifier's evidence in the "
                   "region scores (0 = off; docs/MODEL_CARD.md, \"ImageNet label evidence\")")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="any option of the localiser, after the flags above, e.g. cross_view_candidates=6 or "
                   "labels.crop_px=96 (repeatable; keys: horyon.localise.config)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the speed target is one thread)")
    p.add_argument("--json", type=Path, help="write the summary, per-object figures and every record here")


def _format(name: str, s: dict) -> str:
    candidates = f"  a candidate right {s['candidate_recall']:.3f}" if "candidate_recall" in s else ""
    return (f"{name:<14} {s['instances']:>5}  recall@0.5 {s['recall']:.3f}  mean IoU {s['mean_iou']:.3f}  "
            f"no box {s['no_box']:.3f}  box elsewhere {s['box_elsewhere']:.3f}{candidates}  {s['median_s']:.3f} s")


def run(args: argparse.Namespace) -> int:
    import torch

    from horyon.data.bop import BopDataset
    from horyon.data.prompts import Prompts
    from horyon.io.images import atomic_write_text
    from horyon.localise.scoring import per_object, records_to_json, score_localiser, summarise
    from horyon.core.config import apply_overrides, with_overrides
    from horyon.pipeline.registry import localiser_options_type, make_localiser

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if args.json is not None and not args.json.parent.is_dir():
        raise HoryonInputError(f"--json {args.json}: folder {args.json.parent} does not exist")
    ds = BopDataset(args.dataset, split=args.split)
    prompts = Prompts.from_file(args.prompts) if args.prompts is not None else ds.prompt_table
    values: dict = {}
    if args.crop == "self":
        values = {"checkpoint": args.localiser, "min_confidence": args.min_confidence, "proposals": args.proposals,
                  "scorer": args.scorer, "min_region_confidence": args.min_region_confidence,
                  "cross_view_weight": args.cross_view_weight,
                  "cross_view_embedding_weight": args.cross_view_embedding_weight, "pair_decision": args.pair_decision,
                  "labels": None if args.label_weight is None else {"weight": args.label_weight}}
    elif args.detector:
        values = {"detector": args.detector}
    self_only = (args.localiser, args.min_confidence, args.proposals, args.scorer, args.min_region_confidence, args.cross_view_weight,
                 args.label_weight, args.cross_view_embedding_weight, args.pair_decision)
    if args.crop != "self" and any(v is not None for v in self_only):
        raise HoryonInputError("--localiser, --min-confidence, --proposals, --scorer, --min-region-confidence, "
                               "--cross-view-weight, --cross-view-embedding-weight, --pair-decision and --label-weight "
                               "are used with --crop self")
    options = with_overrides(localiser_options_type(args.crop)(), {k: v for k, v in values.items() if v is not None}, "--crop " + args.crop)
    options = apply_overrides(options, args.overrides, "--set")
    localiser = make_localiser(args.crop, options)
    prompt_for = lambda obj: prompts.prompt_for(obj, args.prompt_type)  # noqa: E731
    if args.given_anchor_box and args.pairs is None:
        raise HoryonInputError("--given-anchor-box needs --pairs")
    if args.pairs is not None:
        from horyon.data.pairs import read_pairs
        from horyon.localise.scoring import score_pairs

        pairs = read_pairs(args.pairs)[: args.limit]
        records = score_pairs(localiser, ds, pairs, prompt_for, given_anchor=args.given_anchor_box, absent=args.absent)
    else:
        records = score_localiser(localiser, ds, prompt_for, frames=args.frames, min_visib=args.min_visib, absent=args.absent)
    if not records:
        print("no instances to score")
        return 1
    overall, objects = summarise(records), per_object(records)
    names = {o: (prompts.table.get(o, {}).get("name") or str(o)) for o in objects}
    what = "absent-object prompts" if args.absent else f"prompts {args.prompts or args.prompt_type}"
    if args.pairs is not None:
        what += f", pairs {args.pairs}" + (" (anchor box given: query views)" if args.given_anchor_box else " (both views)")
    print(f"{args.crop} localiser on {args.dataset} ({args.split}), {what}, {args.threads} thread(s)")
    print(_format("all", overall))
    for o, s in objects.items():
        print(_format(f"{o}: {names[o]}"[:14], s))
    pair_summary = None
    if args.pairs is not None and not args.given_anchor_box:
        from horyon.localise.scoring import summarise_pairs

        pair_summary = summarise_pairs(records)
        candidates = pair_summary.get("both_candidates_right")
        print(f"both views   {pair_summary['pairs']:>5}  both found (IoU ≥ 0.5) {pair_summary['both_found']:.3f}  "
              f"both returned a box {pair_summary['both_returned']:.3f}  no box in either {pair_summary['none_returned']:.3f}"
              + ("" if candidates is None else f"  a candidate right in both {candidates:.3f}"))
    if args.json is not None:
        report = {
            "dataset": str(args.dataset), "split": args.split, "crop": args.crop, "prompt_type": args.prompt_type,
            "prompts": None if args.prompts is None else str(args.prompts), "absent": args.absent,
            "frames": args.frames, "min_visib": args.min_visib, "threads": args.threads, "overrides": list(args.overrides),
            "pairs": None if args.pairs is None else str(args.pairs), "given_anchor_box": args.given_anchor_box,
            "summary": overall, "pair_summary": pair_summary, "per_object": {str(o): {"name": names[o], **s} for o, s in objects.items()},
            "records": records_to_json(records),
        }
        atomic_write_text(args.json, json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0
