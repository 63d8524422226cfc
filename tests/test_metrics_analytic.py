"""BOP metrics on hand-worked cases: a cube, a flat square plate and a cylinder at known poses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from horyon.data.base import ObjectInfo
from horyon.data.models_info import load_models_info
from horyon.errors import HoryonInputError
from horyon.evaluate import metrics
from horyon.evaluate.symmetries import axis_angle_matrix, stack_symmetries, symmetry_transformations
from horyon.render.model_scene import ModelFrameScene
from horyon.core.mesh import Mesh

TAUS = np.arange(0.05, 0.51, 0.05)
NO_SYMS = (np.eye(3)[None], np.zeros((1, 3)))


def cube(a: float = 50.0) -> Mesh:
    box = trimesh.creation.box(extents=[2 * a] * 3)
    return Mesh(np.asarray(box.vertices), np.asarray(box.faces), name="cube")


def plate(a: float) -> Mesh:
    """A flat square [-a, a]² at z = 0 (two triangles)."""
    v = np.array([[-a, -a, 0], [a, -a, 0], [a, a, 0], [-a, a, 0]], dtype=np.float64)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), name="plate")


def rot_z(deg: float) -> np.ndarray:
    return axis_angle_matrix(math.radians(deg), [0, 0, 1])


def K_of(f: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])


def pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


# --- ADD / ADI / MSSD / MSPD -------------------------------------------------------------------


def test_translation_of_a_cube() -> None:
    pts = cube(50).vertices
    R, t_g, t_e = np.eye(3), np.array([0, 0, 1000.0]), np.array([3.0, 0, 1000.0])
    assert metrics.add(R, t_e, R, t_g, pts) == pytest.approx(3.0, abs=1e-9)
    assert metrics.adi(R, t_e, R, t_g, pts) == pytest.approx(3.0, abs=1e-9)  # nearest vertex is its own copy
    assert metrics.mssd(R, t_e, R, t_g, pts, NO_SYMS) == pytest.approx(3.0, abs=1e-9)
    # A 3 mm shift parallel to the image moves a point at depth z by f·3/z px: the nearest vertices (z = 950) most.
    K = K_of(500, 320, 240)
    assert metrics.mspd(R, t_e, R, t_g, K, pts, NO_SYMS) == pytest.approx(500 * 3 / 950, abs=1e-9)


def test_quarter_turn_of_a_cube_with_and_without_its_symmetries() -> None:
    a = 50.0
    pts = cube(a).vertices
    R_g, t = np.eye(3), np.array([10.0, -20.0, 800.0])
    R_e = rot_z(90)
    # Every vertex is a√2 from the z axis; a quarter turn moves it by a chord of 2·a√2·sin(45°) = 2a.
    assert metrics.add(R_e, t, R_g, t, pts) == pytest.approx(2 * a, abs=1e-9)
    assert metrics.mssd(R_e, t, R_g, t, pts, NO_SYMS) == pytest.approx(2 * a, abs=1e-9)
    assert metrics.adi(R_e, t, R_g, t, pts) == pytest.approx(0.0, abs=1e-9)  # vertices land on vertices
    quarter_turns = tuple(pose(rot_z(d), [0, 0, 0]) for d in (90, 180, 270))
    four_fold = ObjectInfo(1, 2 * a * math.sqrt(3), symmetries_discrete=quarter_turns)
    syms = stack_symmetries(symmetry_transformations(four_fold))
    K = K_of(600, 320, 240)
    assert metrics.mssd(R_e, t, R_g, t, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert metrics.mspd(R_e, t, R_g, t, K, pts, syms) == pytest.approx(0.0, abs=1e-9)
    # Without symmetries the MSPD of a quarter turn is the largest projected chord (checked point by point).
    proj_e, proj_g = metrics.project_pts(pts, K, R_e, t), metrics.project_pts(pts, K, R_g, t)
    assert metrics.mspd(R_e, t, R_g, t, K, pts, NO_SYMS) == pytest.approx(np.linalg.norm(proj_e - proj_g, axis=1).max())


def test_cylinder_continuous_symmetry_discretisation() -> None:
    r = 30.0
    cyl = trimesh.creation.cylinder(radius=r, height=100.0, sections=64)
    pts = np.asarray(cyl.vertices, dtype=np.float64)
    info = ObjectInfo(2, 2 * math.hypot(r, 50), symmetries_continuous=({"axis": [0, 0, 1], "offset": [0, 0, 0]},))
    trans = symmetry_transformations(info, max_sym_disc_step=0.01)
    n = math.ceil(math.pi / 0.01)
    assert n == 315 and len(trans) == n
    np.testing.assert_allclose(trans[0][0], np.eye(3))
    syms = stack_symmetries(trans)
    step = 2 * math.pi / n
    R_g, t = np.eye(3), np.array([0, 0, 700.0])
    K = K_of(550, 320, 240)
    # A turn by a whole number of steps is one of the symmetries: zero error.
    R_e = axis_angle_matrix(37 * step, [0, 0, 1])
    assert metrics.mssd(R_e, t, R_g, t, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert metrics.mspd(R_e, t, R_g, t, K, pts, syms) == pytest.approx(0.0, abs=1e-9)
    # Half a step off: the rim moves by the chord 2 r sin(step / 4) to the nearest discretised symmetry.
    R_e = axis_angle_matrix(37.5 * step, [0, 0, 1])
    assert metrics.mssd(R_e, t, R_g, t, pts, syms) == pytest.approx(2 * r * math.sin(step / 4), rel=1e-9)


def test_symmetry_offset_and_discrete_times_continuous() -> None:
    """Cylinder whose axis passes through (10, 0, 0), also symmetric under a half turn about x' = that axis' normal."""
    c = np.array([10.0, 0, 0])
    cyl = trimesh.creation.cylinder(radius=25.0, height=80.0, sections=48)
    pts = np.asarray(cyl.vertices) + c
    flip_x = pose(axis_angle_matrix(math.pi, [1, 0, 0]), c - axis_angle_matrix(math.pi, [1, 0, 0]) @ c)
    info = ObjectInfo(
        3, 100.0, symmetries_discrete=(flip_x,), symmetries_continuous=({"axis": [0, 0, 2], "offset": c.tolist()},)
    )
    trans = symmetry_transformations(info, max_sym_disc_step=0.01)
    assert len(trans) == 2 * 315
    np.testing.assert_allclose(trans[0][0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(trans[0][1], np.zeros(3), atol=1e-12)
    for R, t_s in trans[::37]:  # each one keeps the model's surface in place: radius 0 or 25 about the axis, |z| = 40
        moved = pts @ R.T + t_s
        radial = np.linalg.norm(moved[:, :2] - c[:2], axis=1)
        assert np.all(np.minimum(radial, np.abs(radial - 25.0)) < 1e-9)
        np.testing.assert_allclose(np.abs(moved[:, 2]), 40.0, atol=1e-9)
    syms = stack_symmetries(trans)
    R_g, t_g = axis_angle_matrix(0.3, [1, 1, 0]), np.array([5.0, 5.0, 600.0])
    R_s, t_s = trans[315 + 100]
    R_e, t_e = R_g @ R_s, R_g @ t_s + t_g  # the GT pose composed with a symmetry
    assert metrics.mssd(R_e, t_e, R_g, t_g, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert metrics.mspd(R_e, t_e, R_g, t_g, K_of(500, 320, 240), pts, syms) == pytest.approx(0.0, abs=1e-9)


def test_mssd_chunking_matches_unchunked(monkeypatch) -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * 40
    info = ObjectInfo(4, 200.0, symmetries_continuous=({"axis": [0, 1, 0], "offset": [1, 2, 3]},))
    syms = stack_symmetries(symmetry_transformations(info, 0.05))
    R_e, t_e = axis_angle_matrix(0.2, [1, 0, 1]), np.array([3.0, 1, 900])
    R_g, t_g = np.eye(3), np.array([0.0, 0, 905])
    K = K_of(500, 320, 240)
    full = metrics.mssd(R_e, t_e, R_g, t_g, pts, syms), metrics.mspd(R_e, t_e, R_g, t_g, K, pts, syms)
    monkeypatch.setattr(metrics, "_CHUNK_POINTS", 1200)  # two symmetries per chunk
    chunked = metrics.mssd(R_e, t_e, R_g, t_g, pts, syms), metrics.mspd(R_e, t_e, R_g, t_g, K, pts, syms)
    assert chunked == pytest.approx(full, rel=1e-12)


# --- VSD ------------------------------------------------------------------------------------------


def _renderer(mesh: Mesh, K: np.ndarray, w: int, h: int):
    scene = ModelFrameScene(mesh)
    return lambda R, t: scene.render_depth(pose(R, t), K, w, h)


def test_vsd_plate_shifted_by_whole_pixels() -> None:
    """A 100 mm plate at 1 m with f = 500 covers 50 × 50 px; a 10 mm shift moves it by exactly 5 px."""
    m, K, w, h = plate(50.0), K_of(500, 320, 240), 640, 480
    render = _renderer(m, K, w, h)
    R, t_g, t_e = np.eye(3), np.array([0, 0, 1000.0]), np.array([10.0, 0, 1000.0])
    depth_test = render(R, t_g)
    assert int((depth_test > 0).sum()) == 50 * 50
    d = 100 * math.sqrt(2)
    e = metrics.vsd(R, t_e, R, t_g, depth_test, K, 15.0, TAUS, True, d, render)
    # Union 55 × 50 px, intersection 45 × 50 px with equal depth: e = 10 / 55 for every τ.
    np.testing.assert_allclose(e, np.full(10, 10 / 55), atol=1e-12)
    # Pixels without test depth count as visible (BOP'19): an empty test depth gives the same.
    e0 = metrics.vsd(R, t_e, R, t_g, np.zeros_like(depth_test), K, 15.0, TAUS, True, d, render)
    np.testing.assert_allclose(e0, e, atol=1e-12)
    # An occluder 0.5 m in front over columns u < 320 hides the left half of the GT plate.
    occluded = depth_test.copy()
    occluded[:, :320] = 500.0
    e_occ = metrics.vsd(R, t_e, R, t_g, occluded, K, 15.0, TAUS, True, d, render)
    # visib_gt: columns 320..344; visib_est: columns 320..349 ⇒ e = 5 / 30.
    np.testing.assert_allclose(e_occ, np.full(10, 5 / 30), atol=1e-12)
    # Same pose: zero error; plate turned by 90° about its normal: the same depth image, zero VSD.
    np.testing.assert_allclose(metrics.vsd(R, t_g, R, t_g, depth_test, K, 15.0, TAUS, True, d, render), 0.0)
    np.testing.assert_allclose(metrics.vsd(rot_z(90), t_g, R, t_g, depth_test, K, 15.0, TAUS, True, d, render), 0.0)


@pytest.mark.parametrize("sign", [+1, -1])
def test_vsd_depth_offset_of_a_plate_filling_the_image(sign: int) -> None:
    """Plate fills a narrow 64×48 view; moved along the axis by 0.12·d: pixel errors 0.12·d·ρ, ρ ≤ 1.0008."""
    m, K, w, h = plate(100.0), K_of(1000, 32, 24), 64, 48
    render = _renderer(m, K, w, h)
    d = 200 * math.sqrt(2)
    R, t_g = np.eye(3), np.array([0, 0, 1000.0])
    t_e = t_g + [0, 0, sign * 0.12 * d]
    depth_test = render(R, t_g)
    assert (depth_test > 0).all()
    e = metrics.vsd(R, t_e, R, t_g, depth_test, K, 15.0, TAUS, True, d, render)
    np.testing.assert_allclose(e, [1, 1, 0, 0, 0, 0, 0, 0, 0, 0], atol=1e-12)
    # Not normalised: τ in mm; 0.12·d ≈ 33.9 mm.
    e_mm = metrics.vsd(R, t_e, R, t_g, depth_test, K, 15.0, [30.0, 40.0], False, d, render)
    np.testing.assert_allclose(e_mm, [1, 0], atol=1e-12)


def test_vsd_no_rendered_pixels_is_one() -> None:
    m, K = plate(10.0), K_of(500, 320, 240)
    render = _renderer(m, K, 640, 480)
    R, t = np.eye(3), np.array([0, 0, -500.0])  # behind the camera: nothing rendered
    e = metrics.vsd(R, t, R, t, np.zeros((480, 640)), K, 15.0, TAUS, True, 28.3, render)
    np.testing.assert_array_equal(e, np.ones(10))


def test_dist_im_uses_integer_pixel_coordinates() -> None:
    K = K_of(400, 10, 8)
    depth = np.full((16, 20), 2.0, dtype=np.float32)
    dist = metrics.depth_im_to_dist_im(depth, K)
    assert dist[8, 10] == 2.0  # pixel (cx, cy) itself, not its centre (cx + 0.5, cy + 0.5)
    assert dist[8, 13] == pytest.approx(2.0 * math.sqrt(1 + (3 / 400) ** 2), rel=1e-15)
    # A window with its origin gives the same values as the full image.
    np.testing.assert_array_equal(metrics.depth_im_to_dist_im(depth[5:9, 4:15], K, origin_uv=(4, 5)), dist[5:9, 4:15])


def test_visibility_bop19() -> None:
    d_test = np.array([[0.0, 100.0, 100.0, 100.0, 0.0]])
    d_model = np.array([[50.0, 110.0, 116.0, 50.0, 0.0]])
    # no test depth → visible; within δ behind → visible; > δ behind → hidden; in front → visible; no model → no.
    visib = metrics.estimate_visib_mask(d_test, d_model, 15.0)
    np.testing.assert_array_equal(visib, [[True, True, False, True, False]])
    visib_gt = np.array([[False, False, True, False, False]])
    np.testing.assert_array_equal(
        metrics.estimate_visib_mask_est(d_test, d_model, visib_gt, 15.0), [[True, True, True, True, False]]
    )


# --- recalls, shortcuts, IoU ----------------------------------------------------------------------


def test_recalls_are_strict() -> None:
    th = np.array([1.0, 2.0, 3.0, 4.0])
    assert metrics.recall(2.0, th) == 0.5  # 2 < 2 is false
    assert metrics.recall(math.inf, th) == 0.0
    assert metrics.vsd_recall(np.array([0.1, 0.3]), np.array([0.1, 0.2, 0.4])) == pytest.approx(3 / 6)


def test_sphere_projection_overlap() -> None:
    r = 50.0
    assert metrics.overlapping_sphere_projections(r, [0, 0, 1000], [99, 0, 1000])
    assert not metrics.overlapping_sphere_projections(r, [0, 0, 1000], [100, 0, 1000])  # strict
    assert not metrics.overlapping_sphere_projections(r, [0, 0, 0], [0, 0, 1000])


def test_mask_iou() -> None:
    a = np.zeros((20, 20), bool)
    b = np.zeros((20, 20), bool)
    a[0:10, 0:10] = True
    b[0:10, 5:15] = True
    assert metrics.mask_iou(a, b) == pytest.approx(50 / 150)
    assert metrics.mask_iou(a, a) == 1.0
    assert metrics.mask_iou(a, np.zeros_like(a)) == 0.0
    with pytest.raises(ValueError):
        metrics.mask_iou(a, b[:5])


# --- models_info.json -------------------------------------------------------------------------------


def test_load_models_info_lmo(lmo_s2_root) -> None:
    infos = load_models_info(lmo_s2_root / "models_eval" / "models_info.json")
    assert sorted(infos) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert infos[1].diameter_mm == pytest.approx(102.099)
    assert not infos[1].is_symmetric and infos[10].is_symmetric and infos[11].is_symmetric
    (T,) = infos[10].symmetries_discrete
    assert T.shape == (4, 4) and T[0, 3] == pytest.approx(0.232611) and T[1, 3] == pytest.approx(0.694388)
    assert len(symmetry_transformations(infos[10])) == 2


@pytest.mark.parametrize(
    "content, needle",
    [
        ("{not json", "JSON"),
        ("[]", "non-empty JSON object"),
        (json.dumps({"x": {"diameter": 1}}), "not an integer"),
        (json.dumps({"1": {"size_x": 3}}), "missing 'diameter'"),
        (json.dumps({"1": {"diameter": -2}}), "positive"),
        (json.dumps({"1": {"diameter": 5, "symmetries_discrete": [[1] * 15]}}), "16 finite numbers"),
        (json.dumps({"1": {"diameter": 5, "symmetries_continuous": [{"axis": [0, 0, 1]}]}}), "continuous[0]"),
        (
            json.dumps({"1": {"diameter": 5, "symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}}),
            "non-zero axis",
        ),
    ],
)
def test_load_models_info_rejects_bad_files(tmp_path, content: str, needle: str) -> None:
    path = tmp_path / "models_info.json"
    path.write_text(content)
    with pytest.raises(HoryonInputError) as err:
        load_models_info(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_load_models_info_missing_file(tmp_path) -> None:
    with pytest.raises(HoryonInputError, match="not found"):
        load_models_info(tmp_path / "nope.json")
