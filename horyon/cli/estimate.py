"""``horyon estimate``: T_A→Q of a prompted object between two RGB-D frames given as plain files."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from horyon.core.units import pose_m_to_mm, pose_mm_to_m, relative_pose
from horyon.errors import HoryonInputError
from horyon.pipeline.arguments import add_method_arguments, config_from_args
from horyon.pipeline.registry import AUTO


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate the relative pose T_A->Q of an object between two RGB-D frames",
        description="Estimate T_A->Q (object points in A's camera -> Q's camera) from two RGB-D frames. "
        "Exit code 0 on success, 1 when no pose was found (result.json says why), 2 on bad input.",
    )
    io = p.add_argument_group("inputs")
    for side in ("anchor", "query"):
        io.add_argument(f"--{side}-rgb", required=True, type=Path, help=f"{side} colour image (PNG/JPG)")
        io.add_argument(f"--{side}-depth", required=True, type=Path, help=f"{side} depth PNG (uint16, see --depth-scale)")
    io.add_argument("--intrinsics", required=True, type=Path, help="JSON with BOP 'cam_K' or fx, fy, cx, cy (anchor, and query unless --query-intrinsics)")
    io.add_argument("--query-intrinsics", type=Path, help="JSON intrinsics of the query camera when it differs")
    io.add_argument("--depth-scale", type=float,
                    help="millimetres per depth unit (BOP depth_scale); default: the intrinsics file's depth_scale, else 1.0 = mm")
    io.add_argument("--prompt", required=True, help="text naming the object, e.g. 'yellow rubber duck'")
    for side in ("anchor", "query"):
        io.add_argument(f"--{side}-box", help=f"object box in the {side} image: x,y,w,h (pixels)")
        io.add_argument(f"--{side}-mask", type=Path, help=f"object mask PNG for the {side} image (non-zero = object)")
    add_method_arguments(p.add_argument_group("method"), crop_default=AUTO, mask_default=AUTO)
    o = p.add_argument_group("outputs")
    o.add_argument("--out", type=Path, help="write the result JSON here")
    o.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    o.add_argument("--viz", type=Path, help="write pictures (overlay, matches, masks) into this folder")
    o.add_argument("--model-mesh", type=Path, help="object mesh (PLY, mm) drawn in the overlay; needs --anchor-pose")
    o.add_argument("--anchor-pose", type=Path, help="JSON model->anchor-camera pose in mm (BOP cam_R_m2c/cam_t_m2c or T_m2c_mm 4x4)")
    o.add_argument("--query-pose", type=Path, help="JSON model->query-camera pose in mm: draws the ground truth too")
    p.set_defaults(func=run)


def parse_box(text: str, arg: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(v) for v in parts)
    except ValueError:
        vals = ()
    if len(vals) != 4:
        raise HoryonInputError(f"{arg}: expected x,y,w,h (4 comma-separated numbers), got {text!r}")
    return vals  # type: ignore[return-value]


def read_pose_mm(path: Path, arg: str) -> np.ndarray:
    """A model→camera pose (mm) from JSON: {"cam_R_m2c": 9 values, "cam_t_m2c": 3} or {"T_m2c_mm": 4x4}."""
    from horyon.geometry.pose import check_pose, make_pose

    if not path.is_file():
        raise HoryonInputError(f"{arg}: file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise HoryonInputError(f"{arg} {path}: not valid JSON: {exc}") from exc
    if isinstance(data, dict) and "T_m2c_mm" in data:
        return check_pose(np.asarray(data["T_m2c_mm"], dtype=np.float64), f"{arg} {path}")
    if isinstance(data, dict) and "cam_R_m2c" in data and "cam_t_m2c" in data:
        R, t = np.asarray(data["cam_R_m2c"], dtype=np.float64), np.asarray(data["cam_t_m2c"], dtype=np.float64)
        if R.size != 9 or t.size != 3:
            raise HoryonInputError(f"{arg} {path}: cam_R_m2c needs 9 values and cam_t_m2c 3")
        return make_pose(R.reshape(3, 3), t)
    raise HoryonInputError(f"{arg} {path}: expected 'T_m2c_mm' (4x4) or 'cam_R_m2c' + 'cam_t_m2c' (mm)")


def check_writable(path: Path, arg: str) -> None:
    """Fail before the work when ``path`` (a file, or a folder for pictures) cannot be written."""
    import os

    folder = path if arg == "--viz" and path.is_dir() else path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # the first existing ancestor: missing folders are created later
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise HoryonInputError(f"{arg} {path}: cannot write there ({folder} is not a writable folder)")


SENSOR_RANGE_M = (0.1, 10.0)  # what RGB-D sensors measure


def check_depth_range(depth_m: np.ndarray, what: str, scale_mm: float) -> None:
    """Refuse depth whose median valid value lies outside :data:`SENSOR_RANGE_M`: a wrong unit would
    give a confident pose with the translation scaled by it. The message names the scale that fits."""
    valid = depth_m[np.isfinite(depth_m) & (depth_m > 0)]
    if valid.size == 0:
        return  # no depth at all: the pipeline reports it per view
    median = float(np.median(valid))
    lo, hi = SENSOR_RANGE_M
    if lo <= median <= hi:
        return
    fits = [f for f in (10.0, 100.0, 1000.0, 0.1, 0.01, 0.001) if 0.3 <= median * f <= 3.0]
    hint = f"; --depth-scale {scale_mm * fits[0]:g} would make it {median * fits[0]:.2f} m" if fits else ""
    raise HoryonInputError(
        f"{what}: median depth {median:.4g} m with --depth-scale {scale_mm:g} mm per unit is outside what RGB-D "
        f"sensors measure ({lo:g}–{hi:g} m){hint}"
    )


def depth_scale_mm(given: float | None, intrinsics_path: Path) -> float:
    """``--depth-scale``, else the camera file's ``depth_scale`` (BOP: YCB-V and T-LESS use 0.1), else 1.0;
    a given scale that disagrees with the file's is refused."""
    from horyon.core.frame import depth_scale_in_json

    in_file = depth_scale_in_json(intrinsics_path)
    if given is not None and in_file is not None and abs(given - in_file) > 1e-9 * max(given, in_file):
        raise HoryonInputError(
            f"--depth-scale {given:g} disagrees with depth_scale {in_file:g} in {intrinsics_path}; give one of them"
        )
    if given is not None and not given > 0:
        raise HoryonInputError(f"--depth-scale must be > 0, got {given:g}")
    return given if given is not None else (in_file if in_file is not None else 1.0)


