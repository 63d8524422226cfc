"""Robust 3D registration: exact recovery, degenerate inputs, argument errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from horyon.errors import HoryonInputError
from horyon.geometry.pose import make_pose, rotation_error_deg
from horyon.registration import METHODS, RegistrationResult, register, weighted_kabsch
from horyon.registration.synthetic import make_object_correspondences

ROBUST = ("ransac", "sc2", "cliques")


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_pose(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-0.5, 0.5, 3) + [0, 0, 0.8])


def _object_points(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-0.1, 0.1, size=(n, 3)) + [0.05, -0.02, 0.9]


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("method", METHODS)
def test_exact_recovery_without_outliers(method: str) -> None:
    rng = np.random.default_rng(1)
    T = _random_pose(rng)
    a = _object_points(rng, 200)
    res = register(a, _apply(T, a), method=method)
    assert isinstance(res, RegistrationResult)
    assert res.success and res.reason == ""
    assert res.method == method
    np.testing.assert_allclose(res.transform, T, atol=1e-9)
    assert res.transform.dtype == np.float64 and res.transform.shape == (4, 4)
    assert res.inliers.all() and res.n_inliers == 200
    assert res.inlier_rmse_m < 1e-9


@pytest.mark.parametrize("method", ROBUST)
@pytest.mark.parametrize("outlier_ratio", [0.5, 0.9])
def test_exact_recovery_with_outliers(method: str, outlier_ratio: float) -> None:
    data = make_object_correspondences(600, outlier_ratio, 0.0, np.random.default_rng(7))
    res = register(data.points_a, data.points_q, method=method, inlier_threshold_m=0.003)
    assert res.success, res.reason
    np.testing.assert_allclose(res.transform, data.transform, atol=1e-8)
    # Every true inlier is found; an outlier may agree by chance only within 3 mm.
    assert res.inliers[data.inliers].all()
    assert res.n_inliers <= data.inliers.sum() + 0.02 * len(data.inliers)


def test_sc2_landmark_path_recovers_exactly() -> None:
    data = make_object_correspondences(1500, 0.8, 0.0, np.random.default_rng(3))
    res = register(data.points_a, data.points_q, method="sc2", inlier_threshold_m=0.003, landmarks=400)
    assert res.success, res.reason
    np.testing.assert_allclose(res.transform, data.transform, atol=1e-8)


@pytest.mark.parametrize("method", ROBUST)
def test_noisy_object_scale_accuracy(method: str) -> None:
    data = make_object_correspondences(1000, 0.8, 0.002, np.random.default_rng(11))
    res = register(data.points_a, data.points_q, method=method, inlier_threshold_m=0.006)
    assert res.success, res.reason
    assert rotation_error_deg(res.transform, data.transform) < 1.0
    c = data.points_a[data.inliers].mean(0)
    assert np.linalg.norm(_apply(res.transform, c) - _apply(data.transform, c)) < 0.002


def test_weighted_kabsch_is_reflection_safe_and_uses_weights() -> None:
    rng = np.random.default_rng(2)
    a = torch.as_tensor(rng.normal(size=(50, 3)))
    mirrored = a * torch.tensor([1.0, 1.0, -1.0])  # no rotation maps a onto its mirror image
    R, _ = weighted_kabsch(a, mirrored)
    assert torch.linalg.det(R) == pytest.approx(1.0)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-12)
    T = _random_pose(rng)
    q = torch.as_tensor(_apply(T, a.numpy()))
    q[:10] += 1.0  # corrupt ten points, give them zero weight
    w = torch.ones(50, dtype=torch.float64)
    w[:10] = 0
    R, t = weighted_kabsch(a, q, w)
    np.testing.assert_allclose(R.numpy(), T[:3, :3], atol=1e-10)
    np.testing.assert_allclose(t.numpy(), T[:3, 3], atol=1e-10)
    res = register(a.numpy(), q.numpy(), method="kabsch", weights=w.numpy())
    np.testing.assert_allclose(res.transform, T, atol=1e-10)
    assert res.n_inliers == 40


def test_batched_kabsch_matches_single() -> None:
    rng = np.random.default_rng(4)
    a = torch.as_tensor(rng.normal(size=(5, 30, 3)))
    q = torch.as_tensor(rng.normal(size=(5, 30, 3)))
    R, t = weighted_kabsch(a, q)
    for k in range(5):
        Rk, tk = weighted_kabsch(a[k], q[k])
        assert torch.allclose(R[k], Rk, atol=1e-12) and torch.allclose(t[k], tk, atol=1e-12)


@pytest.mark.parametrize("robust", [True, False])
def test_batched_refine_matches_each_hypothesis_alone(robust: bool) -> None:
    """Refining K hypotheses together gives each the fit it gets alone (they stop at different
    iterations: one converges at once, one has too few inliers), and the inputs stay untouched."""
    from horyon.registration.kabsch import refine

    rng = np.random.default_rng(7)
    a = torch.as_tensor(rng.uniform(0, 0.1, size=(400, 3)))
    R_true = torch.as_tensor(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix())
    q = a @ R_true.T + torch.tensor([0.02, 0.0, 0.3], dtype=torch.float64)
    q[:250] = torch.as_tensor(rng.uniform(0, 0.1, size=(250, 3))) + torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64)
    q = q + torch.as_tensor(rng.normal(scale=0.001, size=q.shape))
    starts = [Rotation.from_rotvec([0.3, -0.2, 0.5]), Rotation.from_rotvec([0.35, -0.15, 0.45]), Rotation.from_rotvec([2.0, 1.0, 0.0])]
    R0 = torch.as_tensor(np.stack([r.as_matrix() for r in starts]))
    t0 = torch.tensor([[0.02, 0.0, 0.3], [0.025, 0.005, 0.3], [0.5, 0.5, 0.0]], dtype=torch.float64)
    weights = torch.as_tensor(rng.uniform(0.5, 1.0, size=400))
    R0_before, t0_before = R0.clone(), t0.clone()
    R, t = refine(R0, t0, a, q, 0.005, weights, 20, robust=robust)
    assert torch.equal(R0, R0_before) and torch.equal(t0, t0_before)
    for k in range(3):
        Rk, tk = refine(R0[k], t0[k], a, q, 0.005, weights, 20, robust=robust)
        assert torch.equal(R0[k], R0_before[k])
        assert torch.allclose(R[k], Rk, atol=1e-12) and torch.allclose(t[k], tk, atol=1e-12)
    assert rotation_error_deg(R[0].numpy(), R_true.numpy()) < 0.5  # the inliers pull the close starts in
    assert torch.equal(R[2], R0[2])  # no inliers: left as it was


def test_residuals_and_inlier_counts_follow_their_formula() -> None:
    """The column-layout products give ‖R a + t − q‖ and its counts below the threshold, batched
    or for one hypothesis, in the points' dtype."""
    from horyon.registration.kabsch import count_inliers, residuals_m

    rng = np.random.default_rng(11)
    a = torch.as_tensor(_object_points(rng, 300))
    q = a + torch.as_tensor(rng.normal(scale=0.004, size=(300, 3)))
    R = torch.as_tensor(Rotation.from_rotvec(rng.normal(scale=0.02, size=(7, 3))).as_matrix())
    t = torch.as_tensor(rng.normal(scale=0.003, size=(7, 3)))
    direct = torch.linalg.vector_norm(torch.einsum("kij,nj->kni", R, a) + t[:, None, :] - q[None], dim=-1)
    torch.testing.assert_close(residuals_m(R, t, a, q), direct, rtol=0, atol=1e-12)
    torch.testing.assert_close(residuals_m(R[3], t[3], a, q), direct[3], rtol=0, atol=1e-12)
    expected = (direct < 0.006).sum(1)
    assert torch.equal(count_inliers(R, t, a, q, 0.006), expected)
    assert torch.equal(count_inliers(R, t, a, q, 0.006, chunk=2), expected)  # chunks change nothing
    counts32 = count_inliers(R, t, a.float(), q.float(), 0.006)
    assert counts32.dtype == torch.long and (counts32 - expected).abs().max() <= 1  # float32: a point at the edge may flip


