"""BOP reader and prompts: on lmo-s2 (skipped when absent) and on a tiny BOP folder rendered here."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from horyon.data.bop import BopDataset
from horyon.data.prompts import Prompts, load_prompts
from horyon.errors import HoryonInputError
from horyon.core.mesh import Mesh
from horyon.render.raycast import Renderer

TINY_K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])
TINY_WH = (160, 120)
TINY_PROMPTS = {
    "1": {"name": "brick", "standard": "red brick", "generic": "brick", "no_name": "red object", "misleading": "blue brick"},
    "2": {"name": "tower", "standard": "green tower", "generic": "tower", "no_name": "green object", "misleading": "red tower"},
}


def _box_mesh(size_mm: tuple[float, float, float]) -> Mesh:
    import trimesh

    tm = trimesh.creation.box(extents=size_mm)
    return Mesh(np.asarray(tm.vertices), np.asarray(tm.faces))


def _write_ply(path: Path, mesh: Mesh) -> None:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(path)


def make_tiny_bop(root: Path, split: str = "train_pbr", n_scenes: int = 2, n_images: int = 3, seed: int = 0) -> Path:
    """A consistent BOP folder: depth (depth_scale 0.1) and masks rendered with horyon.render from the stored poses.

    Scene 0 has scene_gt_info.json and PNG colour; the others have JPG colour and no scene_gt_info.json
    (visible fractions then come from the masks).
    """
    rng = np.random.default_rng(seed)
    meshes = {1: _box_mesh((40.0, 30.0, 20.0)), 2: _box_mesh((24.0, 24.0, 60.0))}
    info = {}
    for obj_id, mesh in meshes.items():
        _write_ply(root / "models_eval" / f"obj_{obj_id:06d}.ply", mesh)
        _write_ply(root / "models" / f"obj_{obj_id:06d}.ply", mesh)
        info[str(obj_id)] = {"diameter": mesh.diameter}
    for folder in ("models_eval", "models"):
        (root / folder / "models_info.json").write_text(json.dumps(info))
    (root / "prompts.json").write_text(json.dumps(TINY_PROMPTS))
    renderer = Renderer(*TINY_WH)
    depth_scale = 0.1
    for scene in range(n_scenes):
        sdir = root / split / f"{scene:06d}"
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (sdir / sub).mkdir(parents=True, exist_ok=True)
        cams, gts, infos = {}, {}, {}
        for im in range(n_images):
            poses = []
            for k, x in enumerate((-45.0, 45.0)):
                R = Rotation.from_rotvec(rng.normal(size=3) * 0.6).as_matrix()
                R = R * (1.0 + 1e-3 * k)  # slightly non-orthonormal, as some BOP poses: must be used as stored
                t = np.array([x + rng.uniform(-5, 5), rng.uniform(-10, 10), 400.0 + rng.uniform(-20, 20)])
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, t
                poses.append(T)
            objs = [1, 2]
            out = renderer.render([meshes[o] for o in objs], poses, TINY_K)
            cv2.imwrite(str(sdir / "depth" / f"{im:06d}.png"), np.round(out.depth / depth_scale).astype(np.uint16))
            rgb = np.full((TINY_WH[1], TINY_WH[0], 3), 40, np.uint8)
            rgb[out.object_index == 0] = (200, 30, 30)
            rgb[out.object_index == 1] = (30, 200, 30)
            ext = ".png" if scene == 0 else ".jpg"
            cv2.imwrite(str(sdir / "rgb" / f"{im:06d}{ext}"), rgb[..., ::-1])
            gts[str(im)], infos[str(im)] = [], []
            for k, (obj_id, T) in enumerate(zip(objs, poses)):
                full = renderer.render_depth(meshes[obj_id], T, TINY_K) > 0
                visib = out.object_index == k
                cv2.imwrite(str(sdir / "mask" / f"{im:06d}_{k:06d}.png"), full.astype(np.uint8) * 255)
                cv2.imwrite(str(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png"), visib.astype(np.uint8) * 255)
                gts[str(im)].append(
                    {"cam_R_m2c": T[:3, :3].reshape(-1).tolist(), "cam_t_m2c": T[:3, 3].tolist(), "obj_id": obj_id}
                )
                v, u = np.nonzero(visib)
                infos[str(im)].append(
                    {
                        "bbox_visib": [int(u.min()), int(v.min()), int(u.max() - u.min()), int(v.max() - v.min())],
                        "visib_fract": float(visib.sum() / max(full.sum(), 1)),
                    }
                )
            cams[str(im)] = {"cam_K": TINY_K.reshape(-1).tolist(), "depth_scale": depth_scale}
        (sdir / "scene_camera.json").write_text(json.dumps(cams))
        (sdir / "scene_gt.json").write_text(json.dumps(gts))
        if scene == 0:
            (sdir / "scene_gt_info.json").write_text(json.dumps(infos))
    return root


@pytest.fixture(scope="module")
def tiny_bop(tmp_path_factory) -> Path:
    return make_tiny_bop(tmp_path_factory.mktemp("tiny_bop"))


# --- lmo-s2 ---------------------------------------------------------------------------------------


def test_lmo_s2_reader(lmo_s2_root: Path) -> None:
    ds = BopDataset(lmo_s2_root)
    assert ds.scene_ids() == [2]
    ims = ds.image_ids(2)
    assert len(ims) == 100 and ims == sorted(ims)
    assert ds.object_ids() == [1, 5, 6, 8, 9, 10, 11, 12]
    gt = json.loads((lmo_s2_root / "test/000002/scene_gt.json").read_text())[str(ims[0])]
    insts = ds.instances(2, ims[0])
    assert [i.obj_id for i in insts] == [g["obj_id"] for g in gt]
    for inst, g in zip(insts, gt):  # poses exactly as stored, no re-orthonormalisation
        assert np.array_equal(inst.T_m2c_mm[:3, :3], np.asarray(g["cam_R_m2c"]).reshape(3, 3))
        assert np.array_equal(inst.T_m2c_mm[:3, 3], np.asarray(g["cam_t_m2c"]))
        assert inst.visib_fract is not None and inst.bbox_visib is not None
    frame = ds.frame(2, ims[0])
    assert frame.rgb.shape == (480, 640, 3) and frame.depth_m.dtype == np.float32
    raw = cv2.imread(str(lmo_s2_root / f"test/000002/depth/{ims[0]:06d}.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(frame.depth_m, raw / 1000.0, atol=1e-6)
    assert np.array_equal(ds.depth_mm(2, ims[0]), raw.astype(np.float64))
    np.testing.assert_allclose(frame.intrinsics.K.reshape(-1), [572.4114, 0, 325.2611, 0, 573.57043, 242.04899, 0, 0, 1])
    mask = ds.mask(2, ims[0], 0)
    assert mask.dtype == bool and mask.shape == (480, 640) and mask.any()
    assert (ds.mask(2, ims[0], 0, visible=False) | mask).sum() == ds.mask(2, ims[0], 0, visible=False).sum()
    assert ds.object_info(1).diameter_mm == pytest.approx(102.099)
    assert ds.models_dir("eval").name == "models_eval" and ds.models_dir("full").name == "models"
    assert ds.prompt_table.prompt_for(9, "standard") == "Yellow plastic duck"


# --- tiny rendered BOP folder ---------------------------------------------------------------------


def test_tiny_bop_frames_are_consistent_with_poses(tiny_bop: Path) -> None:
    ds = BopDataset(tiny_bop, split="train_pbr")
    assert ds.scene_ids() == [0, 1] and ds.image_ids(1) == [0, 1, 2]
    for scene in (0, 1):  # png and jpg colour
        frame = ds.frame(scene, 1)
        assert frame.rgb.shape == (120, 160, 3) and frame.intrinsics.width == 160
        inst = ds.instances(scene, 1)[1]
        mesh = ds.model_mesh(inst.obj_id)
        depth_mm = Renderer(160, 120).render_depth(mesh, inst.T_m2c_mm, frame.intrinsics.K)
        visib = ds.mask(scene, 1, 1)
        # depth_m = raw × depth_scale / 1000, raw rounded to 0.1 mm
        np.testing.assert_allclose(frame.depth_m[visib] * 1000.0, depth_mm[visib], atol=0.051)
        assert np.array_equal(visib, ds.mask(scene, 1, 1, visible=False) & (frame.depth_m > 0) & visib)
        assert frame.rgb[visib].mean(axis=0)[1] > 150  # the green object is where its mask is


def test_tiny_bop_annotations(tiny_bop: Path) -> None:
    ds = BopDataset(tiny_bop, split="train_pbr")
    with_info, without = ds.instances(0, 0), ds.instances(1, 0)
    assert all(i.visib_fract is not None for i in with_info)
    assert all(i.visib_fract is None and i.bbox_visib is None for i in without)
    m_v, m = ds.mask(1, 0, 0), ds.mask(1, 0, 0, visible=False)
    assert ds.visible_fraction(1, 0, 0) == pytest.approx(m_v.sum() / m.sum())
    assert ds.visible_fraction(0, 0, 0) == with_info[0].visib_fract
    stored = json.loads((tiny_bop / "train_pbr/000000/scene_gt.json").read_text())["0"][1]["cam_R_m2c"]
    R = with_info[1].T_m2c_mm[:3, :3]
    assert np.array_equal(R.reshape(-1), np.asarray(stored)) and abs(np.linalg.det(R) - 1) > 1e-3
    assert ds.object_ids() == [1, 2] and ds.object_info(2).diameter_mm > 60


def test_errors_name_the_missing_file(tiny_bop: Path, tmp_path: Path) -> None:
    with pytest.raises(HoryonInputError, match="split folder not found.*'test'"):
        BopDataset(tiny_bop)  # the tiny folder only has train_pbr
    ds = BopDataset(tiny_bop, split="train_pbr")
    with pytest.raises(HoryonInputError, match="no instance 7"):
        ds.instance(0, 0, 7)
    with pytest.raises(HoryonInputError, match=r"000009_000000\.png"):
        ds.mask(0, 9, 0)
    with pytest.raises(HoryonInputError, match="object 99"):
        ds.object_info(99)
    with pytest.raises(HoryonInputError, match="scene 5"):
        ds.image_ids(5)
    broken = tmp_path / "broken"
    (broken / "test" / "000001").mkdir(parents=True)
    with pytest.raises(HoryonInputError, match=r"scene_gt\.json"):
        BopDataset(broken).image_ids(1)
    with pytest.raises(HoryonInputError, match="models_eval or models"):
        BopDataset(broken).object_ids()


# --- prompts --------------------------------------------------------------------------------------


def test_prompts_and_override(tiny_bop: Path, tmp_path: Path) -> None:
    ds = BopDataset(tiny_bop, split="train_pbr")
    assert ds.prompt_table.prompt_for(1, "misleading") == "blue brick"
    assert ds.prompts()[2]["generic"] == "tower"
    other = tmp_path / "p.json"
    other.write_text(json.dumps({"1": {"name": "x", "standard": "shiny brick"}}))
    ds2 = BopDataset(tiny_bop, split="train_pbr", prompts_path=other)
    assert ds2.prompt_table.prompt_for(1) == "shiny brick"
    with pytest.raises(HoryonInputError, match="object 2"):
        ds2.prompt_table.prompt_for(2)
    with pytest.raises(HoryonInputError, match="'no_name'"):
        load_prompts(other).prompt_for(1, "no_name")
    with pytest.raises(HoryonInputError, match="unknown prompt type"):
        Prompts.from_dict(TINY_PROMPTS).prompt_for(1, "funny")
    with pytest.raises(HoryonInputError, match="not found"):
        load_prompts(tmp_path / "nope.json")


def test_open_dataset_by_format(tiny_bop: Path) -> None:
    from horyon.data import open_dataset

    ds = open_dataset(tiny_bop, "train_pbr")
    assert isinstance(ds, BopDataset) and ds.split == "train_pbr"
    with pytest.raises(HoryonInputError, match="--format"):
        open_dataset(tiny_bop, format="coco")
    with pytest.raises(HoryonInputError, match="REAL275"):
        open_dataset(tiny_bop, format="real275")  # not a NOCS folder: the adapter says what it expected
