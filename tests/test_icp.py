"""Pose refinement on the object's masked depth (horyon.registration.icp) and its place in the pipeline."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from horyon.errors import HoryonInputError
from horyon.pipeline import pipeline_config
from horyon.registration.icp import IcpOptions, refine_icp


def _pose(rotvec_deg, t_m) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t_m
    return T


def _object_points(n: int = 4000, seed: int = 0) -> np.ndarray:
    """Points on a bumpy, non-symmetric surface patch of ~10 cm at 0.8 m (metres)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    z = 0.8 + 0.02 * np.sin(40 * xy[:, 0]) * np.cos(25 * xy[:, 1]) + 0.3 * xy[:, 0] ** 2
    return np.c_[xy, z]


def _rotation_deg(T: np.ndarray, T_ref: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(T[:3, :3] @ T_ref[:3, :3].T).magnitude()))


def _two_sources(share: float = 1.0):
    """XFeat† correspondences as two matchers: every match as source 0, and the first ``share`` of
    them again as source 1."""
    from horyon.correspond.xfeat import XFeatCorrespondences

    class TwoSources(XFeatCorrespondences):
        def __call__(self, anchor, query, prompt):
            m = super().__call__(anchor, query, prompt)
            n = len(m.scores)
            k = int(n * share)
            m.uv_anchor, m.uv_query = np.r_[m.uv_anchor, m.uv_anchor[:k]], np.r_[m.uv_query, m.uv_query[:k]]
            m.scores, m.sources = np.r_[m.scores, m.scores[:k]], np.repeat([0, 1], [n, k])
            m.mutual = np.r_[m.mutual, m.mutual[:k]]
            return m

    return TwoSources()


def _refine_scored_by_angle(fitness: dict[int, float]):
    """A stand-in for ``refine_on_clouds`` that keeps the pose and scores it by its rotation angle (degrees)."""
    import horyon.registration.icp as icp

    def fake_refine(clouds, T_a2q_m, max_distance_m):
        return icp.IcpResult(T_a2q_m, fitness[round(_rotation_deg(T_a2q_m, np.eye(4)))], 0.001, True)

    return fake_refine


def test_icp_corrects_a_registration_error_of_millimetres() -> None:
    a = _object_points()
    T_true = _pose([5, -10, 20], [0.02, -0.01, 0.05])
    q = a @ T_true[:3, :3].T + T_true[:3, 3]
    c = a.mean(0)  # about 1° about the object's centre and 3–4 mm: every point moves by less than 10 mm
    off = _pose([0.8, -0.5, 0.6], [0.003, -0.002, 0.002])
    off[:3, 3] += c - off[:3, :3] @ c
    T_start = T_true @ off
    res = refine_icp(a, q, T_start, max_distance_m=0.01)
    assert res.accepted and res.reason == "" and res.fitness > 0.9
    assert np.linalg.norm(res.T_a2q_m[:3, 3] - T_true[:3, 3]) < 5e-4
    assert _rotation_deg(res.T_a2q_m, T_true) < 0.2
    assert res.T_a2q_m.dtype == np.float64 and res.T_a2q_m.shape == (4, 4)


@pytest.mark.parametrize("stages", [1, 2])
def test_the_reported_fitness_is_the_refined_poses_at_the_largest_distance(stages) -> None:
    """One stage reuses the ICP's own score of its last pose; more stages score it at ``d`` from their
    last query, which looks that far."""
    import open3d as o3d

    from horyon.registration.icp import object_clouds, refine_on_clouds

    a = _object_points()
    T_true = _pose([5, -10, 20], [0.02, -0.01, 0.05])
    rng = np.random.default_rng(1)
    q = a @ T_true[:3, :3].T + T_true[:3, 3] + rng.normal(0, 0.002, a.shape)
    clouds = object_clouds(a, q[a[:, 0] < 0.02], IcpOptions(stages=stages))  # the query sees 70 % of the patch
    res = refine_on_clouds(clouds, T_true @ _pose([1, 0, 0], [0.004, 0, 0]), 0.006)
    again = o3d.pipelines.registration.evaluate_registration(_o3d(clouds.anchor_m), _o3d(clouds.query_m), 0.006, res.T_a2q_m)
    assert res.accepted and 0.3 < res.fitness < 1.0
    assert res.fitness == pytest.approx(again.fitness, abs=1e-9)
    assert res.rmse_m == pytest.approx(again.inlier_rmse, rel=1e-9)