def test_refine_keeps_full_precision_far_from_the_origin() -> None:
    """The weighted moments are taken about the clouds' own centres: noise-free correspondences
    2.5 m from the camera give back their pose to 1e-13 (moments about the origin: 3e-11)."""
    from horyon.registration.kabsch import refine

    rng = np.random.default_rng(12)
    T = make_pose(Rotation.from_rotvec([0.4, -0.1, 0.2]).as_matrix(), np.array([0.3, -0.2, 2.0]))
    a = torch.as_tensor(rng.uniform(-0.05, 0.05, size=(500, 3)) + [1.5, 1.0, 2.5])
    q = torch.as_tensor(_apply(T, a.numpy()))
    start_R = torch.as_tensor(Rotation.from_rotvec([0.41, -0.1, 0.2]).as_matrix())
    R, t = refine(start_R, torch.as_tensor(T[:3, 3]), a, q, 0.05, iterations=5)
    np.testing.assert_allclose(R.numpy(), T[:3, :3], rtol=0, atol=1e-13)
    np.testing.assert_allclose(t.numpy(), T[:3, 3], rtol=0, atol=1e-13)


def test_torch_float32_input_and_determinism() -> None:
    data = make_object_correspondences(500, 0.7, 0.001, np.random.default_rng(5))
    a32 = torch.as_tensor(data.points_a, dtype=torch.float32)
    q32 = torch.as_tensor(data.points_q, dtype=torch.float32)
    for method in ROBUST:
        r1 = register(a32, q32, method=method, inlier_threshold_m=0.004, seed=3)
        r2 = register(a32, q32, method=method, inlier_threshold_m=0.004, seed=3)
        assert r1.success, r1.reason
        np.testing.assert_array_equal(r1.transform, r2.transform)
        np.testing.assert_array_equal(r1.inliers, r2.inliers)
        assert isinstance(r1.inliers, np.ndarray) and r1.inliers.dtype == bool


