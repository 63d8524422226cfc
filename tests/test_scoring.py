"""Per-pair scoring API: score_pose, shortcuts, failed pairs, summaries, and the model-frame renderer."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from horyon.data.base import ObjectInfo
from horyon.errors import HoryonInputError
from horyon.evaluate import ObjectEvalModel, PairScores, ScoreSettings, score_pose, summarise
from horyon.evaluate import metrics
from horyon.evaluate.symmetries import axis_angle_matrix
from horyon.core.mesh import Mesh
from horyon.render.raycast import Renderer, load_mesh

K = np.array([[550.0, 0, 320], [0, 550.0, 240], [0, 0, 1]])
W, H = 640, 480
A = 50.0  # cube half-size, mm
D = 2 * A * math.sqrt(3)


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def cube_model(symmetric: bool) -> ObjectEvalModel:
    box = trimesh.creation.box(extents=[2 * A] * 3)
    mesh = Mesh(np.asarray(box.vertices), np.asarray(box.faces), name="cube")
    syms = tuple(pose(axis_angle_matrix(math.radians(d), [0, 0, 1]), [0, 0, 0]) for d in (90, 180, 270))
    return ObjectEvalModel.from_parts(mesh, ObjectInfo(7, D, symmetries_discrete=syms if symmetric else ()))


T_GT = pose(axis_angle_matrix(0.5, [1, 0.3, 0]), [20.0, -10.0, 600.0])


def test_symmetric_cube_scores_perfect_under_its_symmetry() -> None:
    model = cube_model(symmetric=True)
    depth = model.scene.render_depth(T_GT, K, W, H)
    T_est = T_GT @ pose(axis_angle_matrix(math.pi / 2, [0, 0, 1]), [0, 0, 0])
    s = score_pose(model, T_est, T_GT, depth, K, W)
    assert s.add_type == "adi" and s.e_add == pytest.approx(0.0, abs=1e-9) and s.add_correct
    assert s.e_mssd == pytest.approx(0.0, abs=1e-9) and s.e_mspd == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(s.e_vsd, 0.0, atol=1e-9)
    assert (s.vsd_recall, s.mssd_recall, s.mspd_recall, s.ar) == (1.0, 1.0, 1.0, 1.0)
    # The same pose of an asymmetric cube: ADD sees the 2a chord, MSSD too; the depth image is identical.
    s_asym = score_pose(cube_model(symmetric=False), T_est, T_GT, depth, K, W)
    assert s_asym.add_type == "add" and s_asym.e_add == pytest.approx(2 * A) and s_asym.e_mssd == pytest.approx(2 * A)
    np.testing.assert_allclose(s_asym.e_vsd, 0.0, atol=1e-9)
    assert s_asym.mssd_recall == 0.0  # 100 mm ≥ 0.5 · 173.2 mm
    assert not s_asym.add_correct and s_asym.vsd_recall == 1.0


def test_translation_scores_by_hand() -> None:
    model = cube_model(symmetric=False)
    depth = model.scene.render_depth(T_GT, K, W, H)
    T_est = T_GT.copy()
    T_est[:3, 3] += [0.0, 0.0, 12.0]  # 12 mm along the optical axis
    s = score_pose(model, T_est, T_GT, depth, K, W)
    assert s.e_add == pytest.approx(12.0) and s.e_mssd == pytest.approx(12.0)
    # MSSD thresholds θ·173.2 mm: 12 < θ·D from θ = 0.10 on → 9 of 10.
    assert s.mssd_recall == pytest.approx(0.9)
    assert s.add_correct  # 12 < 17.3
    # VSD pixel errors ≈ 12·ρ/173.2 ≈ 0.069–0.07 in the overlap: e_τ large for τ = 0.05 only.
    assert s.e_vsd[0] > s.e_vsd[1] and np.all(np.diff(s.e_vsd[1:]) <= 1e-12)
    assert s.vsd_recall == pytest.approx(metrics.vsd_recall(s.e_vsd, np.arange(0.05, 0.51, 0.05)))
    # MSPD thresholds scale with the image width.
    s_wide = score_pose(model, T_est, T_GT, depth, K, 1280)
    assert s_wide.e_mspd == s.e_mspd
    assert s_wide.mspd_recall == metrics.recall(s.e_mspd, np.arange(5, 51, 5) * 2.0)


def test_windowed_vsd_equals_full_image_vsd() -> None:
    model = cube_model(symmetric=False)
    depth = model.scene.render_depth(T_GT, K, W, H)
    depth[200:260, :] = 0.0  # a band without depth
    depth[:, 300:330] = 400.0  # an occluder in front
    T_est = pose(axis_angle_matrix(0.62, [1, 0.2, 0.1]), [35.0, -2.0, 640.0])
    s = score_pose(model, T_est, T_GT, depth, K, W)
    render = lambda R, t: model.scene.render_depth(pose(R, t), K, W, H)  # noqa: E731
    full = metrics.vsd(T_est[:3, :3], T_est[:3, 3], T_GT[:3, :3], T_GT[:3, 3], depth, K, 15.0,
                       np.arange(0.05, 0.51, 0.05), True, D, render)
    np.testing.assert_allclose(s.e_vsd, full, atol=1e-12)
    assert 0 < full.min() < 1


def test_shortcuts() -> None:
    model = cube_model(symmetric=True)
    depth = model.scene.render_depth(T_GT, K, W, H)
    far = T_GT.copy()
    far[0, 3] += 2 * D  # spheres and their projections apart
    s = score_pose(model, far, T_GT, depth, K, W)
    assert s.shortcuts == {"vsd_no_sphere_overlap": True, "center_dist_ge_diameter": True}
    assert math.isinf(s.e_mssd) and math.isinf(s.e_add) and math.isfinite(s.e_mspd)
    np.testing.assert_array_equal(s.e_vsd, np.ones(10))
    assert s.ar == 0.0 and not s.add_correct
    at_d = T_GT.copy()
    at_d[2, 3] += D  # one diameter behind (to the last bit): infinite (≥), projections still overlap
    while np.linalg.norm(at_d[:3, 3] - T_GT[:3, 3]) < D:
        at_d[2, 3] = np.nextafter(at_d[2, 3], np.inf)
    assert np.linalg.norm(at_d[:3, 3] - T_GT[:3, 3]) == pytest.approx(D, rel=1e-14)
    s = score_pose(model, at_d, T_GT, depth, K, W)
    assert s.shortcuts == {"vsd_no_sphere_overlap": False, "center_dist_ge_diameter": True}
    assert math.isinf(s.e_mssd) and s.mssd_recall == 0.0


def test_failed_pair_and_summary() -> None:
    f = PairScores.failed()
    assert f.is_failed and f.ar == 0.0 and not f.add_correct and math.isinf(f.e_mssd)
    model = cube_model(symmetric=False)
    depth = model.scene.render_depth(T_GT, K, W, H)
    perfect = score_pose(model, T_GT, T_GT, depth, K, W)
    assert perfect.ar == 1.0 and perfect.add_correct
    summary = summarise([perfect, f, perfect, f])
    assert summary == {"AR": 50.0, "AR_VSD": 50.0, "AR_MSSD": 50.0, "AR_MSPD": 50.0, "ADD": 50.0,
                       "n_pairs": 4, "n_failed": 2}
    row = json.loads(json.dumps(f.to_dict()))
    assert row["e_mssd"] is None and row["e_vsd"] == [1.0] * 10 and row["is_failed"] is True
    with pytest.raises(HoryonInputError):
        summarise([])


def test_bad_inputs_are_named() -> None:
    model = cube_model(symmetric=False)
    depth = np.zeros((H, W))
    with pytest.raises(HoryonInputError, match="T_est_mm"):
        score_pose(model, np.eye(3), T_GT, depth, K, W)
    with pytest.raises(HoryonInputError, match="T_gt_mm"):
        score_pose(model, T_GT, np.full((4, 4), np.nan), depth, K, W)
    with pytest.raises(HoryonInputError, match="depth_query_mm"):
        score_pose(model, T_GT, T_GT, depth[None], K, W)
    with pytest.raises(HoryonInputError, match="singular"):
        score_pose(model, pose(np.zeros((3, 3)), T_GT[:3, 3]), T_GT, depth, K, W)
    with pytest.raises(HoryonInputError, match="no vertices"):
        ObjectEvalModel.from_parts(Mesh(np.zeros((0, 3)), np.zeros((0, 3))), ObjectInfo(1, 10.0))


def test_eval_model_pickles_for_worker_processes() -> None:
    import pickle

    model = cube_model(symmetric=True)
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone.scene.render_depth(T_GT, K, W, H), model.scene.render_depth(T_GT, K, W, H))
    np.testing.assert_array_equal(clone.sym_R, model.sym_R)


def test_image_box_holds_every_rendered_pixel() -> None:
    """The window VSD casts rays in must contain the whole silhouette (checked with the camera-frame renderer)."""
    rng = np.random.default_rng(3)
    cyl = trimesh.creation.cylinder(radius=20.0, height=120.0, sections=40)
    mesh = Mesh(np.asarray(cyl.vertices) + [15.0, 0, 0], np.asarray(cyl.faces), name="cylinder")
    model = ObjectEvalModel.from_parts(mesh, ObjectInfo(9, 130.0))
    for _ in range(12):
        T = pose(axis_angle_matrix(rng.uniform(0, np.pi), rng.normal(size=3)),
                 [rng.uniform(-250, 250), rng.uniform(-200, 200), rng.uniform(150, 900)])
        full = Renderer(W, H).render_depth(mesh, T, K)
        u0, v0, u1, v1 = model.scene.image_box(T, K, W, H)
        inside = np.zeros_like(full, dtype=bool)
        inside[v0:v1, u0:u1] = True
        assert not np.any((full > 0) & ~inside)
        ours = model.scene.render_depth(T, K, W, H)
        assert ((full > 0) != (ours > 0)).sum() <= 2


def test_settings_defaults_are_bop19() -> None:
    s = ScoreSettings()
    np.testing.assert_allclose(s.vsd_taus, np.arange(0.05, 0.51, 0.05))
    np.testing.assert_allclose(s.mspd_thresholds_px, np.arange(5, 51, 5))
    assert (s.vsd_delta_mm, s.add_threshold, len(s.vsd_thresholds), len(s.mssd_thresholds)) == (15.0, 0.1, 10, 10)


def test_model_frame_scene_matches_camera_frame_renderer(lmo_s2_root) -> None:
    """Same z-depth as the project's Renderer for lmo-s2 GT poses, including the least orthonormal one."""
    gt = json.loads((lmo_s2_root / "test" / "000002" / "scene_gt.json").read_text())
    cam = json.loads((lmo_s2_root / "test" / "000002" / "scene_camera.json").read_text())
    entries = [(im, e) for im, es in gt.items() for e in es]

    def T_of(e: dict) -> np.ndarray:
        return pose(np.asarray(e["cam_R_m2c"], dtype=np.float64).reshape(3, 3), e["cam_t_m2c"])

    def non_ortho(e: dict) -> float:
        R = T_of(e)[:3, :3]
        return float(np.abs(R @ R.T - np.eye(3)).max())

    worst = max(entries, key=lambda ie: non_ortho(ie[1]))
    assert non_ortho(worst[1]) > 1e-3
    for im, e in [entries[0], worst]:
        mesh = load_mesh(lmo_s2_root / "models_eval" / f"obj_{e['obj_id']:06d}.ply")
        Kq = np.asarray(cam[im]["cam_K"], dtype=np.float64).reshape(3, 3)
        T = T_of(e)
        ref = Renderer(W, H).render_depth(mesh, T, Kq)
        ours = ObjectEvalModel.from_parts(mesh, ObjectInfo(e["obj_id"], 100.0)).scene.render_depth(T, Kq, W, H)
        both = (ref > 0) & (ours > 0)
        assert both.sum() > 500
        assert np.abs(ref[both] - ours[both]).max() < 0.05  # mm (float32 rounding on different frames)
        assert ((ref > 0) != (ours > 0)).sum() <= 3  # rays grazing an edge
