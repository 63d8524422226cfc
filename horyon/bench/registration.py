"""``horyon bench registration``: robust 3D registration on synthetic object-scale correspondences.

Every method of :func:`horyon.registration.register` and Open3D's
``registration_ransac_based_on_correspondence`` (the reference) run on the *same* sets, trial
by trial interleaved, so CPU load from other processes hits them alike. A trial succeeds when
the method reports success, the rotation error is below 2° and the translation error measured
at the object — ``‖T̂c − Tc‖`` for ``c`` the centroid of A's inlier points — is below 5 mm.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

NAME = "registration"
HELP = "robust 3D registration (kabsch / ransac / sc2 vs Open3D RANSAC) on synthetic object correspondences"

ROT_OK_DEG = 2.0
TRANS_OK_M = 0.005
ALL_METHODS = ("kabsch", "ransac", "sc2", "cliques", "open3d", "kiss-matcher")
DEFAULT_METHODS = ("kabsch", "ransac", "sc2", "cliques", "open3d")
#: The issue's goal: (N, outlier ratio) → (least success, most median ms or None), 2 mm noise, 6 mm threshold.
GOAL = {(2000, 0.90): (0.99, 20.0), (2000, 0.95): (0.95, None), (6000, 0.98): (0.90, 150.0)}
GOAL_METHOD = "cliques"
KISS_MIN_VOXEL_M = 0.006  # kiss-matcher 1.0.2: "Too small voxel size" below this


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=100, help="trials per setting (default 100)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[500, 2000], help="correspondence counts N")
    parser.add_argument("--outlier-ratios", type=float, nargs="+", default=[0.5, 0.8, 0.9, 0.95])
    parser.add_argument("--noise-mm", type=float, nargs="+", default=[1.0, 2.0, 3.0], help="Gaussian noise σ per axis on Q, mm")
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=ALL_METHODS,
                        help="kiss-matcher needs the optional `kiss-matcher` package (pip install kiss-matcher)")
    parser.add_argument("--goal", action="store_true",
                        help="the goal table: N=2000 at 90 %% and 95 %%, N=6000 at 98 %% outliers, 2 mm noise, 6 mm threshold")
    parser.add_argument(
        "--inlier-threshold-mm", type=float, default=None,
        help="inlier threshold for every method, mm (default: 3 × noise σ, at least 3 mm)",
    )
    parser.add_argument("--open3d-iterations", type=int, default=100000, help="Open3D RANSAC max_iteration (its default)")
    parser.add_argument("--open3d-confidence", type=float, default=0.999, help="Open3D RANSAC confidence (its default)")
    parser.add_argument("--threads", type=int, default=2, help="torch / OpenMP threads (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="data seed (fixed → same sets every run)")
    parser.add_argument("--output", type=Path, default=None, help="JSON file: results are saved after each setting and a rerun resumes from it")


def _threshold_m(noise_m: float, args: argparse.Namespace) -> float:
    if args.inlier_threshold_mm is not None:
        return args.inlier_threshold_mm / 1000.0
    return max(3.0 * noise_m, 0.003)


def _open3d_register(points_a: np.ndarray, points_q: np.ndarray, threshold_m: float, args: argparse.Namespace):
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_a))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_q))
    idx = np.arange(len(points_a), dtype=np.int32)
    corres = o3d.utility.Vector2iVector(np.stack([idx, idx], axis=1))
    result = reg.registration_ransac_based_on_correspondence(
        src, dst, corres, threshold_m,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(threshold_m)],
        reg.RANSACConvergenceCriteria(args.open3d_iterations, args.open3d_confidence),
    )
    return np.asarray(result.transformation), len(result.correspondence_set) >= 3


def _kiss_register(points_a: np.ndarray, points_q: np.ndarray, threshold_m: float):
    """KISS-Matcher's ROBIN pruning + GNC solver on the given correspondences (``voxel_size`` = the
    threshold, from which it sets its noise bounds; it refuses below 6 mm)."""
    import kiss_matcher as km

    matcher = km.KISSMatcher(km.KISSMatcherConfig(voxel_size=max(threshold_m, KISS_MIN_VOXEL_M)))
    cast = lambda p: [x.reshape(3, 1) for x in p.astype(np.float32)]  # noqa: E731
    sol = matcher.prune_and_solve(cast(points_a), cast(points_q))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(sol.rotation), np.asarray(sol.translation).ravel()
    return T, bool(sol.valid)


def _run_method(method: str, data, threshold_m: float, args: argparse.Namespace) -> tuple[np.ndarray, bool, float]:
    from horyon.registration import register

    t0 = time.perf_counter()
    if method == "open3d":
        T, ok = _open3d_register(data.points_a, data.points_q, threshold_m, args)
    elif method == "kiss-matcher":
        T, ok = _kiss_register(data.points_a, data.points_q, threshold_m)
    else:
        res = register(data.points_a, data.points_q, method=method, inlier_threshold_m=threshold_m, seed=args.seed)
        T, ok = res.transform, res.success
    return T, ok, time.perf_counter() - t0


def _errors(T: np.ndarray, data) -> tuple[float, float]:
    from horyon.geometry.pose import rotation_error_deg, translation_error

    centroid = data.points_a[data.inliers].mean(0)
    return rotation_error_deg(T, data.transform), translation_error(T, data.transform, at=centroid)


def _summary(rows: list[tuple[bool, float, float, float]]) -> dict:
    arr = np.array(rows, dtype=np.float64)
    return {
        "success": float(arr[:, 0].mean()),
        "rot_err_deg_median": float(np.median(arr[:, 1])),
        "trans_err_mm_median": float(np.median(arr[:, 2]) * 1000.0),
        "ms_median": float(np.median(arr[:, 3]) * 1000.0),
        "ms_p90": float(np.percentile(arr[:, 3], 90) * 1000.0),
        "trials": int(len(arr)),
    }


def _setting_key(n: int, ratio: float, noise_mm: float) -> str:
    return f"N={n} outliers={ratio:g} noise={noise_mm:g}mm"


def _settings_signature(args: argparse.Namespace) -> dict:
    return {
        "trials": args.trials, "seed": args.seed, "threads": args.threads,
        "inlier_threshold_mm": args.inlier_threshold_mm,
        "open3d_iterations": args.open3d_iterations, "open3d_confidence": args.open3d_confidence,
    }


def _load_previous(path: Path | None, signature: dict) -> dict:
    from horyon.errors import HoryonInputError

    if path is None or not path.exists():
        return {}
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise HoryonInputError(f"--output {path}: exists but is not JSON ({exc}); move it away") from exc
    if saved.get("signature") != signature:
        raise HoryonInputError(
            f"--output {path}: holds results of other settings {saved.get('signature')}; "
            "use another file (results are never overwritten)"
        )
    return saved.get("results", {})


def _print_table(results: dict, methods: list[str], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("N", "outliers", "noise mm", "method", "success %", "med rot °", "med trans mm", "med ms", "p90 ms"):
        table.add_column(col, justify="right" if col != "method" else "left")
    for key, per_method in results.items():
        n, ratio, noise = key.split()
        for m in methods:
            if m not in per_method:
                continue
            s = per_method[m]
            table.add_row(
                n.split("=")[1], ratio.split("=")[1], noise.split("=")[1].removesuffix("mm"), m,
                f"{100 * s['success']:.1f}", f"{s['rot_err_deg_median']:.3f}", f"{s['trans_err_mm_median']:.2f}",
                f"{s['ms_median']:.1f}", f"{s['ms_p90']:.1f}",
            )
        table.add_section()
    console = Console()
    if not console.is_terminal:  # piped into a file: do not squeeze the table into 80 columns
        console = Console(width=130)
    console.print(table)


def run(args: argparse.Namespace) -> int:
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    # Spinning OpenMP workers (libgomp's default) stall every parallel region when other
    # processes share the cores: 2-thread calls then take ~100× longer. Sleep instead.
    # (Only effective when torch is not imported yet, as under the `horyon` command.)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch
    from rich.progress import Progress

    from horyon.errors import HoryonInputError
    from horyon.io.images import atomic_write_text
    from horyon.registration.synthetic import make_object_correspondences

    if args.trials < 1:
        raise HoryonInputError(f"--trials must be ≥ 1, got {args.trials}")
    if any(not 0.0 <= r < 1.0 for r in args.outlier_ratios):
        raise HoryonInputError(f"--outlier-ratios must lie in [0, 1), got {args.outlier_ratios}")
    torch.set_num_threads(args.threads)
    methods = list(dict.fromkeys(args.methods))
    if "kiss-matcher" in methods:
        try:
            import kiss_matcher  # noqa: F401
        except ImportError:
            print("kiss-matcher is not installed (pip install kiss-matcher): left out")
            methods.remove("kiss-matcher")
    if "open3d" in methods:
        import open3d as o3d

        o3d.utility.random.seed(args.seed)
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    signature = _settings_signature(args)
    results = _load_previous(args.output, signature)
    if args.goal:
        settings = [(n, r, 2.0) for n, r in GOAL]
    else:
        settings = [(n, r, s) for n in args.sizes for r in args.outlier_ratios for s in args.noise_mm]
    load_before = os.getloadavg()

    warm = make_object_correspondences(500, 0.5, 0.001, np.random.default_rng(12345))
    for m in methods:  # first calls pay one-off initialisation; keep it out of the timings
        _run_method(m, warm, 0.003, args)

    with Progress() as progress:
        task = progress.add_task("registration bench", total=len(settings) * args.trials)
        for n, ratio, noise_mm in settings:
            key = _setting_key(n, ratio, noise_mm)
            if key in results and all(m in results[key] for m in methods):
                progress.advance(task, args.trials)
                continue
            rng = np.random.default_rng([args.seed, n, int(round(ratio * 1000)), int(round(noise_mm * 1000))])
            threshold_m = _threshold_m(noise_mm / 1000.0, args)
            rows: dict[str, list] = {m: [] for m in methods}
            for _ in range(args.trials):
                data = make_object_correspondences(n, ratio, noise_mm / 1000.0, rng)
                for m in methods:
                    T, ok, dt = _run_method(m, data, threshold_m, args)
                    rot, trans = _errors(T, data)
                    rows[m].append((ok and rot < ROT_OK_DEG and trans < TRANS_OK_M, rot, trans, dt))
                progress.advance(task)
            results[key] = {m: _summary(r) | {"inlier_threshold_mm": threshold_m * 1000.0} for m, r in rows.items()}
            if args.output is not None:
                payload = {"signature": signature, "results": results}
                atomic_write_text(args.output, json.dumps(payload, indent=1))

    load_after = os.getloadavg()
    title = (
        f"registration: {args.trials} trials/setting, success = rot < {ROT_OK_DEG:g}° and trans@object < "
        f"{TRANS_OK_M * 1000:g} mm; threads={args.threads} (OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}), load avg {load_before[0]:.2f}→{load_after[0]:.2f} "
        f"on {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), torch {torch.__version__}"
    )
    shown = {k: results[k] for k in (_setting_key(*s) for s in settings) if k in results}
    _print_table(shown, methods, title)
    if args.goal:
        _print_goal(results, methods)
    return 0


def _print_goal(results: dict, methods: list[str]) -> None:
    """Whether :data:`GOAL_METHOD` holds the goal and beats Open3D's RANSAC in the same run, per row."""
    for (n, ratio), (need, ms_max) in GOAL.items():
        per = results.get(_setting_key(n, ratio, 2.0), {})
        if GOAL_METHOD not in per:
            continue
        s = per[GOAL_METHOD]
        others = {m: per[m]["success"] for m in methods if m != GOAL_METHOD and m in per}
        ok = s["success"] >= need and (ms_max is None or s["ms_median"] <= ms_max) and s["success"] > others.get("open3d", -1.0)
        limit = f", ≤ {ms_max:g} ms" if ms_max is not None else ""
        rest = ", ".join(f"{m} {100 * v:.0f} %" for m, v in others.items())
        print(f"goal N={n} {100 * ratio:g} % outliers: ≥ {100 * need:g} %{limit}, above open3d → "
              f"{GOAL_METHOD} {100 * s['success']:.0f} % in {s['ms_median']:.1f} ms ({rest}): {'met' if ok else 'NOT met'}")