def _degenerate_cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(9)
    T = _random_pose(rng)
    a = _object_points(rng, 100)
    nan_a = a.copy()
    nan_a[5, 1] = np.nan
    inf_q = _apply(T, a)
    inf_q[7, 0] = np.inf
    line = np.linspace(0, 0.2, 80)[:, None] * np.array([[1.0, 2.0, -0.5]]) + [0.0, 0.0, 0.8]
    same = np.repeat(a[:1], 50, axis=0)
    return {
        "empty": (np.zeros((0, 3)), np.zeros((0, 3))),
        "two points": (a[:2], _apply(T, a[:2])),
        "nan": (nan_a, _apply(T, a)),
        "inf": (a, inf_q),
        "collinear": (line, _apply(T, line)),
        "coincident": (same, _apply(T, same)),
    }


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", list(_degenerate_cases()))
def test_degenerate_inputs_fail_with_reason(method: str, case: str) -> None:
    a, q = _degenerate_cases()[case]
    res = register(a, q, method=method)
    assert not res.success
    assert res.reason
    assert res.inliers.shape == (len(a),)
    np.testing.assert_array_equal(res.transform, np.eye(4))


@pytest.mark.parametrize("method", ROBUST)
@pytest.mark.parametrize("n", [5, 300])
def test_all_outliers_fail(method: str, n: int) -> None:
    rng = np.random.default_rng(n)
    a = _object_points(rng, n)
    q = _object_points(rng, n)  # unrelated points of the same volume: no rigid motion explains them
    res = register(a, q, method=method, inlier_threshold_m=0.002)
    assert not res.success
    assert "inlier" in res.reason or "consistent" in res.reason


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(points_a=np.zeros((5, 2)), points_q=np.zeros((5, 2))), "points_a"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((4, 3))), "same length"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), method="icp"), "method"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), inlier_threshold_m=-1.0), "inlier_threshold_m"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), weights=np.ones(4)), "weights"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), weights=-np.ones(5)), "weights"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), max_seeds_typo=3), "unknown options"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), method="kabsch", max_seeds=3), "no options"),
        (dict(points_a="not points", points_q=np.zeros((5, 3))), "points_a"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), weights=["a"] * 5), "weights"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), max_seeds=0), "max_seeds"),
        (dict(points_a=np.zeros((5, 3)), points_q=np.zeros((5, 3)), method="ransac", confidence=1.5), "confidence"),
    ],
)
def test_bad_arguments_raise_input_error(kwargs: dict, match: str) -> None:
    with pytest.raises(HoryonInputError, match=match):
        register(**kwargs)


