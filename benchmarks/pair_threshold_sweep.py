"""Pairs found and absent-object pairs rejected per pair threshold, from two `horyon bench localise --pairs` reports.

The pipeline finds both views of a pair, or neither, by the chosen pair's confidence sqrt(p_a · p_q)
against ``localiser.pair_min_confidence``. Make both reports with every pair found, so that each
record's score is its view's probability:

    horyon bench localise --dataset D --pairs P --set pair_min_confidence=1e-9 --json standard.json
    horyon bench localise --dataset D --pairs P --set pair_min_confidence=1e-9 --absent --json absent.json

(or ``--prompts absent.json`` for prompts of objects the scene does not hold), then

    python benchmarks/pair_threshold_sweep.py standard.json absent.json

At threshold t a pair is found when its confidence is ≥ t (a view without any box gives the pair 0);
"both found" needs both boxes at IoU ≥ 0.5, and an absent-object pair gives no box when its
confidence is < t. The last line is the documented rule (docs/MODEL_CARD.md, "One threshold per
decision"): the lowest threshold of the grid that leaves ``--share`` of the absent pairs without a box.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def pair_confidences(records: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Per pair of records (anchor, query, anchor, ...): sqrt(p_a · p_q) (0 when a view returned no
    box) and whether both boxes have IoU ≥ 0.5."""
    if len(records) % 2:
        raise ValueError("pair records come two by two (anchor, query)")
    score = np.array([r["score"] for r in records], np.float64).reshape(-1, 2)
    returned = np.array([r["returned"] for r in records], bool).reshape(-1, 2).all(1)
    hit = (np.array([r["iou"] for r in records]).reshape(-1, 2) >= 0.5).all(1) & returned
    return np.where(returned, np.sqrt(np.prod(score, axis=1)), 0.0), hit


def sweep(standard: list[dict], absent: list[dict], thresholds: list[float], share: float) -> dict:
    """{"t=…": {"both_found", "absent_no_box"}, …, "rule": {"threshold"}} (threshold None when no t
    of the grid rejects ``share`` of the absent pairs)."""
    conf, hit = pair_confidences(standard)
    neg, _ = pair_confidences(absent)
    rows = {f"t={t:g}": {"both_found": float(np.mean(hit & (conf >= t))), "absent_no_box": float(np.mean(neg < t))}
            for t in thresholds}
    passing = [t for t in sorted(thresholds) if np.mean(neg < t) >= share]
    rows["rule"] = {"threshold": passing[0] if passing else None}
    return rows


def check_report(report: dict, path: str, lowest: float) -> None:
    """SystemExit naming ``path`` unless it is a both-views pairs report made with every pair found."""
    if report.get("pairs") is None or report.get("given_anchor_box"):
        raise SystemExit(f"{path}: not a report of both views of pairs (make it with --pairs, without --given-anchor-box)")
    set_to = [o.split("=", 1)[1] for o in report.get("overrides", []) if o.split("=", 1)[0] == "pair_min_confidence"]
    if not set_to or float(set_to[-1]) > lowest:
        raise SystemExit(f"{path}: made without --set pair_min_confidence=1e-9 (or at most {lowest:g}), so pairs "
                         "under the shipped threshold were not found and their scores are not their views'")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("standard", help="pairs report of the present objects' prompts")
    p.add_argument("absent", help="pairs report of absent objects' prompts")
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.05, 0.1, 0.15, 0.2, 0.25, 0.3])
    p.add_argument("--share", type=float, default=0.75)
    args = p.parse_args()
    records = []
    for path in (args.standard, args.absent):
        with open(path) as f:
            report = json.load(f)
        check_report(report, path, min(args.thresholds))
        records.append(report["records"])
    rows = sweep(*records, args.thresholds, args.share)
    rule = rows.pop("rule")["threshold"]
    for name, row in rows.items():
        print(f"{name:8s} " + "  ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print(f"rule ({args.share:g} of absent pairs without a box): "
          + ("no threshold of the grid" if rule is None else f"pair_min_confidence = {rule:g}"))


if __name__ == "__main__":
    main()
