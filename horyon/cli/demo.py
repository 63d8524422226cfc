"""``horyon demo``: estimate the relative pose of a prompted object between two shipped synthetic RGB-D
views (offline, CPU), print it next to the ground truth with its errors and AR, and save pictures."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from horyon.data.prompts import PROMPT_TYPES
from horyon.pipeline.registry import CORRESPONDENCES, DEFAULT_METHOD

DEMO_SPLIT = "train"


def demo_data_dir() -> Path:
    """The tiny sample made by `horyon synth` that ships inside the package (see docs/SYNTH.md)."""
    from importlib.resources import files

    return Path(str(files("horyon") / "assets" / "demo"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the best offline method on a shipped anchor/query pair and save pictures",
        description="Offline demo on a tiny synthetic sample that ships with horyon: estimates T_A→Q of the "
        "prompted object, prints it with the ground truth, rotation/translation errors and the pair's AR, "
        "and writes the overlay and matches pictures.",
    )
    p.add_argument("--out", default="./horyon-demo", help="folder for the pictures (default ./horyon-demo)")
    p.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(CORRESPONDENCES), help=f"pose method (default {DEFAULT_METHOD})")
    p.add_argument("--prompt-type", default="standard", choices=PROMPT_TYPES,
                   help="which prompt variant to give the method (default standard)")
    p.add_argument("--pair", type=int, default=0, help="pair_id in the sample's pairs.csv (default 0)")
    p.add_argument("--data", help="a folder written by `horyon synth` to use instead of the shipped sample")
    p.add_argument("--split", default=DEMO_SPLIT, help=f"split folder of --data (default {DEMO_SPLIT})")
    p.set_defaults(func=run)


def _fmt(T) -> str:
    return "\n".join("    [" + "  ".join(f"{v:+.4f}" for v in row) + "]" for row in T)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from horyon.data.bop import BopDataset
    from horyon.data.pairs import read_pairs
    from horyon.errors import HoryonInputError
    from horyon.geometry.crop import box_from_mask
    from horyon.core.units import pose_mm_to_m, relative_pose
    from horyon.geometry.pose import rotation_error_deg, translation_error
    from horyon.core.contracts import ViewHint

    t0 = time.perf_counter()
    root = Path(args.data) if args.data else demo_data_dir()
    if not (root / "pairs.csv").is_file():
        where = f"--data {root}" if args.data else f"the shipped sample ({root}); reinstall horyon"
        raise HoryonInputError(f"no pairs.csv in {where}")
    ds = BopDataset(root, split=args.split, models="models")
    pairs = {p.pair_id: p for p in read_pairs(root / "pairs.csv")}
    if args.pair not in pairs:
        raise HoryonInputError(f"--pair {args.pair}: the demo sample has pairs {sorted(pairs)}")
    pair = pairs[args.pair]
    from horyon.pipeline import PoseEstimator, pipeline_config

    anchor, query = ds.frame(pair.scene_a, pair.im_a), ds.frame(pair.scene_q, pair.im_q)
    inst_a = ds.instance(pair.scene_a, pair.im_a, pair.inst_a)
    inst_q = ds.instance(pair.scene_q, pair.im_q, pair.inst_q)
    mask_a = ds.mask(pair.scene_a, pair.im_a, pair.inst_a)
    mask_q = ds.mask(pair.scene_q, pair.im_q, pair.inst_q)
    prompt = ds.prompts()[pair.obj_id][args.prompt_type]
    hint_a = ViewHint(box_xywh=tuple(float(v) for v in box_from_mask(mask_a)), mask=mask_a)
    hint_q = ViewHint(box_xywh=tuple(float(v) for v in box_from_mask(mask_q)), mask=mask_q)
    print(f"horyon demo: method {args.method} (oracle crop + mask), prompt {prompt!r}")
    print(f"  anchor {anchor.name}, query {query.name} ({anchor.width}x{anchor.height}, synthetic, shipped sample)")

    method = PoseEstimator(pipeline_config(args.method, crop="oracle", mask="oracle"))
    t1 = time.perf_counter()
    est = method.estimate(anchor, query, prompt, hint_a, hint_q)
    t_est = time.perf_counter() - t1

    T_gt = pose_mm_to_m(relative_pose(inst_a.T_m2c_mm, inst_q.T_m2c_mm))
    print("  ground truth T_A→Q (m):")
    print(_fmt(T_gt))
    out = Path(args.out)
    if est.success:
        T_est = np.asarray(est.T_a2q_m, np.float64)
        centre_a_m = inst_a.T_m2c_mm[:3, 3] / 1000.0  # object origin in the anchor camera
        r_err = rotation_error_deg(T_est[:3, :3], T_gt[:3, :3])
        t_err_mm = 1000.0 * translation_error(T_est, T_gt, at=centre_a_m)
        print(f"  estimated T_A→Q (m), {est.n_matches} matches, {est.n_inliers} inliers, {t_est:.1f} s:")
        print(_fmt(T_est))
        print(f"  rotation error {r_err:.2f} deg, translation error {t_err_mm:.1f} mm (at the object centre)")
        ar = _pair_ar(ds, pair, inst_a, inst_q, T_est, query)
        print(f"  pair AR {ar.ar:.3f} (VSD {ar.vsd_recall:.2f}, MSSD {ar.mssd_recall:.2f}, MSPD {ar.mspd_recall:.2f}), "
              f"ADD(S)-0.1d {'correct' if ar.add_correct else 'wrong'}")
    else:
        print(f"  the method failed on this pair: {est.reason} (scores 0 on every metric)")
    from horyon.viz import save_pair_pictures

    written = save_pair_pictures(out, "demo", anchor, query, est, model_mesh_mm=ds.model_mesh(pair.obj_id, "full"),
                                 T_a_m2c_mm=inst_a.T_m2c_mm, T_gt_a2q_m=T_gt, anchor_mask=mask_a, query_mask=mask_q)
    print("  wrote " + ", ".join(str(p) for p in written))
    print(f"  total {time.perf_counter() - t0:.1f} s")
    return 0


def _pair_ar(ds, pair, inst_a, inst_q, T_est_m, query):
    """BOP scores of the estimate (T_A→Q in metres) for the query instance."""
    from horyon.core.units import pose_m_to_mm
    from horyon.evaluate.scoring import ObjectEvalModel, score_pose

    model = ObjectEvalModel.from_parts(ds.model_mesh(pair.obj_id), ds.object_info(pair.obj_id))
    T_mm = pose_m_to_mm(T_est_m)
    depth_mm = ds.depth_mm(pair.scene_q, pair.im_q)
    return score_pose(model, T_mm @ inst_a.T_m2c_mm, inst_q.T_m2c_mm, depth_mm, query.intrinsics.K, query.width)