def _o3d(points_m: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_m))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def _noisy_patch(seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The patch's points, a true pose, and the patch moved by it with 2 mm noise (metres)."""
    a = _object_points()
    T_true = _pose([5, -10, 20], [0.02, -0.01, 0.05])
    return a, T_true, a @ T_true[:3, :3].T + T_true[:3, 3] + np.random.default_rng(seed).normal(0, 0.002, a.shape)


def _noisy_partial_pair(seed: int = 1):
    """Clouds of a patch seen with 2 mm noise, the query seeing 70 % of it, and a start 1° / 4 mm off."""
    from horyon.registration.icp import object_clouds

    a, T_true, q = _noisy_patch(seed)
    return object_clouds(a, q[a[:, 0] < 0.02]), T_true @ _pose([1, -0.5, 0.5], [0.004, -0.002, 0])


def test_the_icp_is_open3ds_point_to_plane_icp() -> None:
    """Same pairs, same step, same stopping rule: the pose agrees with Open3D's to rounding."""
    import open3d as o3d

    from horyon.registration.icp import point_to_plane_icp

    clouds, T_start = _noisy_partial_pair()
    reg = o3d.pipelines.registration
    for iterations in (1, 5, 30):
        ours, _, fit = point_to_plane_icp(clouds, T_start, 0.006, iterations)
        theirs = reg.registration_icp(
            _o3d(clouds.anchor_m), _o3d(clouds.query_m, clouds.query_normals), 0.006, T_start,
            reg.TransformationEstimationPointToPlane(), reg.ICPConvergenceCriteria(max_iteration=iterations),
        )
        assert np.abs(ours - theirs.transformation).max() < 1e-9
        assert fit.fitness == pytest.approx(theirs.fitness, abs=1e-12)
        assert fit.rmse_m == pytest.approx(theirs.inlier_rmse, rel=1e-9)


def test_a_refinement_repeats_bit_for_bit() -> None:
    from horyon.registration.icp import mutual_fitness, refine_on_clouds

    clouds, T_start = _noisy_partial_pair()
    runs = [refine_on_clouds(clouds, T_start, 0.006) for _ in range(3)]
    fresh = refine_on_clouds(_noisy_partial_pair()[0], T_start, 0.006)  # clouds and trees rebuilt
    for res in (*runs[1:], fresh):
        assert np.array_equal(res.T_a2q_m, runs[0].T_a2q_m) and res.fitness == runs[0].fitness
    assert mutual_fitness(clouds, runs[0].T_a2q_m, 0.006) == mutual_fitness(clouds, runs[0].T_a2q_m, 0.006)


def test_a_farther_looking_query_changes_neither_the_pairs_nor_the_pose() -> None:
    """The finer stages query as far as the first stage's distance: the same ICP, bit for bit, and
    its last query gives the fit at either distance."""
    from horyon.registration.icp import (
        _point_to_plane_icp,
        object_clouds,
        point_to_plane_icp,
        pose_fit,
    )

    a, T_true, q = _noisy_patch(seed=4)
    clouds = object_clouds(a, q, IcpOptions())
    start = T_true @ _pose([2, 0, 0], [0.003, 0, 0])
    T, _, fit = point_to_plane_icp(clouds, start, 0.003, 30)
    T_far, _, fit_far, last = _point_to_plane_icp(clouds, start, 0.003, 30, query_bound_m=0.006)
    assert np.array_equal(T, T_far) and fit.fitness == fit_far.fitness and fit.rmse_m == fit_far.rmse_m
    at_d = pose_fit(clouds, T, 0.006)
    assert last.fit(0.006).fitness == pytest.approx(at_d.fitness, abs=1e-12) and at_d.fitness > fit.fitness


def test_a_coarse_first_stage_refines_as_well_and_reports_the_full_cloud_s_fitness() -> None:
    """``coarse_factor``: every stage but the last moves a coarser anchor cloud; the last stage
    and every fitness use all the points."""
    from horyon.registration.icp import object_clouds, pose_fit, refine_on_clouds

    a, T_true, q = _noisy_patch()
    start = T_true @ _pose([1, -0.5, 0.5], [0.004, -0.002, 0])

    def error_mm(T: np.ndarray) -> float:  # mean displacement of the object points from the true pose
        return float(np.linalg.norm(a @ (T[:3, :3] - T_true[:3, :3]).T + T[:3, 3] - T_true[:3, 3], axis=1).mean() * 1e3)

    for seen in (q, q[a[:, 0] < 0.02]):  # the whole patch, and 70 % of it
        full = object_clouds(a, seen, IcpOptions(coarse_factor=1))
        coarse = object_clouds(a, seen, IcpOptions())  # the default: a grid twice as coarse
        assert full.anchor_coarse_m is None and len(coarse.anchor_coarse_m) < 0.4 * len(coarse.anchor_m)
        np.testing.assert_array_equal(coarse.anchor_m, full.anchor_m)
        ref, fast = refine_on_clouds(full, start, 0.006), refine_on_clouds(coarse, start, 0.006)
        assert ref.accepted and fast.accepted
        assert error_mm(fast.T_a2q_m) < 0.2 * error_mm(start) and error_mm(fast.T_a2q_m) < error_mm(ref.T_a2q_m) + 1.5
        assert fast.fitness == pytest.approx(pose_fit(coarse, fast.T_a2q_m, 0.006).fitness, abs=1e-12)
    assert object_clouds(a, q, IcpOptions(stages=1)).anchor_coarse_m is None  # one stage: the last


def test_a_last_stage_that_starts_where_one_already_ran_returns_its_result() -> None:
    """``reuse_last_stage_m``: refinements whose first stages meet share the last stage's result;
    starts farther apart, or other distances, run their own."""
    from horyon.registration.icp import object_clouds, refine_on_clouds

    a, T_true, q = _noisy_patch()
    start = T_true @ _pose([1, -0.5, 0.5], [0.004, -0.002, 0])
    nudged = _pose([0, 0, 0], [2e-7, 0, 0]) @ start
    far = T_true @ _pose([-2, 1, 0], [-0.004, 0.003, 0])
    shared = object_clouds(a, q, IcpOptions())  # the default: 10 µm
    own = object_clouds(a, q, IcpOptions(reuse_last_stage_m=0))
    first, again = refine_on_clouds(shared, start, 0.006), refine_on_clouds(shared, nudged, 0.006)
    assert np.array_equal(first.T_a2q_m, again.T_a2q_m) and first.fitness == again.fitness
    assert len(shared._last_stages) == 1
    alone = refine_on_clouds(own, nudged, 0.006)
    assert not own._last_stages and np.abs(alone.T_a2q_m - again.T_a2q_m).max() < 1e-6  # the same pose, to the start's nudge
    refine_on_clouds(shared, far, 0.006)
    refine_on_clouds(shared, start, 0.004)
    assert len(shared._last_stages) == 3


@pytest.mark.parametrize("reuse_m", [1e-5, 0.0])
def test_refinements_side_by_side_are_those_of_one_after_the_other(reuse_m) -> None:
    """``refine_all_on_clouds`` with two threads: every result and the shared last stages (in their
    order) equal the ones of ``refine_on_clouds`` called start after start, with starts that meet
    (a nudge of 0.2 µm) and starts that do not; a second batch reuses the first's last stages."""
    from horyon.registration.icp import (
        object_clouds,
        refine_all_on_clouds,
        refine_on_clouds,
    )

    a, T_true, q = _noisy_patch()
    start = T_true @ _pose([1, -0.5, 0.5], [0.004, -0.002, 0])
    starts = [start, T_true @ _pose([-2, 1, 0], [-0.004, 0.003, 0]), _pose([0, 0, 0], [2e-7, 0, 0]) @ start, np.eye(4)]
    one, both = (object_clouds(a, q, IcpOptions(reuse_last_stage_m=reuse_m)) for _ in range(2))
    for batch in (starts, starts[2:] + [T_true]):
        expected = [refine_on_clouds(one, T, 0.006) for T in batch]
        for got, want in zip(refine_all_on_clouds(both, batch, 0.006, workers=2), expected):
            assert np.array_equal(got.T_a2q_m, want.T_a2q_m) and (got.fitness, got.accepted, got.reason) == (want.fitness, want.accepted, want.reason)
        assert len(both._last_stages) == len(one._last_stages) == (0 if reuse_m == 0 else len(one._last_stages))
        for (m1, k1, r1), (m2, k2, r2) in zip(one._last_stages, both._last_stages):
            assert np.array_equal(m1, m2) and k1 == k2 and np.array_equal(r1[0], r2[0])
    assert reuse_m == 0 or len(one._last_stages) == 4  # the nudged start shared the first's last stage


def test_fit_within_pairs_each_point_with_its_nearest_within_the_distance() -> None:
    from horyon.registration.icp import _kd_tree, fit_within

    rng = np.random.default_rng(3)
    target, source = rng.uniform(0, 0.1, (300, 3)), rng.uniform(0, 0.1, (200, 3))
    d2 = ((source[:, None] - target[None]) ** 2).sum(-1)
    nearest, best = d2.argmin(1), np.sqrt(d2.min(1))
    fit = fit_within(_kd_tree(target), source, 0.008)
    within = np.flatnonzero(best < 0.008)
    assert np.array_equal(fit.source, within) and np.array_equal(fit.target, nearest[within])
    assert fit.fitness == len(within) / 200 and fit.rmse_m == pytest.approx(np.sqrt(np.mean(best[within] ** 2)))
    none = fit_within(_kd_tree(target), source + 1.0, 0.008)
    assert none.fitness == 0.0 and none.rmse_m == 0.0 and len(none.source) == 0


def test_one_point_to_plane_step_undoes_a_small_motion_of_a_curved_surface() -> None:
    from horyon.registration.icp import point_to_plane_step

    target = _object_points(2000)
    rng = np.random.default_rng(4)
    normals = rng.normal(size=target.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)  # any planes through the targets: exact pairs solve it
    motion = _pose([0.05, -0.03, 0.02], [1e-4, -2e-4, 5e-5])
    source = target @ motion[:3, :3].T + motion[:3, 3]
    step = point_to_plane_step(source, target, normals)
    assert np.abs(step @ motion - np.eye(4)).max() < 1e-6  # linearised: second order in the 0.05° angles
    assert np.array_equal(point_to_plane_step(source[:5], target[:5], normals[:5]), np.eye(4))  # too few constraints
    flat = np.tile([0.0, 0.0, 1.0], (50, 1))  # one plane: rotation about its normal and sliding are free
    assert np.array_equal(point_to_plane_step(source[:50], target[:50], flat), np.eye(4))


def test_icp_keeps_the_start_when_it_cannot_help() -> None:
    a = _object_points()
    T = _pose([0, 0, 0], [0.0, 0.0, 0.0])
    few = refine_icp(a[:10], a[:10], T, 0.01)
    assert not few.accepted and "too few" in few.reason and np.array_equal(few.T_a2q_m, T)
    # the query surface lies beyond d everywhere: no correspondence, nothing to gain
    far = refine_icp(a, a + [0.0, 0.0, 0.05], T, 0.01)
    assert far.fitness == 0.0 and np.allclose(far.T_a2q_m, T)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"T_a2q_m": np.full((4, 4), np.nan)}, "finite 4x4"),
        ({"T_a2q_m": np.eye(3)}, "finite 4x4"),
        ({"max_distance_m": 0.0}, "max_distance_m"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match) -> None:
    args = {"points_a_m": _object_points(100), "points_q_m": _object_points(100), "T_a2q_m": np.eye(4), "max_distance_m": 0.01}
    with pytest.raises(HoryonInputError, match=match):
        refine_icp(**{**args, **kwargs})