def test_synthetic_sets_follow_the_spec() -> None:
    data = make_object_correspondences(1000, 0.9, 0.0, np.random.default_rng(0))
    assert data.points_a.shape == data.points_q.shape == (1000, 3)
    assert data.inliers.sum() == 100
    np.testing.assert_allclose(_apply(data.transform, data.points_a[data.inliers]), data.points_q[data.inliers], atol=1e-12)
    wrong = np.linalg.norm(_apply(data.transform, data.points_a[~data.inliers]) - data.points_q[~data.inliers], axis=1)
    assert wrong.min() > 0.009 and wrong.max() < np.sqrt(3) * data.extent_m  # outliers lie on the same object
    assert 0.10 <= data.extent_m <= 0.30
    z = data.points_a[:, 2]
    assert z.min() > 0.3 and z.max() < 1.4


def test_sc2_immune_to_reduced_float32_matmul_precision() -> None:
    data = make_object_correspondences(800, 0.8, 0.001, np.random.default_rng(8))
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("medium")
    try:
        res = register(data.points_a, data.points_q, method="sc2", inlier_threshold_m=0.003)
        assert torch.get_float32_matmul_precision() == "medium"
    finally:
        torch.set_float32_matmul_precision(previous)
    assert res.success, res.reason
    assert rotation_error_deg(res.transform, data.transform) < 0.5


