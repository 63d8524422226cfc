"""Refinement of a registered pose on the object's own surface: point-to-plane ICP (Open3D).

The matches fix the pose to within a few millimetres and degrees; the object's masked depth in both
views holds thousands more points. Steps:

1. both clouds (every masked pixel with depth, back-projected) on a ``voxel_m`` grid;
2. normals of the query cloud from its ``normals_knn`` nearest neighbours;
3. point-to-plane ICP from the given pose with the largest correspondence distance ``d`` (the
   registration's inlier threshold; with ``stages`` > 1 then ``d/2``, …, coarse to fine);
4. the refined pose is kept only when its fitness (the share of anchor points with a query point
   within ``d``) is not below that of the pose it started from. On 146 lmo-s2 pairs (XFeat†
   poses, one stage) the refinements that kept their fitness raised the pairs' AR from 0.53 to
   0.73, those that lowered it took theirs from 0.37 to 0.29 (a few collapsed to fitness 0).
   No bound on how far the points move: 112 of those refinements moved some point by more
   than ``d``, and they gained (0.33 → 0.45); the inliers fix only the part of the object they cover.

Only the overlap of the two views pulls: surfaces seen in one view have no partner within ``d`` and
are ignored. The pipeline also uses the fitness to choose between poses registered from different
matchers (``refine.per_source``); :func:`object_clouds` builds the clouds once for all of them.
Cost: a KD-tree per stage, ≈ 0.04–0.07 s for two object clouds of a few thousand points on one
CPU thread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from horyon.errors import HoryonInputError


@dataclass
class IcpOptions:
    """Options of :func:`refine_icp`.

    Attributes:
        voxel_m: voxel side of the downsampled clouds, metres.
        normals_knn: neighbours used for each query normal.
        iterations: most ICP iterations per stage.
        stages: correspondence distances ``d, d/2, …`` (1 = ``d`` only, the default).
        min_points: fewer points than this in either cloud leaves the pose as it is.
    """

    voxel_m: float = 0.002
    normals_knn: int = 20
    iterations: int = 30
    stages: int = 1
    min_points: int = 30

    def __post_init__(self) -> None:
        if not self.voxel_m > 0:
            raise HoryonInputError(f"refine.voxel_m must be positive (metres), got {self.voxel_m}")
        for name in ("normals_knn", "iterations", "stages", "min_points"):
            if int(getattr(self, name)) < 1:
                raise HoryonInputError(f"refine.{name} must be at least 1, got {getattr(self, name)}")


#: Refinement methods and their options dataclasses (None: takes none).
REFINE_OPTIONS: dict[str, type | None] = {"none": None, "icp": IcpOptions}


@dataclass
class IcpResult:
    """A refined pose: T_A→Q (4×4 float64, metres), its fitness and inlier RMSE (metres), and
    whether it replaced the starting pose (``reason`` says why not)."""

    T_a2q_m: np.ndarray
    fitness: float
    rmse_m: float
    accepted: bool
    reason: str = ""


def _cloud(points_m: np.ndarray, voxel_m: float):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, dtype=np.float64).reshape(-1, 3)))
    return cloud.voxel_down_sample(voxel_m)


@dataclass
class ObjectClouds:
    """The two object clouds ICP works on (steps 1–2), built once per pair by :func:`object_clouds`
    and shared by every pose refined on them."""

    anchor: object  # open3d.geometry.PointCloud, anchor camera frame, metres
    query: object  # the same, query camera frame, with normals
    options: IcpOptions


def object_clouds(points_a_m: np.ndarray, points_q_m: np.ndarray, options: IcpOptions | None = None) -> ObjectClouds:
    """Downsampled anchor and query clouds of (N, 3) / (M, 3) object points (metres), query normals estimated."""
    import open3d as o3d

    opts = options or IcpOptions()
    a, q = _cloud(points_a_m, opts.voxel_m), _cloud(points_q_m, opts.voxel_m)
    if len(q.points) >= opts.min_points:
        q.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(opts.normals_knn)))
    return ObjectClouds(a, q, opts)


def refine_on_clouds(clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float) -> IcpResult:
    """Steps 3–4 of the module doc on prepared clouds; see :func:`refine_icp` for the arguments."""
    import open3d as o3d

    opts = clouds.options
    T0 = np.asarray(T_a2q_m, dtype=np.float64)
    if T0.shape != (4, 4) or not np.isfinite(T0).all():
        raise HoryonInputError(f"refine_icp: T_a2q_m must be a finite 4x4 matrix, got shape {T0.shape}")
    if not (np.isfinite(max_distance_m) and max_distance_m > 0):
        raise HoryonInputError(f"refine_icp: max_distance_m must be a positive number (metres), got {max_distance_m}")
    a, q = clouds.anchor, clouds.query
    if min(len(a.points), len(q.points)) < opts.min_points:
        return IcpResult(T0, 0.0, float("nan"), False, f"too few object points ({len(a.points)} and {len(q.points)})")
    reg = o3d.pipelines.registration
    start = reg.evaluate_registration(a, q, max_distance_m, T0)
    T = T0
    criteria = reg.ICPConvergenceCriteria(max_iteration=int(opts.iterations))
    for stage in range(int(opts.stages)):
        d = max_distance_m / 2**stage
        end = reg.registration_icp(a, q, d, T, reg.TransformationEstimationPointToPlane(), criteria)
        T = end.transformation
    T = np.asarray(T, dtype=np.float64)
    keep = IcpResult(T0, float(start.fitness), float(start.inlier_rmse), False)
    if not np.isfinite(T).all():
        keep.reason = "ICP diverged"
        return keep
    if int(opts.stages) > 1:  # one stage: the ICP's own result is already scored at max_distance_m
        end = reg.evaluate_registration(a, q, max_distance_m, T)
    if end.fitness < start.fitness:
        keep.reason = f"ICP lowered the fitness ({start.fitness:.3f} → {end.fitness:.3f})"
        return keep
    return IcpResult(T, float(end.fitness), float(end.inlier_rmse), True)


def refine_icp(
    points_a_m: np.ndarray,
    points_q_m: np.ndarray,
    T_a2q_m: np.ndarray,
    max_distance_m: float,
    options: IcpOptions | None = None,
) -> IcpResult:
    """Point-to-plane ICP of the anchor cloud onto the query cloud from ``T_a2q_m`` (see the module doc).

    Args:
        points_a_m: (N, 3) object points of the anchor view, anchor camera frame, metres.
        points_q_m: (M, 3) object points of the query view, query camera frame, metres.
        T_a2q_m: 4×4 starting pose, metres.
        max_distance_m: largest correspondence distance ``d`` of the first stage, metres.
    """
    return refine_on_clouds(object_clouds(points_a_m, points_q_m, options), T_a2q_m, max_distance_m)


def mutual_fitness(clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float) -> tuple[float, float]:
    """(anchor → query, query → anchor) fitness of a pose: the share of each view's object points
    with a point of the other view within ``max_distance_m`` once both are in one frame.

    ICP's own fitness is the first alone. Comparing crops of different regions needs both: a part
    of the object in one view fits inside the whole object in the other in one direction only."""
    import open3d as o3d

    T = np.asarray(T_a2q_m, dtype=np.float64)
    reg = o3d.pipelines.registration
    forward = reg.evaluate_registration(clouds.anchor, clouds.query, max_distance_m, T).fitness
    backward = reg.evaluate_registration(clouds.query, clouds.anchor, max_distance_m, np.linalg.inv(T)).fitness
    return float(forward), float(backward)