def test_options_are_checked_and_reachable_from_the_pipeline_config() -> None:
    with pytest.raises(HoryonInputError, match="voxel_m"):
        IcpOptions(voxel_m=0.0)
    with pytest.raises(HoryonInputError, match="stages"):
        IcpOptions(stages=0)
    with pytest.raises(HoryonInputError, match="reuse_last_stage_m"):
        IcpOptions(reuse_last_stage_m=-1.0)
    with pytest.raises(HoryonInputError, match="coarse_factor"):
        IcpOptions(coarse_factor=0.5)
    cfg = pipeline_config(overrides=["refine.stages=3", "refine.voxel_m=0.004"])
    assert cfg.refine.method == "icp" and cfg.refine.options == IcpOptions(voxel_m=0.004, stages=3)
    assert pipeline_config(overrides=["refine.method=none"]).refine.options is None
    with pytest.raises(HoryonInputError, match="refinement"):
        pipeline_config(overrides=["refine.method=gicp"])


def test_the_pipeline_refines_on_the_masked_depth_and_not_without(monkeypatch, fake_refinement, demo_pair) -> None:
    import horyon.registration.icp as icp
    from horyon.pipeline import PoseEstimator

    frames, masks = demo_pair.frames, demo_pair.masks
    calls = []
    refined_pose = _pose([1, 2, 3], [0.1, 0.2, 0.3])

    def fake_clouds(points_a_m, points_q_m, options=None):
        return (len(points_a_m), len(points_q_m), options)

    def fake_refine(clouds, T_a2q_m, max_distance_m):
        calls.append((*clouds, max_distance_m))
        return icp.IcpResult(refined_pose, 0.9, 0.001, True)

    monkeypatch.setattr(icp, "object_clouds", fake_clouds)
    fake_refinement(fake_refine)

    def estimate(mask_mode: str, overrides: list[str]):
        config = pipeline_config("xfeat", "box", mask_mode, overrides)
        return PoseEstimator(config)(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])

    refined = estimate("oracle", ["refine.stages=3"])
    n_a, n_q, options, distance = calls[0]
    assert refined.success and refined.refined and np.array_equal(refined.T_a2q_m, refined_pose)
    # every masked pixel with depth, the registration's inlier threshold, the configured options
    assert n_a == int((masks[0] & (frames[0].depth_m > 0)).sum()) and n_q == int((masks[1] & (frames[1].depth_m > 0)).sum())
    assert distance == refined.inlier_threshold_m and options.stages == 3
    assert all(c == calls[0] for c in calls)  # the registration's distinct hypotheses, each refined alike
    refinements = len(calls)
    plain, unmasked = estimate("oracle", ["refine.method=none"]), estimate("none", [])
    assert len(calls) == refinements  # neither of these refines: one was told not to, the other has no mask
    assert plain.success and not plain.refined and not unmasked.refined
    assert np.array_equal(plain.inliers, refined.inliers)

    # a method that predicts masks is refined on them when mask mode "none" filters nothing
    from horyon.correspond.xfeat import XFeatCorrespondences

    class PredictsWholeCrop(XFeatCorrespondences):
        predicts_masks = True

        def __call__(self, anchor, query, prompt):
            m = super().__call__(anchor, query, prompt)
            m.mask_anchor, m.mask_query = np.ones(anchor.rgb.shape[:2], bool), np.ones(query.rgb.shape[:2], bool)
            return m

    config = pipeline_config("xfeat", "box", "none", [])
    est = PoseEstimator(config, correspondences=PredictsWholeCrop())(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])
    assert est.refined and len(calls) > refinements
    assert calls[-1][0] == int((est.mask_anchor & (frames[0].depth_m > 0)).sum())


