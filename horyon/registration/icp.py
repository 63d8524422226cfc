"""Refinement of a registered pose on the object's own surface: point-to-plane ICP.

The matches fix the pose to within a few millimetres and degrees; the object's masked depth in both
views holds thousands more points. Steps:

1. both clouds (every masked pixel with depth, back-projected) on a ``voxel_m`` grid;
2. normals of the query cloud from its ``normals_knn`` nearest neighbours;
3. point-to-plane ICP from the given pose with the largest correspondence distance ``d`` (the
   registration's inlier threshold), then again from its result at ``d/2`` (``stages`` = 2, the
   default; more stages go on halving): coarse to fine, in the points too (every stage but the
   last moves the anchor points of a grid ``coarse_factor`` = 2 times coarser). A last stage that
   starts where one already ran on the same clouds (``reuse_last_stage_m``) returns its result;
4. the refined pose is kept only when its fitness (the share of anchor points with a query point
   within ``d``) is not below that of the pose it started from. On 146 lmo-s2 pairs (XFeat†
   poses, one stage) the refinements that kept their fitness raised the pairs' AR from 0.53 to
   0.73, those that lowered it took theirs from 0.37 to 0.29 (a few collapsed to fitness 0).
   No bound on how far the points move: 112 of those refinements moved some point by more
   than ``d``, and they gained (0.33 → 0.45); the inliers fix only the part of the object they cover.

Only the overlap of the two views pulls: surfaces seen in one view have no partner within ``d`` and
are ignored. The pipeline also uses the fitness to choose between poses registered from different
matchers (``refine.per_source``); :func:`object_clouds` builds the clouds once for all of them.
Open3D downsamples the clouds and estimates the normals; the ICP itself (:func:`point_to_plane_icp`)
is Open3D's algorithm written out, so that a run repeats bit for bit. Cost: one KD-tree of the
query cloud per pair (scipy), then per iteration one nearest-neighbour query of the anchor points
(nearly all of the time: 2.2–2.6 ms for lmo-s2's median 2,600 points on one thread of this CPU,
in proportion to the points queried; a second scipy worker made the pipeline slower, its thread
competing with torch's) and a 6×6 solve. The pipeline refines about 11 poses per pair; over 20
lmo-s2 pairs the queries pair 220 k anchor points per pair by default, 370 k with every stage on
all the points and no reuse (docs/REGISTRATION.md, "Coarse points first"). :func:`refine_all_on_clouds`
runs a pair's refinements side by side in threads, with the results of one after the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from horyon.errors import HoryonInputError
from horyon.geometry.camera import transform_points
from horyon.registration.kabsch import probe_points


@dataclass
class IcpOptions:
    """Options of :func:`refine_icp`.

    Attributes:
        voxel_m: voxel side of the downsampled clouds, metres.
        normals_knn: neighbours used for each query normal.
        iterations: most ICP iterations per stage.
        stages: correspondence distances ``d, d/2, …`` (1 = ``d`` only; 2, the default, ends with
            ``d/2``: docs/REGISTRATION.md, "Coarse to fine").
        coarse_factor: every stage but the last moves the anchor points on a grid this many times
            ``voxel_m`` (1: all stages move the same points). Each query costs in proportion to the
            points it pairs, and a coarse pose needs fewer of them; the last stage and every fitness
            use them all.
        reuse_last_stage_m: a last stage (of two or more) that starts within this mean displacement
            (metres, of 64 anchor points) of one already run on the same clouds returns that one's
            pose (0: every refinement runs its own). Hypotheses that start apart often meet after the
            first stage.
        min_points: fewer points than this in either cloud leaves the pose as it is.
    """

    voxel_m: float = 0.002
    normals_knn: int = 20
    iterations: int = 30
    stages: int = 2
    coarse_factor: float = 2.0
    reuse_last_stage_m: float = 1e-5
    min_points: int = 30

    def __post_init__(self) -> None:
        if not self.voxel_m > 0:
            raise HoryonInputError(f"refine.voxel_m must be positive (metres), got {self.voxel_m}")
        for name in ("normals_knn", "iterations", "stages", "min_points"):
            if int(getattr(self, name)) < 1:
                raise HoryonInputError(f"refine.{name} must be at least 1, got {getattr(self, name)}")
        if not (np.isfinite(self.reuse_last_stage_m) and self.reuse_last_stage_m >= 0):
            raise HoryonInputError(f"refine.reuse_last_stage_m must be a distance ≥ 0 (metres), got {self.reuse_last_stage_m}")
        if not (np.isfinite(self.coarse_factor) and self.coarse_factor >= 1):
            raise HoryonInputError(f"refine.coarse_factor must be a number ≥ 1 (1: no coarse grid), got {self.coarse_factor}")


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


def _downsampled(points_m: np.ndarray, voxel_m: float):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, dtype=np.float64).reshape(-1, 3)))
    return cloud.voxel_down_sample(voxel_m)


def _kd_tree(points_m: np.ndarray):
    from scipy.spatial import cKDTree

    # sliding-midpoint splits and 32-point leaves: a third faster to query than scipy's defaults here
    return cKDTree(points_m, leafsize=32, balanced_tree=False, compact_nodes=False)


@dataclass
class ObjectClouds:
    """The two object clouds ICP works on (steps 1–2), built once per pair by :func:`object_clouds`
    and shared by every pose refined on them. Points in metres, each view's own camera frame."""

    anchor_m: np.ndarray  # (N, 3)
    query_m: np.ndarray  # (M, 3)
    query_normals: np.ndarray  # (M, 3) unit normals (any sign); (0, 3) when the query has too few points
    options: IcpOptions
    anchor_coarse_m: np.ndarray | None = None  # (N', 3) on the coarse grid (coarse_factor); None: no coarse stage

    def __post_init__(self) -> None:
        self._trees: dict[str, object] = {}
        self._last_stages: list[tuple[np.ndarray, tuple, tuple]] = []  # (probes moved, distances, result): _last_stage
        self._probes = probe_points(self.anchor_m)

    def tree(self, view: str):
        """The KD-tree (scipy ``cKDTree``) of ``"anchor"`` or ``"query"`` points, built on first use."""
        if view not in ("anchor", "query"):
            raise HoryonInputError(f"ObjectClouds.tree: view must be 'anchor' or 'query', got {view!r}")
        if view not in self._trees:
            self._trees[view] = _kd_tree(self.anchor_m if view == "anchor" else self.query_m)
        return self._trees[view]


