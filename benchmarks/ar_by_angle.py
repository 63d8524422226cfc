"""AR of `horyon evaluate` runs by how far the object turns between the two views.

The angle of a pair is the geodesic angle of the ground-truth relative rotation R_q · R_aᵀ (the
object's rotation in the query camera against the anchor's), in degrees. Large viewpoint changes are
where matching is hardest (the YCB-Video pairs of issue #17 are 48–180° apart):

    python benchmarks/ar_by_angle.py ../shared/data/lmo-s2 RUNS/horyon_oracle_oracle RUNS/xfeat_oracle_oracle
    python benchmarks/ar_by_angle.py data/synth-val --split train RUN ...

Each RUN is an OUTDIR of `horyon evaluate` (its per_pair.csv); a failed pair scores 0, as in the run.
The runs must hold the same pairs (one pairs.csv), since their rows share one "pairs" count per bin.
Prints a markdown table: pairs and mean AR (×100) per angle bin, one row per run.
"""

from __future__ import annotations

import argparse
import csv
from itertools import pairwise
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from horyon.data.bop import BopDataset

BINS_DEG = (0, 30, 60, 90, 120, 180)


def rotation_angle_deg(R_a: np.ndarray, R_q: np.ndarray) -> float:
    """Geodesic angle (degrees) of R_q · R_aᵀ for two 3×3 rotations."""
    R = np.asarray(R_q, np.float64) @ np.asarray(R_a, np.float64).T
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))  # not arccos((tr − 1)/2): exact near 0°


def pair_angles(ds: BopDataset, rows: list[dict]) -> np.ndarray:
    """The relative rotation angle (degrees) of each per_pair.csv row."""
    instances: dict[tuple[int, int], list] = {}

    def rotation(scene: str, im: str, inst: str) -> np.ndarray:
        key = (int(scene), int(im))
        if key not in instances:
            instances[key] = ds.instances(*key)
        return instances[key][int(inst)].T_m2c_mm[:3, :3]

    return np.array([rotation_angle_deg(rotation(r["scene_a"], r["im_a"], r["inst_a"]),
                                        rotation(r["scene_q"], r["im_q"], r["inst_q"])) for r in rows])


def by_angle(ar: np.ndarray, angle_deg: np.ndarray, bins: tuple[int, ...] = BINS_DEG) -> list[tuple[int, float]]:
    """(pairs, mean AR) per bin [bins[i], bins[i + 1]); the last bin includes its upper edge."""
    which = np.clip(np.digitize(angle_deg, bins) - 1, 0, len(bins) - 2)
    return [(int((which == b).sum()), float(ar[which == b].mean()) if (which == b).any() else float("nan"))
            for b in range(len(bins) - 1)]


PAIR_KEY = ("scene_a", "im_a", "inst_a", "scene_q", "im_q", "inst_q")


def read_runs(runs: list[Path]) -> list[list[dict]]:
    """Each run's per_pair.csv rows; SystemExit naming the run when its pairs are not the first run's."""
    out, first_pairs = [], None
    for run in runs:
        with open(run / "per_pair.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        pairs = sorted(tuple(r[k] for k in PAIR_KEY) for r in rows)
        first_pairs = pairs if first_pairs is None else first_pairs
        if pairs != first_pairs:
            raise SystemExit(f"{run / 'per_pair.csv'}: its pairs are not those of {runs[0] / 'per_pair.csv'} "
                             "(compare runs of one pairs.csv)")
        out.append(rows)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", type=Path)
    p.add_argument("runs", type=Path, nargs="+", help="horyon evaluate OUTDIRs")
    p.add_argument("--split", default="test")
    p.add_argument("--models", default="models_eval")
    args = p.parse_args()
    ds = BopDataset(args.dataset, split=args.split, models=args.models)
    header = " | ".join(f"{a}–{b}°" for a, b in pairwise(BINS_DEG))
    print(f"| run | {header} | all |\n|---|" + "---|" * len(BINS_DEG))
    counts: list[int] = []
    for run, rows in zip(args.runs, read_runs(args.runs), strict=True):
        ar = np.array([float(r["ar"] or 0.0) for r in rows])
        cells = by_angle(ar, pair_angles(ds, rows))
        counts = [n for n, _ in cells]
        print(f"| {run.name} | " + " | ".join(f"{100 * m:.1f}" for _, m in cells) + f" | {100 * ar.mean():.2f} |")
    print("| pairs | " + " | ".join(str(n) for n in counts) + f" | {sum(counts)} |")


if __name__ == "__main__":
    main()