def test_each_matcher_is_registered_alone_and_the_best_fitting_pose_kept(monkeypatch, fake_refinement, demo_pair) -> None:
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    poses = {"all": _pose([0, 0, 1], [0, 0, 0]), 0: _pose([0, 0, 2], [0, 0, 0]), 1: _pose([0, 0, 3], [0, 0, 0])}
    fitness = {1: 0.5, 2: 0.4, 3: 0.9}  # by the pose's rotation angle in degrees: source 1 fits best

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        key = "all" if subset is None else int(lifted.sources[subset][0])
        n = len(lifted.scores) if subset is None else int(subset.sum())
        return RegistrationResult(poses[key], np.ones(n, bool), True, "", n, "sc2")

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(_refine_scored_by_angle(fitness))
    frames, masks = demo_pair.frames, demo_pair.masks

    def estimate(overrides: list[str]):
        estimator = PoseEstimator(pipeline_config("xfeat", "box", "oracle", overrides), correspondences=_two_sources())
        return estimator(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])

    best = estimate([])
    assert np.array_equal(best.T_a2q_m, poses[1])
    half = best.n_matches // 2  # the inliers are source 1's, at its rows of the full match list
    assert not best.inliers[:half].any() and best.inliers[half:].all() and best.n_inliers == half
    union_only = estimate(["refine.per_source=false"])
    assert np.array_equal(union_only.T_a2q_m, poses["all"]) and union_only.inliers.all()
    unrefined = estimate(["refine.method=none"])  # without the depth there is no fitness to choose by
    assert np.array_equal(unrefined.T_a2q_m, poses["all"]) and not unrefined.refined