def test_registrations_side_by_side_share_the_full_precision_and_restore_the_users() -> None:
    """Two registrations in two threads at once, under a user's "medium" precision: each gives the
    pose it gives alone, and "medium" is back once both are done (the first to leave must not
    restore it while the other still computes, nor the last leave "highest")."""
    import threading

    data = [make_object_correspondences(800, 0.8, 0.001, np.random.default_rng(s)) for s in (8, 9)]
    alone = [register(d.points_a, d.points_q, method="sc2", inlier_threshold_m=0.003).transform for d in data]
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("medium")
    results: list = [None, None]
    start = threading.Barrier(2)

    def run(i: int) -> None:
        start.wait()
        results[i] = register(data[i].points_a, data[i].points_q, method="sc2", inlier_threshold_m=0.003).transform

    try:
        threads = [threading.Thread(target=run, args=(i,)) for i in (0, 1)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert torch.get_float32_matmul_precision() == "medium"
    finally:
        torch.set_float32_matmul_precision(previous)
    for got, expected in zip(results, alone):
        assert np.array_equal(np.asarray(got), np.asarray(expected))


def test_seeds_are_the_local_maxima_of_the_top_candidates() -> None:
    from horyon.registration.consistency import select_seeds

    g = torch.Generator().manual_seed(3)
    points = torch.rand(600, 3, generator=g) * 0.1
    scores = torch.rand(600, generator=g)
    radius, max_seeds = 0.01, 40
    seeds = select_seeds(scores, points, radius, max_seeds)
    # brute force: a top-(4·max_seeds) candidate that no point within the radius outscores, best first
    cand = torch.topk(scores, 4 * max_seeds).indices
    near = torch.cdist(points[cand], points) < radius
    wanted = [int(c) for c, row in zip(cand, near) if bool((scores[row] <= scores[c]).all())][:max_seeds]
    assert seeds.tolist() == wanted and len(wanted) > 1
    assert select_seeds(scores, points, radius, max_seeds, block_rows=7).tolist() == wanted  # blocks change nothing


def test_sc2_offers_a_second_motion_as_its_alternative() -> None:
    """Two rigid motions among the matches (two objects, or an object and its symmetric twin):
    the best hypothesis is the larger one; the other comes back as a distinct alternative."""
    rng = np.random.default_rng(5)
    T1, T2 = _random_pose(rng), _random_pose(rng)
    a1, a2 = _object_points(rng, 300), _object_points(rng, 200) + [0.3, 0.0, 0.0]
    out_a, out_q = _object_points(rng, 300), _object_points(rng, 300)
    a = np.concatenate([a1, a2, out_a])
    q = np.concatenate([_apply(T1, a1), _apply(T2, a2), out_q])
    res = register(a, q, method="sc2", inlier_threshold_m=0.003)
    assert res.success and rotation_error_deg(res.transform, T1) < 0.1
    assert res.inliers[:300].all() and not res.inliers[300:500].any()
    assert len(res.alternatives) >= 1 and all(alt.success for alt in res.alternatives)
    second = res.alternatives[0]
    assert rotation_error_deg(second.transform, T2) < 0.1 and second.inliers[300:500].all()
    assert second.n_inliers == int(second.inliers.sum()) < res.n_inliers
    one = register(a, q, method="sc2", inlier_threshold_m=0.003, hypotheses=1)
    assert one.alternatives == () and np.array_equal(one.transform, res.transform)
    assert register(a, q, method="ransac", inlier_threshold_m=0.003).alternatives == ()


def test_distinct_hypotheses_skip_near_copies() -> None:
    from horyon.registration.kabsch import distinct_best

    eye = torch.eye(3, dtype=torch.float64)
    R = eye.expand(4, 3, 3).clone()
    t = torch.tensor([[0, 0, 0], [0.001, 0, 0], [0.05, 0, 0], [0.0505, 0, 0]], dtype=torch.float64)
    counts = torch.tensor([9, 8, 7, 9])
    probes = torch.rand(16, 3, dtype=torch.float64)
    # 0 and 3 tie (the lower index first); 1 is 1 mm from 0 and 2 is 0.5 mm from 3: near copies
    assert distinct_best(R, t, counts, probes, 0.003, 3) == [0, 3]
    assert distinct_best(R, t, counts, probes, 0.0001, 3) == [0, 3, 1]
    assert distinct_best(R, t, counts, probes, 0.003, 1) == [0]


def test_cliques_recover_exactly_at_98_percent_structured_outliers() -> None:
    """Wrong matches are wrong points of the same object (a third of them 1.5–5 cm from the right one)."""
    data = make_object_correspondences(3000, 0.98, 0.0, np.random.default_rng(21))
    assert data.inliers.sum() == 60
    res = register(data.points_a, data.points_q, method="cliques", inlier_threshold_m=0.003)
    assert res.success, res.reason
    np.testing.assert_allclose(res.transform, data.transform, atol=1e-8)
    assert res.inliers[data.inliers].all() and res.n_inliers <= 60 + 0.01 * 3000


@pytest.mark.parametrize("case", ["two inliers", "collinear inliers"])
def test_cliques_degenerate_consensus_fails_with_a_reason(case: str) -> None:
    rng = np.random.default_rng(4)
    T = _random_pose(rng)
    q = _object_points(rng, 400)
    a = _object_points(rng, 400)  # unrelated: outliers
    k = 2 if case == "two inliers" else 40
    line = np.linspace(0, 0.15, k)[:, None] * np.array([[1.0, -1.0, 0.5]]) + [0.0, 0.0, 0.9]
    a[:k], q[:k] = line, _apply(T, line)
    res = register(a, q, method="cliques", inlier_threshold_m=0.002)
    assert not res.success and res.reason


def test_cliques_are_deterministic_for_a_seed() -> None:
    data = make_object_correspondences(2000, 0.95, 0.002, np.random.default_rng(8))
    runs = [register(data.points_a, data.points_q, method="cliques", inlier_threshold_m=0.006, seed=s) for s in (5, 5, 6)]
    np.testing.assert_array_equal(runs[0].transform, runs[1].transform)
    np.testing.assert_array_equal(runs[0].inliers, runs[1].inliers)
    assert runs[0].n_hypotheses == runs[1].n_hypotheses
    assert all(r.success for r in runs)