def object_clouds(points_a_m: np.ndarray, points_q_m: np.ndarray, options: IcpOptions | None = None) -> ObjectClouds:
    """Downsampled anchor and query clouds of (N, 3) / (M, 3) object points (metres), query normals estimated."""
    import open3d as o3d

    opts = options or IcpOptions()
    a, q = _downsampled(points_a_m, opts.voxel_m), _downsampled(points_q_m, opts.voxel_m)
    normals = np.zeros((0, 3))
    if len(q.points) >= opts.min_points:
        q.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(int(opts.normals_knn)))
        normals = np.asarray(q.normals, dtype=np.float64)
    coarse = None
    if opts.coarse_factor > 1 and opts.stages > 1:
        coarse = np.asarray(a.voxel_down_sample(opts.coarse_factor * opts.voxel_m).points, dtype=np.float64)
    return ObjectClouds(np.asarray(a.points, dtype=np.float64), np.asarray(q.points, dtype=np.float64), normals, opts, coarse)


@dataclass
class Fit:
    """How a moved source cloud lies on a target cloud: ``fitness`` (share of source points with a
    target point within the distance), ``rmse_m`` over those pairs (0.0 when there are none), and
    the pairs themselves (source rows ``source``, their nearest target rows ``target``)."""

    fitness: float
    rmse_m: float
    source: np.ndarray
    target: np.ndarray


def fit_within(tree, source_m: np.ndarray, max_distance_m: float) -> Fit:
    """Each source point (N, 3, metres, already in the target's frame) paired with its nearest
    point of ``tree`` when that lies within ``max_distance_m``. The same measure as Open3D's
    ``evaluate_registration``."""
    return _Nearest.query(tree, source_m, max_distance_m).fit(max_distance_m)