def test_a_matchers_mutual_matches_are_registered_alone_too(monkeypatch, fake_refinement, demo_pair) -> None:
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    poses = {"all": _pose([0, 0, 1], [0, 0, 0]), 0: _pose([0, 0, 2], [0, 0, 0]), 1: _pose([0, 0, 3], [0, 0, 0]),
             "mutual": _pose([0, 0, 4], [0, 0, 0])}
    fitness = {1: 0.5, 2: 0.4, 3: 0.6, 4: 0.9}  # by rotation angle: the mutual core's pose fits best
    registered, core = [], []

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        key = "all" if subset is None else int(lifted.sources[subset][0])
        if subset is not None and key == 0 and subset.sum() < (lifted.sources == 0).sum():
            key = "mutual"
            assert lifted.mutual[subset].all() and (lifted.sources[subset] == 0).all()
            assert subset.sum() == (lifted.mutual & (lifted.sources == 0)).sum()
            core.append(np.flatnonzero(subset))
        registered.append(key)
        n = len(lifted.scores) if subset is None else int(subset.sum())
        return RegistrationResult(poses[key], np.ones(n, bool), True, "", n, "sc2")

    class PartlyMutual(type(_two_sources())):
        def __call__(self, anchor, query, prompt):
            m = super().__call__(anchor, query, prompt)
            m.mutual = m.sources == 1  # source 0 (the "dense" matcher): only its first half is mutual
            m.mutual[: int((m.sources == 0).sum()) // 2] = True
            return m

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(_refine_scored_by_angle(fitness))
    frames, masks = demo_pair.frames, demo_pair.masks

    def estimate(overrides: list[str]):
        registered.clear()
        estimator = PoseEstimator(pipeline_config("xfeat", "box", "oracle", overrides), correspondences=PartlyMutual())
        return estimator(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])

    best = estimate([])
    assert registered == ["all", 0, 1, "mutual"]  # source 1 is all mutual: no second registration of it
    assert np.array_equal(best.T_a2q_m, poses["mutual"])
    assert np.array_equal(np.flatnonzero(best.inliers), core[-1])  # its inliers, at their rows of all matches
    without = estimate(["refine.mutual_subsets=false"])
    assert registered == ["all", 0, 1] and np.array_equal(without.T_a2q_m, poses[1])


