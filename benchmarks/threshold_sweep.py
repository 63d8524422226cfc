"""Recall and "no box for absent objects" per confidence threshold, from two `horyon bench localise` reports.

Make both reports with a threshold low enough that every view returns its best box, e.g.

    horyon bench localise --dataset D --frames 20 --min-region-confidence 0.01 --json standard.json
    horyon bench localise --dataset D --frames 20 --min-region-confidence 0.01 --prompts absent.json --json absent.json

(or ``--absent`` for a dataset's own absent objects), then

    python benchmarks/threshold_sweep.py standard.json absent.json

A record is a hit at threshold t when its box has IoU ≥ 0.5 and its score ≥ t; an absent-object
record gives no box when its score < t. "matched" rows give the recall at the threshold that leaves
the stated share of absent-object prompts without a box (a comparison of two models that no
threshold choice favours).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def sweep(standard: list[dict], absent: list[dict], thresholds: list[float], shares: list[float]) -> dict:
    iou = np.array([r["iou"] for r in standard])
    score = np.array([r["score"] for r in standard])
    neg = np.array([r["score"] for r in absent])
    hit = iou >= 0.5
    rows = {f"t={t:g}": {"recall": float(np.mean(hit & (score >= t))), "absent_no_box": float(np.mean(neg < t))}
            for t in thresholds}
    for q in shares:
        t = float(np.quantile(neg, q))
        rows[f"matched {q:g}"] = {"threshold": t, "recall": float(np.mean(hit & (score > t)))}
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("standard", help="report of the present objects' prompts")
    p.add_argument("absent", help="report of absent objects' prompts")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.05, 0.1, 0.15, 0.2, 0.3, 0.4])
    p.add_argument("--shares", type=float, nargs="+", default=[0.7, 0.75, 0.8])
    args = p.parse_args()
    records = [json.load(open(path))["records"] for path in (args.standard, args.absent)]
    for name, row in sweep(*records, args.thresholds, args.shares).items():
        print(f"{name:14s} " + "  ".join(f"{k} {v:.3f}" for k, v in row.items()))


if __name__ == "__main__":
    main()
