"""Build docs/RESULTS.md (and the README table) from `horyon evaluate` OUTDIRs.

Usage:
    python benchmarks/results_table.py RUNS_DIR [--synthetic SYN_DIR] [--out docs/RESULTS.md] [--readme README.md]

RUNS_DIR holds one OUTDIR per row, named as in ROWS below (`benchmarks/lmo_table.sh` makes them).
Each row reads OUTDIR/results.json and OUTDIR/per_pair.csv; a missing OUTDIR is listed as not run.
Seconds per pair are the median wall time of a pair in per_pair.csv (method + scoring).
The localisation tables read the `horyon bench localise --json` reports RUNS_DIR/localise_*.json
(the pair table: localise_pairs.json, and localise_pairs_half.json with the anchor box given).
The sentence on unseen synthetic objects reads SYN_DIR/localise_{standard,misleading,absent,unknown}.json
(`benchmarks/loc_val_reports.sh SYN_DIR` makes them); a missing report is named as not run.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path

from horyon.io.images import atomic_write_text

PROMPT_TYPES = ("standard", "generic", "no_name", "misleading")


def _run_name(crop: str, ptype: str) -> str:
    return f"horyon_{crop}_predicted" + ("" if ptype == "standard" else f"_{ptype}")


# (OUTDIR name, method label, crop, mask, prompt type)
ROWS = [
    ("sift_oracle_oracle", "SIFT†", "oracle", "oracle", "standard"),
    ("xfeat_norefine_oracle_oracle", "XFeat†, no ICP", "oracle", "oracle", "standard"),
    ("xfeat_oracle_oracle", "XFeat†", "oracle", "oracle", "standard"),
    ("horyon_norefine_oracle_oracle", "Horyon-lite, no ICP", "oracle", "oracle", "standard"),
    ("horyon_dense_oracle_oracle", "Horyon-lite, dense matches only", "oracle", "oracle", "standard"),
    ("horyon_oracle_oracle", "Horyon-lite", "oracle", "oracle", "standard"),
    ("horyon_oracle_predicted", "Horyon-lite", "oracle", "predicted", "standard"),
    *((_run_name("self", p), "Horyon-lite", "self", "predicted", p) for p in PROMPT_TYPES),
]
ABLATION = {crop: [(_run_name(crop, p), p) for p in PROMPT_TYPES] for crop in ("oracle", "self")}
# (report file, label) of the localisation table
LOCALISE = [
    ("localise_standard.json", "standard"), ("localise_generic.json", "generic"), ("localise_no_name.json", "no_name"),
    ("localise_misleading.json", "misleading"), ("localise_absent.json", "objects not in the scene"),
]
BEGIN, END = "<!-- results-table:begin -->", "<!-- results-table:end -->"


def _load(outdir: Path) -> dict | None:
    res = outdir / "results.json"
    if not res.is_file():
        return None
    data = json.loads(res.read_text())
    with (outdir / "per_pair.csv").open() as fh:
        secs = [float(r["seconds"]) for r in csv.DictReader(fh)]
    data["seconds_median"] = statistics.median(secs) if secs else None
    return data


def _f(x: float | None, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def main_table(runs: Path) -> str:
    lines = [
        "| Method | Crop | Mask | Prompt | AR | AR_VSD | AR_MSSD | AR_MSPD | ADD(S)-0.1d | mIoU | failed | s / pair |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, label, crop, mask, ptype in ROWS:
        r = _load(runs / name)
        if r is None:
            lines.append(f"| {label} | {crop} | {mask} | {ptype} | not run | | | | | | | |")
            continue
        lines.append(
            f"| {label} | {crop} | {mask} | {ptype} | {_f(r['AR'])} | {_f(r['AR_VSD'])} | {_f(r['AR_MSSD'])} | {_f(r['AR_MSPD'])} "
            f"| {_f(r['ADD'])} | {_f(r.get('mIoU'))} | {r['n_failed']}/{r['n_pairs']} | {_f(r['seconds_median'], 2)} |"
        )
    return "\n".join(lines)


def ablation_table(runs: Path, crop: str) -> str:
    lines = ["| Prompt type | AR | ADD(S)-0.1d | mIoU | failed |", "|---|---|---|---|---|"]
    for name, ptype in ABLATION[crop]:
        r = _load(runs / name)
        cells = "not run | | | " if r is None else f"{_f(r['AR'])} | {_f(r['ADD'])} | {_f(r.get('mIoU'))} | {r['n_failed']}/{r['n_pairs']}"
        lines.append(f"| {ptype} | {cells} |")
    return "\n".join(lines)


def localise_table(runs: Path) -> str:
    lines = ["| Prompts | instances | recall@0.5 | mean IoU | no box | box elsewhere | s / image |", "|---|---|---|---|---|---|---|"]
    per_object: dict[str, dict[str, str]] = {}
    names: dict[str, str] = {}  # from the first report: an absent-prompt table names other objects
    for fname, label in LOCALISE:
        path = runs / fname
        if not path.is_file():
            lines.append(f"| {label} | not run | | | | | |")
            continue
        rep = json.loads(path.read_text())
        s = rep["summary"]
        lines.append(f"| {label} | {s['instances']} | {s['recall']:.3f} | {s['mean_iou']:.3f} | {s['no_box']:.3f} "
                     f"| {s['box_elsewhere']:.3f} | {s['median_s']:.3f} |")
        for obj, o in rep["per_object"].items():
            names.setdefault(obj, o["name"])
            per_object.setdefault(obj, {})[label] = f"{o['recall']:.2f} / {o['no_box']:.2f}"
    if per_object:
        labels = [label for f, label in LOCALISE if (runs / f).is_file()]
        lines += ["", "Per object, recall@0.5 / no-box share:", "", "| Object | " + " | ".join(labels) + " |",
                  "|---|" + "---|" * len(labels)]
        for obj, cells in per_object.items():
            lines.append(f"| {obj}: {names[obj]} | " + " | ".join(cells.get(lb, "–") for lb in labels) + " |")
    return "\n".join(lines)


def pairs_table(runs: Path) -> str:
    """Both views of each pair localised together (`bench localise --pairs`), and the half-known case."""
    lines = ["| Views localised | pairs | recall@0.5 per view | both views found (IoU ≥ 0.5) | both returned a box "
             "| s / view |", "|---|---|---|---|---|---|"]
    for fname, label in (("localise_pairs.json", "both, chosen together"),
                         ("localise_pairs_half.json", "query only, anchor box given")):
        path = runs / fname
        if not path.is_file():
            lines.append(f"| {label} | not run | | | | |")
            continue
        rep = json.loads(path.read_text())
        s, ps = rep["summary"], rep.get("pair_summary")
        n = ps["pairs"] if ps else s["instances"]
        both = (f"{ps['both_found']:.3f}", f"{ps['both_returned']:.3f}") if ps else ("–", "–")
        lines.append(f"| {label} | {n} | {s['recall']:.3f} | {both[0]} | {both[1]} | {s['median_s']:.3f} |")
    return "\n".join(lines)


def pair_threshold_phrase(runs: Path) -> str:
    """The pair decision's threshold as the self-crop run recorded it (its config.json), or '' when not run."""
    path = runs / _run_name("self", "standard") / "config.json"
    if not path.is_file():
        return ""
    options = json.loads(path.read_text())["method_config"]["localiser"]["options"]
    if options.get("pair_min_confidence") is None:
        return f" (the pair's confidence against the single-view threshold, {options['min_region_confidence']:g})"
    return (f" (the pair's confidence against its own threshold, {options['pair_min_confidence']:g}: "
            "docs/MODEL_CARD.md, \"One threshold per decision\")")