def test_the_union_registrations_alternatives_are_refined_and_the_best_fit_kept(monkeypatch, fake_refinement, demo_pair) -> None:
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    best_by_inliers, runner_up = _pose([0, 0, 1], [0, 0, 0]), _pose([0, 0, 2], [0, 0, 0])
    fitness = {1: 0.5, 2: 0.8}  # by the pose's rotation angle in degrees: the runner-up fits the depth best

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        n = len(lifted.scores)
        some = np.zeros(n, bool)
        some[: n // 3] = True
        alternative = RegistrationResult(runner_up, some, True, "", int(some.sum()), "sc2")
        return RegistrationResult(best_by_inliers, np.ones(n, bool), True, "", n, "sc2", alternatives=(alternative,))

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(_refine_scored_by_angle(fitness))
    frames, masks = demo_pair.frames, demo_pair.masks

    def estimate(overrides: list[str]):
        estimator = PoseEstimator(pipeline_config("xfeat", "box", "oracle", ["refine.match_support=0", *overrides]))
        return estimator(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])

    chosen = estimate([])
    assert np.array_equal(chosen.T_a2q_m, runner_up)  # its inliers are reported, not the best's
    assert chosen.n_inliers == chosen.n_matches // 3 and chosen.inliers[: chosen.n_matches // 3].all()
    unrefined = estimate(["refine.method=none"])  # without the depth the most inliers decide
    assert np.array_equal(unrefined.T_a2q_m, best_by_inliers) and unrefined.n_inliers == unrefined.n_matches


@pytest.mark.parametrize("rule, asked", [("union", {"all"}), ("minority", {"all", 1}), ("all", {"all", 0, 1})])
def test_runner_ups_are_asked_of_the_registrations_the_rule_names(monkeypatch, fake_refinement, rule, asked, demo_pair) -> None:
    """Source 0 holds most of the matches, source 1 a minority (a quarter of source 0's, repeated)."""
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    calls: dict = {}

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        calls["all" if subset is None else int(lifted.sources[subset][0])] = alternatives
        n = len(lifted.scores) if subset is None else int(subset.sum())
        return RegistrationResult(np.eye(4), np.ones(n, bool), True, "", n, "sc2")

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(_refine_scored_by_angle({0: 0.5}))
    frames, masks = demo_pair.frames, demo_pair.masks
    config = pipeline_config("xfeat", "box", "oracle", [f"refine.runner_ups={rule}"])
    PoseEstimator(config, correspondences=_two_sources(0.25))(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])
    assert set(calls) == {"all", 0, 1}
    assert {key for key, alternatives in calls.items() if alternatives} == asked


