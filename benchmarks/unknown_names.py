"""A prompts.json whose object names are nouns the region scorer's training never swaps in.

Each object's name is replaced, in its standard, misleading and generic prompts, by a random noun
of ``rename_vocabulary(held_out=True)`` (the ImageNet lemmas that ``mix.rename`` does not use), so
that a synthetic validation set tests what a user's unknown object names do:

    python benchmarks/unknown_names.py data/loc-val/prompts.json loc-val-unknown-names.json
    horyon bench localise --dataset data/loc-val --split train --frames 3 --prompts loc-val-unknown-names.json ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from horyon.io.images import atomic_write_text
from horyon.train.localiser_data import rename_vocabulary, swap_name


def unknown_names(prompts: dict[str, dict[str, str]], seed: int = 11) -> dict[str, dict[str, str]]:
    """``prompts`` (obj_id → prompt kinds, with "name") with each name swapped for a held-out noun."""
    names = rename_vocabulary(held_out=True)
    rng = np.random.default_rng(seed)
    out = {}
    for obj, entry in prompts.items():
        name, new = entry["name"], names[int(rng.integers(len(names)))]
        swapped = dict(entry, name=new, generic=new)
        for kind in ("standard", "misleading"):
            swapped[kind] = swap_name(entry[kind], name, new)
        out[obj] = swapped
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("prompts", type=Path, help="a dataset's prompts.json")
    p.add_argument("out", type=Path, help="where to write the renamed prompts.json (must not exist)")
    p.add_argument("--seed", type=int, default=11)
    args = p.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists: choose a new path")
    table = unknown_names(json.loads(args.prompts.read_text()), args.seed)
    atomic_write_text(args.out, json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