@dataclass
class _Nearest:
    """One KD-tree query: each source point's distance (inf beyond the query's bound) and nearest row."""

    distance_m: np.ndarray
    nearest: np.ndarray

    @classmethod
    def query(cls, tree, source_m: np.ndarray, bound_m: float) -> _Nearest:
        dist, nearest = tree.query(source_m, k=1, distance_upper_bound=bound_m)
        return cls(dist, nearest)

    def fit(self, max_distance_m: float) -> Fit:
        """The :class:`Fit` within ``max_distance_m`` ≤ the query's bound (scipy's bound is strict too)."""
        paired = np.flatnonzero(self.distance_m < max_distance_m)
        if len(paired) == 0:
            return Fit(0.0, 0.0, paired, paired)
        rmse = float(np.sqrt(np.mean(self.distance_m[paired] ** 2)))
        return Fit(len(paired) / len(self.distance_m), rmse, paired, self.nearest[paired])


def _rotation_zyx(angles_rad: np.ndarray) -> np.ndarray:
    """R = Rz(γ) Ry(β) Rx(α) of ``angles_rad`` = (α, β, γ)."""
    (ca, cb, cg), (sa, sb, sg) = np.cos(angles_rad), np.sin(angles_rad)
    return np.array([
        [cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
        [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
        [-sb, cb * sa, cb * ca],
    ])


def point_to_plane_step(source_m: np.ndarray, target_m: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The 4×4 rigid update that moves paired source points (K, 3) towards the planes of their
    targets (K, 3, unit ``normals``), linearised in the rotation: the least-squares solution of
    ``[s × n, n] · [α, β, γ, t] = −(s − t) · n``, applied as R = Rz(γ) Ry(β) Rx(α) (Open3D's
    ``TransformVector6dToMatrix4d``). Fewer than 6 independent constraints: the identity."""
    J = np.empty((len(source_m), 6))
    J[:, :3] = np.cross(source_m, normals)
    J[:, 3:] = normals
    r = np.einsum("ij,ij->i", source_m - target_m, normals)
    JTJ, JTr = J.T @ J, J.T @ r
    update = np.eye(4)
    eigenvalues = np.linalg.eigvalsh(JTJ) if len(J) >= 6 else np.zeros(6)
    if not eigenvalues[0] > 1e-12 * eigenvalues[-1]:
        return update
    x = np.linalg.solve(JTJ, -JTr)
    update[:3, :3] = _rotation_zyx(x[:3])
    update[:3, 3] = x[3:]
    return update


def point_to_plane_icp(
    clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float, max_iterations: int,
    relative_fitness: float = 1e-6, relative_rmse_m: float = 1e-6,
) -> tuple[np.ndarray, Fit, Fit]:
    """Point-to-plane ICP of the anchor cloud onto the query cloud from ``T_a2q_m`` (4×4, metres):
    pair within ``max_distance_m`` (:func:`fit_within`), step (:func:`point_to_plane_step`),
    until neither fitness nor RMSE moves by more than its ``relative_*`` or ``max_iterations`` steps
    are taken. Open3D's ``registration_icp`` with ``TransformationEstimationPointToPlane`` and its
    default criteria, written out so that its sums run in a fixed order: Open3D's parallel
    reductions return poses that differ by up to 1e-15 between identical runs, enough to flip
    near-tie choices between refined poses (docs/REGISTRATION.md). Returns the pose, the fit of
    the starting pose and the fit of the returned one."""
    T, start, fit, _ = _point_to_plane_icp(clouds, T_a2q_m, max_distance_m, max_iterations, relative_fitness, relative_rmse_m)
    return T, start, fit


def _point_to_plane_icp(
    clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float, max_iterations: int,
    relative_fitness: float = 1e-6, relative_rmse_m: float = 1e-6, query_bound_m: float | None = None,
    source_m: np.ndarray | None = None,
) -> tuple[np.ndarray, Fit, Fit, _Nearest]:
    """:func:`point_to_plane_icp` whose queries look as far as ``query_bound_m`` (≥ the distance
    they pair within; the pairs and the poses are the same), so that the last query, returned
    too, also gives the returned pose's fit at that larger distance without one more query.
    ``source_m`` (N', 3) moves other anchor points than ``clouds.anchor_m`` (the coarse stages')."""
    bound = max_distance_m if query_bound_m is None else max(query_bound_m, max_distance_m)
    T = np.asarray(T_a2q_m, dtype=np.float64).copy()
    tree, target, normals = clouds.tree("query"), clouds.query_m, clouds.query_normals
    moved = transform_points(T, clouds.anchor_m if source_m is None else source_m)
    last = _Nearest.query(tree, moved, bound)
    start = fit = last.fit(max_distance_m)
    for _ in range(int(max_iterations)):
        update = point_to_plane_step(moved[fit.source], target[fit.target], normals[fit.target])
        T = update @ T
        moved = transform_points(update, moved)
        last = _Nearest.query(tree, moved, bound)
        previous, fit = fit, last.fit(max_distance_m)
        if abs(previous.fitness - fit.fitness) < relative_fitness and abs(previous.rmse_m - fit.rmse_m) < relative_rmse_m:
            break
    return T, start, fit, last


def _shared_last_stage(entries: list[tuple], moved_probes: np.ndarray, key: tuple, within_m: float) -> tuple | None:
    """The first of ``entries`` (probes moved by a last stage's start, its distances, its result) at
    distances ``key`` whose start moved the probes less than ``within_m`` on average from
    ``moved_probes``; None when there is none (or ``within_m`` is 0)."""
    if within_m > 0:
        for entry in entries:
            if entry[1] == key and np.linalg.norm(entry[0] - moved_probes, axis=1).mean() < within_m:
                return entry
    return None


def _last_stage(
    clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float, max_iterations: int, query_bound_m: float,
) -> tuple[np.ndarray, Fit, Fit, _Nearest]:
    """The last ICP stage (:func:`_point_to_plane_icp`) from ``T_a2q_m``. With the options'
    ``reuse_last_stage_m`` > 0, a start that moves the clouds' probe points (64 anchor points) by less than that on
    average from a last stage already run on these clouds (at the same distances) returns its result."""
    within = clouds.options.reuse_last_stage_m
    moved = transform_points(np.asarray(T_a2q_m, dtype=np.float64), clouds._probes)
    key = (max_distance_m, query_bound_m)
    known = _shared_last_stage(clouds._last_stages, moved, key, within)
    if known is not None:
        return known[2]
    result = _point_to_plane_icp(clouds, T_a2q_m, max_distance_m, max_iterations, query_bound_m=query_bound_m)
    if within > 0:
        clouds._last_stages.append((moved, key, result))
    return result


def pose_fit(clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float, backward: bool = False) -> Fit:
    """The fit of the anchor cloud moved by ``T_a2q_m`` on the query cloud (with ``backward``, of
    the query cloud moved by its inverse on the anchor cloud)."""
    T = np.asarray(T_a2q_m, dtype=np.float64)
    if backward:
        T = np.linalg.inv(T)
    source, target = (clouds.query_m, "anchor") if backward else (clouds.anchor_m, "query")
    return fit_within(clouds.tree(target), transform_points(T, source), max_distance_m)


def _before_last_stage(clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float) -> IcpResult | tuple:
    """Checks and every stage but the last (step 3): an :class:`IcpResult` when the clouds are too
    small to refine on, else (T0, pose, the start's fit, the end's fit: None when a last stage follows)."""
    opts = clouds.options
    T0 = np.asarray(T_a2q_m, dtype=np.float64)
    if T0.shape != (4, 4) or not np.isfinite(T0).all():
        raise HoryonInputError(f"refine_icp: T_a2q_m must be a finite 4x4 matrix, got shape {T0.shape}")
    if not (np.isfinite(max_distance_m) and max_distance_m > 0):
        raise HoryonInputError(f"refine_icp: max_distance_m must be a positive number (metres), got {max_distance_m}")
    n_a, n_q = len(clouds.anchor_m), len(clouds.query_m)
    if min(n_a, n_q) < opts.min_points:
        return IcpResult(T0, 0.0, float("nan"), False, f"too few object points ({n_a} and {n_q})")
    stages, iterations = int(opts.stages), int(opts.iterations)
    coarse = clouds.anchor_coarse_m
    if coarse is not None and len(coarse) >= opts.min_points:
        start, T = pose_fit(clouds, T0, max_distance_m), T0  # the fitness of all the points
        for stage in range(stages - 1):
            T = _point_to_plane_icp(clouds, T, max_distance_m / 2**stage, iterations, source_m=coarse)[0]
        return T0, T, start, None
    T, start, end = point_to_plane_icp(clouds, T0, max_distance_m, iterations)
    for stage in range(1, stages - 1):  # the finer stages' queries look as far as max_distance_m: their last one scores the pose there
        T = _point_to_plane_icp(clouds, T, max_distance_m / 2**stage, iterations, query_bound_m=max_distance_m)[0]
    return T0, T, start, (end if stages == 1 else None)


def _kept(T0: np.ndarray, T: np.ndarray, start: Fit, end: Fit) -> IcpResult:
    """Step 4: the refined pose, or the start when ICP diverged or lowered the fitness."""
    keep = IcpResult(T0, start.fitness, start.rmse_m, False)
    if not np.isfinite(T).all():
        keep.reason = "ICP diverged"
        return keep
    if end.fitness < start.fitness:
        keep.reason = f"ICP lowered the fitness ({start.fitness:.3f} → {end.fitness:.3f})"
        return keep
    return IcpResult(T, end.fitness, end.rmse_m, True)


def refine_on_clouds(clouds: ObjectClouds, T_a2q_m: np.ndarray, max_distance_m: float) -> IcpResult:
    """Steps 3–4 of the module doc on prepared clouds; see :func:`refine_icp` for the arguments."""
    head = _before_last_stage(clouds, T_a2q_m, max_distance_m)
    if isinstance(head, IcpResult):
        return head
    T0, T, start, end = head
    if end is None:
        last_m = max_distance_m / 2 ** (int(clouds.options.stages) - 1)
        T, _, _, last = _last_stage(clouds, T, last_m, int(clouds.options.iterations), query_bound_m=max_distance_m)
        end = last.fit(max_distance_m)
    return _kept(T0, T, start, end)


def refine_all_on_clouds(clouds: ObjectClouds, starts: list[np.ndarray], max_distance_m: float, workers: int = 1) -> list[IcpResult]:
    """:func:`refine_on_clouds` of each pose of ``starts``, in order, up to ``workers`` at a time in
    threads (the KD-tree queries, most of the time, release the GIL). The results are those of one
    call after the other: the stages before the last run side by side; then each last stage is looked
    up among those already run (``reuse_last_stage_m``) in the order the calls would have met them,
    and the distinct ones run side by side."""
    if workers < 2 or len(starts) < 2:
        return [refine_on_clouds(clouds, T, max_distance_m) for T in starts]
    from concurrent.futures import ThreadPoolExecutor

    opts = clouds.options
    last_m, iterations, within = max_distance_m / 2 ** (int(opts.stages) - 1), int(opts.iterations), opts.reuse_last_stage_m
    clouds.tree("query")  # built once, before the threads
    with ThreadPoolExecutor(min(workers, len(starts))) as pool:
        heads = list(pool.map(lambda T: _before_last_stage(clouds, T, max_distance_m), starts))
        key, runs, planned, source = (last_m, max_distance_m), [], [], []
        # runs: the poses whose last stage runs; planned: their memo entries, result = index into runs;
        # source: per start, the entry its last stage's result comes from (None: no last stage)
        for head in heads:
            if isinstance(head, IcpResult) or head[3] is not None:
                source.append(None)
                continue
            moved = transform_points(head[1], clouds._probes)
            known = _shared_last_stage(clouds._last_stages + planned, moved, key, within)
            if known is None:
                known = (moved, key, len(runs))
                runs.append(head[1])
                if within > 0:
                    planned.append(known)
            source.append(known)
        ran = list(pool.map(lambda T: _point_to_plane_icp(clouds, T, last_m, iterations, query_bound_m=max_distance_m), runs))
    clouds._last_stages += [(m, k, ran[j]) for m, k, j in planned]
    out = []
    for head, known in zip(heads, source):
        if isinstance(head, IcpResult):
            out.append(head)
            continue
        T0, T, start, end = head
        if known is not None:
            result = ran[known[2]] if isinstance(known[2], int) else known[2]
            T, end = result[0], result[3].fit(max_distance_m)
        out.append(_kept(T0, T, start, end))
    return out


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
    forward = pose_fit(clouds, T_a2q_m, max_distance_m).fitness
    return forward, pose_fit(clouds, T_a2q_m, max_distance_m, backward=True).fitness