def test_an_unknown_runner_up_rule_is_refused() -> None:
    with pytest.raises(HoryonInputError, match="refine.runner_ups"):
        pipeline_config("horyon", overrides=["refine.runner_ups=some"])


def test_match_support_decides_between_poses_that_fit_the_depth_alike(monkeypatch, fake_refinement, demo_pair) -> None:
    """Two hypotheses whose refined poses score the same on the depth: the one backed by the larger
    share of its matches wins with ``refine.match_support`` > 0; at 0 the tie goes to the first
    (the one with most inliers). A lead in fitness larger than the support's weight still wins."""
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    first, backed = _pose([0, 0, 1], [0, 0, 0]), _pose([0, 0, 2], [0, 0, 0])

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        n = len(lifted.scores)
        third, most = np.arange(n) < n // 3, np.arange(n) < (9 * n) // 10
        alternative = RegistrationResult(backed, most, True, "", int(most.sum()), "sc2")
        return RegistrationResult(first, third, True, "", int(third.sum()), "sc2", alternatives=(alternative,))

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    frames, masks = demo_pair.frames, demo_pair.masks

    def chosen(fitness: dict[int, float], overrides: list[str]) -> np.ndarray:
        fake_refinement(_refine_scored_by_angle(fitness))
        config = pipeline_config("xfeat", "box", "oracle", ["refine.free_space=false", *overrides])
        return PoseEstimator(config)(*frames, "object", anchor_mask=masks[0], query_mask=masks[1]).T_a2q_m

    alike = {1: 0.7, 2: 0.7}
    assert np.array_equal(chosen(alike, []), backed)  # the default weighs the support
    assert np.array_equal(chosen(alike, ["refine.match_support=0"]), first)
    # support shares 1/3 and 9/10: at weight 0.5 the backed pose gains 0.28, less than a 0.3 lead in fitness
    assert np.array_equal(chosen({1: 1.0, 2: 0.7}, ["refine.match_support=0.5"]), first)
    assert np.array_equal(chosen({1: 1.0, 2: 0.7}, ["refine.match_support=1"]), backed)


@pytest.mark.parametrize("weight", [-0.1, float("inf")])
def test_a_bad_match_support_weight_is_refused(weight) -> None:
    with pytest.raises(HoryonInputError, match="refine.match_support"):
        pipeline_config("horyon", overrides=[f"refine.match_support={weight}"])


def test_a_hypothesis_starting_where_one_was_refined_reuses_its_refinement(monkeypatch, fake_refinement, demo_pair) -> None:
    """Three hypotheses: two start 0.1 mm apart, one 2° away. ICP runs once per distinct start
    with ``refine.reuse_within`` (a fraction of the inlier threshold); the reused one still adds its
    own match support, so among the two alike starts the better-supported one is chosen. At the
    default 0 every hypothesis is refined."""
    from horyon.pipeline import PoseEstimator
    from horyon.registration.result import RegistrationResult

    start, nearby, elsewhere = _pose([0, 0, 1], [0, 0, 0]), _pose([0, 0, 1], [0.0001, 0, 0]), _pose([0, 0, 3], [0, 0, 0])

    def fake_register(self, lifted, subset, threshold_m, alternatives=True):
        n = len(lifted.scores)
        third, most = np.arange(n) < n // 3, np.arange(n) < (9 * n) // 10
        others = (RegistrationResult(nearby, most, True, "", int(most.sum()), "sc2"),
                  RegistrationResult(elsewhere, third, True, "", int(third.sum()), "sc2"))
        return RegistrationResult(start, third, True, "", int(third.sum()), "sc2", alternatives=others)

    starts: list[np.ndarray] = []
    scored = _refine_scored_by_angle({1: 0.7, 3: 0.7})

    def counting_refine(clouds, T_a2q_m, max_distance_m):
        starts.append(np.asarray(T_a2q_m))
        return scored(clouds, T_a2q_m, max_distance_m)

    monkeypatch.setattr(PoseEstimator, "_register", fake_register)
    fake_refinement(counting_refine)
    frames, masks = demo_pair.frames, demo_pair.masks

    def estimate(overrides: list[str]):
        config = pipeline_config("xfeat", "box", "oracle", ["refine.free_space=false", *overrides])
        return PoseEstimator(config)(*frames, "object", anchor_mask=masks[0], query_mask=masks[1])

    reused = estimate(["refine.reuse_within=0.1"])
    assert len(starts) == 2 and np.array_equal(starts[0], start) and np.array_equal(starts[1], elsewhere)
    # the nearby start took the first one's refined pose (here: the start itself) and its own support
    assert np.array_equal(reused.T_a2q_m, start) and reused.n_inliers == (9 * reused.n_matches) // 10
    starts.clear()
    every = estimate([])  # the default refines every hypothesis
    assert len(starts) == 3 and np.array_equal(every.T_a2q_m, nearby)
    with pytest.raises(HoryonInputError, match="refine.reuse_within"):
        pipeline_config("horyon", overrides=["refine.reuse_within=2"])