def _load_frame(side: str, args: argparse.Namespace, intrinsics_path: Path):
    from horyon.io.images import read_depth_m, read_rgb
    from horyon.core.frame import Intrinsics, RGBDFrame

    rgb_path, depth_path = getattr(args, f"{side}_rgb"), getattr(args, f"{side}_depth")
    rgb = read_rgb(rgb_path)
    scale = depth_scale_mm(args.depth_scale, intrinsics_path)
    depth = read_depth_m(depth_path, scale)
    check_depth_range(depth, f"--{side}-depth {depth_path}", scale)
    if rgb.shape[:2] != depth.shape:
        raise HoryonInputError(
            f"--{side}-rgb {rgb_path} is {rgb.shape[1]}x{rgb.shape[0]} but --{side}-depth {depth_path} is "
            f"{depth.shape[1]}x{depth.shape[0]}; they must have the same size"
        )
    K = Intrinsics.from_json(intrinsics_path, width=rgb.shape[1], height=rgb.shape[0])
    try:
        return RGBDFrame(rgb, depth, K, name=side)
    except HoryonInputError as exc:
        raise HoryonInputError(f"{side} ({rgb_path}, {depth_path}, {intrinsics_path}): {exc}") from exc


def _load_mask(side: str, args: argparse.Namespace, shape: tuple[int, int]) -> np.ndarray | None:
    from horyon.io.images import read_mask

    path = getattr(args, f"{side}_mask")
    if path is None:
        return None
    mask = read_mask(path, shape)
    if not mask.any():
        raise HoryonInputError(f"--{side}-mask {path}: the mask is empty (no non-zero pixel)")
    return mask


def result_dict(estimate, args: argparse.Namespace, crop: str, mask: str) -> dict:
    """The JSON written by ``--out``: pose in metres and mm, matches, inliers, timings."""
    T_m = np.asarray(estimate.T_a2q_m, dtype=np.float64)
    T_mm = pose_m_to_mm(T_m)
    as_list = lambda a: None if a is None else np.asarray(a).tolist()  # noqa: E731
    return {
        "success": bool(estimate.success),
        "reason": estimate.reason,
        "method": args.method,
        "crop": crop,
        "mask": mask,
        "prompt": args.prompt,
        "T_a2q_m": T_m.tolist(),
        "T_a2q_mm": T_mm.tolist(),
        "n_matches": int(estimate.n_matches),
        "n_inliers": int(estimate.n_inliers),
        "inlier_threshold_m": estimate.inlier_threshold_m,
        "low_confidence": estimate.low_confidence,
        "refined": bool(estimate.refined),
        "timings_s": {k: round(float(v), 6) for k, v in estimate.timings_s.items()},
        "boxes_xywh": None if estimate.boxes is None else {"anchor": list(estimate.boxes[0]), "query": list(estimate.boxes[1])},
        "matches": {
            "anchor_uv": as_list(estimate.matches_anchor_uv),
            "query_uv": as_list(estimate.matches_query_uv),
            "inlier": as_list(estimate.inliers),
        },
        "inputs": {
            k: str(getattr(args, k))
            for k in ("anchor_rgb", "anchor_depth", "query_rgb", "query_depth", "intrinsics", "query_intrinsics", "anchor_mask", "query_mask")
            if getattr(args, k) is not None
        },
    }