SYNTHETIC = (("standard", "recall {} with standard prompts"), ("misleading", "{} with misleading ones"),
             ("absent", "no box for {} of absent-object prompts"),
             ("unknown", "recall {} when the objects' names are nouns its training never saw"))


def synthetic_sentence(syn: Path | None) -> str:
    """The localiser on unseen synthetic objects, from the `bench localise` reports in ``syn``."""
    parts, instances, missing = [], None, []
    for name, phrase in SYNTHETIC:
        path = None if syn is None else syn / f"localise_{name}.json"
        if path is None or not path.is_file():
            missing.append(name)
            continue
        s = json.loads(path.read_text())["summary"]
        instances = instances or s["instances"]
        parts.append(phrase.format(f"{s['no_box' if name == 'absent' else 'recall']:.3f}"))
    where = "`data/loc-val`" + (f", {instances} instances" if instances else "")
    text = f"The same localiser on unseen synthetic objects ({where}; reports in `{syn}`): " if syn else \
        "The same localiser on unseen synthetic objects (`data/loc-val`): "
    text += ", ".join(parts) if parts else "not run"
    if missing and parts:
        text += f" ({', '.join(missing)}: not run)"
    return text + (" (`benchmarks/loc_val_reports.sh`, `benchmarks/unknown_names.py` for the unknown names; "
                   "docs/MODEL_CARD.md, \"The localiser\").")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/RESULTS.md"))
    ap.add_argument("--readme", type=Path, default=None, help="also replace the table between markers in this file")
    ap.add_argument("--synthetic", type=Path, default=None, help="the `bench localise` reports on data/loc-val")
    args = ap.parse_args()
    table = main_table(args.runs)
    text = "\n".join(
        [
            "# Results on lmo-s2 (Linemod-Occluded scene 2, dev half)",
            "",
            "500 anchor/query pairs from `horyon pairs --dataset ../shared/data/lmo-s2 --n 500 --seed 0` "
            "(min visible fraction 0.5 in both views). BOP'19 AR (mean of VSD, MSSD, MSPD recalls), "
            "ADD(S)-0.1d and mIoU of the predicted masks over both views, all in percent; a failed pair "
            "scores 0 and is counted. Depth is rendered from the ground truth (see the dataset README). "
            "Made by `benchmarks/lmo_table.sh` then `python benchmarks/results_table.py RUNS`. Every method runs "
            "with the package defaults (Horyon-lite: the shipped checkpoint, dense matches in both directions without "
            "a cap plus XFeat† matches inside the same masks; docs/MODEL_CARD.md, "
            "\"Inference settings\" and \"Sparse matches added\"; every method: SC² registration with 512 seeds, "
            "inlier threshold 10 mm, at most a tenth of the object's extent, then point-to-plane ICP on the masked "
            "depth of both views wherever a mask is known (at the threshold on anchor points of a 4 mm grid, then "
            "at half of it on all the points of the 2 mm grid), from each registration's three best distinct "
            "hypotheses (Horyon-lite: of all matches, of the dense ones, of the dense ones that are mutual nearest "
            "neighbours and of the XFeat† ones), keeping the pose "
            "whose ICP fitness, less its free-space violations (the share of object points it puts in front of the "
            "other view's measured depth), plus half its match support (the share of its registration's matches "
            "that are its inliers), is highest, docs/REGISTRATION.md). "
            "Rows marked \"no ICP\" set `refine.method=none` (the pipeline before "
            "the refinement); \"dense matches only\" sets `correspondences.sparse=none`. Because lmo-s2's object "
            "depth is rendered, the refinement gains more here than it can on sensor depth (docs/REGISTRATION.md). "
            "Seconds per pair are wall times of runs that shared the 2 CPUs with other runs; `horyon bench "
            "pipeline` measures speed.",
            "",
            table,
            "",
            "## Prompt ablation (Horyon-lite, predicted mask)",
            "",
            "Self crop: the offline localiser (docs/MODEL_CARD.md, \"The localiser\") finds the object from the prompt "
            "in both whole images: the region scorer ranks the depth proposals of each view, the pair of regions is "
            "chosen among each view's four best by text, appearance and metric size together (docs/MODEL_CARD.md, "
            "\"Metric size in the cross-view choice\"), and both views are found or not "
            f"found together{pair_threshold_phrase(args.runs)}.",
            "",
            ablation_table(args.runs, "self"),
            "",
            "Oracle crop:",
            "",
            ablation_table(args.runs, "oracle"),
            "",
            "## Localisation (`horyon bench localise --frames 20`, one thread)",
            "",
            "Box recall@0.5 against the box of each instance's visible mask (visible fraction ≥ 0.5), the share of "
            "instances with no box returned and with a box elsewhere (IoU < 0.5), median seconds per image. "
            "\"Objects not in the scene\" asks for `benchmarks/lmo-absent-prompts.json` (no box is the right answer).",
            "",
            localise_table(args.runs),
            "",
            "Both views of the first 150 pairs, as the pipeline localises them (`horyon bench localise --pairs "
            "RUNS/pairs.csv --limit 150 [--given-anchor-box]`); \"both views found\" is the share of pairs the pose "
            "stage can use:",
            "",
            pairs_table(args.runs),
            "",
            synthetic_sentence(args.synthetic),
            "",
        ]
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, text)
    print(text)
    if args.readme is not None:
        readme = args.readme.read_text()
        if BEGIN in readme and END in readme:
            head, rest = readme.split(BEGIN, 1)
            _, tail = rest.split(END, 1)
            atomic_write_text(args.readme, f"{head}{BEGIN}\n{table}\n{END}{tail}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