def test_mutual_fitness_tells_a_part_matched_to_the_whole_from_the_whole() -> None:
    from horyon.registration.icp import mutual_fitness, object_clouds

    whole = _object_points()
    T = _pose([0, 0, 10], [0.01, 0.0, 0.0])
    whole_q = whole @ T[:3, :3].T + T[:3, 3]
    part = whole[whole[:, 0] < -0.02]  # the fifth of the patch with the lowest x
    forward, backward = mutual_fitness(object_clouds(part, whole_q), T, 0.003)
    assert forward > 0.95 and backward < 0.35  # every part point has a partner; most of the whole has none
    both = mutual_fitness(object_clouds(whole, whole_q), T, 0.003)
    assert min(both) > 0.95
    assert mutual_fitness(object_clouds(whole, whole_q), np.eye(4), 0.003)[0] < 0.5  # a wrong pose fits neither way


def test_the_default_pipeline_repeats_bit_for_bit_with_predicted_masks(demo_pair) -> None:
    """Fresh estimators, the same pair: the same refined pose to the last bit. With Open3D's ICP
    the poses differed by up to 1e-15, which flipped near-tie choices in evaluation re-runs."""
    from horyon.geometry.crop import box_from_mask
    from horyon.pipeline import PoseEstimator

    frames = demo_pair.frames
    boxes = [box_from_mask(mask) for mask in demo_pair.masks]
    estimates = [
        PoseEstimator(pipeline_config("horyon", "box", "predicted"))(*frames, demo_pair.prompt, anchor_box=boxes[0], query_box=boxes[1])
        for _ in range(2)
    ]
    assert estimates[0].success and estimates[0].refined
    assert np.array_equal(estimates[0].T_a2q_m, estimates[1].T_a2q_m)


def test_registrations_side_by_side_give_the_poses_of_one_after_the_other(monkeypatch, demo_pair) -> None:
    """With two torch threads the pair's registrations run two at a time, one torch thread each,
    and the pipeline's pose is the one they give one after the other (``parallel=false``),
    bit for bit; torch's thread count is restored."""
    import threading

    import torch

    from horyon.geometry.crop import box_from_mask
    from horyon.pipeline import PoseEstimator

    frames = demo_pair.frames
    boxes = [box_from_mask(mask) for mask in demo_pair.masks]
    calls: list[tuple[int, int]] = []  # (thread, torch threads) of each registration
    register = PoseEstimator._register

    def recording_register(self, *args, **kwargs):
        calls.append((threading.get_ident(), torch.get_num_threads()))
        return register(self, *args, **kwargs)

    monkeypatch.setattr(PoseEstimator, "_register", recording_register)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        poses, ran = [], []
        for parallel in ("true", "false"):
            calls.clear()
            estimator = PoseEstimator(pipeline_config("horyon", "box", "predicted", [f"parallel={parallel}"]))
            poses.append(estimator(*frames, demo_pair.prompt, anchor_box=boxes[0], query_box=boxes[1]))
            ran.append(list(calls))
            assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(threads)
    main = threading.get_ident()
    assert len(ran[0]) >= 2 and all(t != main and n == 1 for t, n in ran[0])
    assert len(ran[1]) == len(ran[0]) and all(t == main and n == 2 for t, n in ran[1])
    assert poses[0].success and np.array_equal(poses[0].T_a2q_m, poses[1].T_a2q_m)
    assert np.array_equal(poses[0].inliers, poses[1].inliers)