def to_json(result: dict) -> str:
    """One top-level key per line, values compact (matrices and match lists stay readable)."""
    body = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in result.items())
    return "{\n" + body + "\n}\n"


def run(args: argparse.Namespace) -> int:
    from horyon.io.images import atomic_write_text
    from horyon.pipeline import ViewHint, auto_crop, auto_mask, estimate_pose

    if not args.prompt.strip():
        raise HoryonInputError("--prompt is empty: name the object, e.g. 'yellow rubber duck'")
    for arg, path in (("--out", args.out), ("--viz", args.viz)):
        if path is not None:
            check_writable(path, arg)
    if args.out is not None and args.out.exists() and not args.overwrite:
        raise HoryonInputError(f"--out {args.out} exists; pass --overwrite to replace it")
    if args.model_mesh is not None and args.anchor_pose is None:
        raise HoryonInputError("--model-mesh needs --anchor-pose (where the model sits in the anchor camera)")
    if args.query_pose is not None and args.anchor_pose is None:
        raise HoryonInputError("--query-pose needs --anchor-pose (the ground truth T_A->Q is T_Q · T_A^-1)")
    anchor = _load_frame("anchor", args, args.intrinsics)
    query = _load_frame("query", args, args.query_intrinsics or args.intrinsics)
    boxes = {s: None if getattr(args, f"{s}_box") is None else parse_box(getattr(args, f"{s}_box"), f"--{s}-box") for s in ("anchor", "query")}
    masks = {s: _load_mask(s, args, f.depth_m.shape) for s, f in (("anchor", anchor), ("query", query))}
    T_a = read_pose_mm(args.anchor_pose, "--anchor-pose") if args.anchor_pose is not None else None
    T_q = read_pose_mm(args.query_pose, "--query-pose") if args.query_pose is not None else None
    mesh = None
    if args.model_mesh is not None:
        from horyon.render.raycast import load_mesh

        mesh = load_mesh(args.model_mesh)

    config = config_from_args(args)
    hints = [ViewHint(boxes[s], masks[s]) for s in ("anchor", "query")]
    crop = auto_crop(*hints) if args.crop == AUTO else args.crop
    mask = auto_mask(*hints) if args.mask == AUTO else args.mask
    if args.crop == AUTO and crop == "self":
        known = [s for s in ("anchor", "query") if boxes[s] is not None or masks[s] is not None]
        print(f"no box for the {' and '.join(s for s in ('anchor', 'query') if s not in known)}: localising "
              f"{args.prompt!r} with the offline localiser (--crop self"
              + (f"; the {known[0]}'s box is kept and its appearance guides the other view)" if known else ")"),
              file=sys.stderr)
    try:
        estimate = estimate_pose(
            anchor, query, args.prompt, boxes["anchor"], boxes["query"], masks["anchor"], masks["query"], config=config
        )
    except HoryonInputError as exc:  # name the CLI arguments behind the API's names
        msg = str(exc)
        for side in ("anchor", "query"):
            msg = msg.replace(f"{side}_box", f"--{side}-box").replace(f"{side}_mask", f"--{side}-mask")
        raise HoryonInputError(msg) from exc
    result = result_dict(estimate, args, crop, mask)
    if args.out is not None:
        if args.out.exists() and not args.overwrite:
            raise HoryonInputError(f"--out {args.out} appeared while running; pass --overwrite to replace it")
        atomic_write_text(args.out, to_json(result))
    if args.viz is not None:
        from horyon.viz import save_pair_pictures

        T_gt = None
        if T_a is not None and T_q is not None:
            T_gt = pose_mm_to_m(relative_pose(T_a, T_q))
        paths = save_pair_pictures(args.viz, "estimate", anchor, query, estimate, mesh, T_a, T_gt, masks["anchor"], masks["query"])
        print("pictures: " + ", ".join(str(p) for p in paths))
    t = np.asarray(estimate.T_a2q_m)[:3, 3] * 1000.0
    timing = " ".join(f"{k}={v:.3f}s" for k, v in estimate.timings_s.items())
    if estimate.success:
        print(f"success: {estimate.n_inliers}/{estimate.n_matches} inliers, t = [{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm; {timing}")
        if estimate.low_confidence:
            print(f"warning: low confidence: the pose rests on only {estimate.n_inliers} inliers; check the intrinsics "
                  "and the depth unit", file=sys.stderr)
    else:
        print(f"failed: {estimate.reason}; {timing}", file=sys.stderr)
    if args.out is None:
        print(json.dumps({k: result[k] for k in ("success", "reason", "T_a2q_mm", "n_matches", "n_inliers", "low_confidence")}))
    return 0 if estimate.success else 1
