"""``horyon bench evaluate``: throughput of scoring external poses (VSD rendering included) on lmo-s2.

Poses are the ground truth perturbed by a random rotation and translation (so no metric takes a
shortcut on most pairs), written as predictions.csv and scored by the same runner as
``horyon evaluate --poses``. Target: ≥ 20 pairs/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

NAME = "evaluate"
HELP = "pairs/s of scoring external poses with the BOP metrics (VSD rendering included) on lmo-s2"
TARGET_PAIRS_PER_S = 20.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", required=True, help="BOP dataset folder (e.g. lmo-s2)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--n", type=int, default=300, help="pairs to score (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise-deg", type=float, default=5.0, help="rotation perturbation of the GT, degrees (std)")
    parser.add_argument("--noise-mm", type=float, default=10.0, help="translation perturbation of the GT, mm (std)")


def perturbed_gt_poses(dataset, pairs, seed: int, noise_deg: float, noise_mm: float) -> dict[int, np.ndarray]:
    """pair_id → T_A→Q (mm): the GT relative pose with the query pose perturbed about the object."""
    from scipy.spatial.transform import Rotation

    from horyon.evaluate.sanity import gt_a2q_mm

    rng = np.random.default_rng(seed)
    poses = {}
    for p in pairs:
        T_a = dataset.instances(p.scene_a, p.im_a)[p.inst_a].T_m2c_mm
        T_q = dataset.instances(p.scene_q, p.im_q)[p.inst_q].T_m2c_mm
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(np.radians(noise_deg) * rng.normal(size=3)).as_matrix()
        D[:3, 3] = noise_mm * rng.normal(size=3)
        poses[p.pair_id] = D @ gt_a2q_mm(T_a, T_q)
    return poses


def run(args: argparse.Namespace) -> int:
    from horyon.data.bop import BopDataset
    from horyon.data.pairs import make_pairs, write_pairs
    from horyon.errors import HoryonInputError
    from horyon.evaluate.runner import EvalOptions, read_per_pair, run_evaluation, write_predictions

    root = Path(args.dataset)
    if not root.is_dir():
        raise HoryonInputError(f"bench evaluate: dataset not found at {root} (pass --dataset)")
    dataset = BopDataset(root, split=args.split)
    pairs = make_pairs(dataset, args.n, seed=args.seed)
    with tempfile.TemporaryDirectory(prefix="horyon-bench-eval-") as tmp:
        tmp = Path(tmp)
        write_pairs(tmp / "pairs.csv", pairs)
        write_predictions(tmp / "predictions.csv", perturbed_gt_poses(dataset, pairs, args.seed, args.noise_deg, args.noise_mm))
        opts = EvalOptions(
            dataset=root, pairs=tmp / "pairs.csv", out=tmp / "out", poses=tmp / "predictions.csv",
            split=args.split, progress=False,
        )
        t0, c0 = time.perf_counter(), time.process_time()
        results = run_evaluation(opts, dataset=dataset)
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
        per_pair = [float(r["seconds"]) for r in read_per_pair(tmp / "out" / "per_pair.csv")]
    rate = len(pairs) / elapsed
    median = float(np.median(per_pair))
    print(f"dataset {root} ({args.split}), {len(pairs)} pairs, GT perturbed by {args.noise_deg} deg / {args.noise_mm} mm")
    print(f"AR {results['AR']:.1f}  ADD {results['ADD']:.1f}  (AR_VSD {results['AR_VSD']:.1f}, "
          f"AR_MSSD {results['AR_MSSD']:.1f}, AR_MSPD {results['AR_MSPD']:.1f})")
    print(f"end to end (reading, model set-up, VSD rendering, CSV): {elapsed:.2f} s = {rate:.1f} pairs/s")
    print(f"median per pair (read + score + write): {1000 * median:.1f} ms = {1 / median:.1f} pairs/s steady state")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"process CPU time {cpu:.2f} s = {len(pairs) / cpu:.1f} pairs per CPU-second "
          f"({os.cpu_count()} cores, load average {load:.1f}: wall-clock figures drop when others share the cores)")
    verdict = "meets" if rate >= TARGET_PAIRS_PER_S else "MISSES"
    print(f"target >= {TARGET_PAIRS_PER_S:.0f} pairs/s end to end: {verdict}")
    return 0
