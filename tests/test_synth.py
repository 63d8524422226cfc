"""horyon synth: a tiny generated dataset is a valid, self-consistent BOP folder; prompts; determinism."""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from horyon.errors import HoryonInputError
from horyon.synth.dataset import SynthConfig, assign_targets, generate
from horyon.synth.scene import SceneConfig

TINY = SynthConfig(scenes=2, views_per_scene=2, seed=3, targets_per_scene=2, pairs=50,
                   scene=SceneConfig(width=128, height=96, distance_mm=(500.0, 900.0)))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "ds"
    generate(out, TINY, progress=False)
    return out


def test_layout_and_json_keys(tiny: Path) -> None:
    for name in ("models/models_info.json", "prompts.json", "objects.json", "camera.json", "README.md", "pairs.csv"):
        assert (tiny / name).is_file(), name
    info = json.loads((tiny / "models/models_info.json").read_text())
    for obj_id, entry in info.items():
        assert (tiny / f"models/obj_{int(obj_id):06d}.ply").is_file()
        assert {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"} <= set(entry)
    for s in range(TINY.scenes):
        folder = tiny / "train" / f"{s:06d}"
        gt = json.loads((folder / "scene_gt.json").read_text())
        gt_info = json.loads((folder / "scene_gt_info.json").read_text())
        cam = json.loads((folder / "scene_camera.json").read_text())
        assert sorted(gt) == sorted(gt_info) == sorted(cam) == [str(i) for i in range(TINY.views_per_scene)]
        for im, entries in gt.items():
            assert cam[im]["depth_scale"] == 1.0 and len(cam[im]["cam_K"]) == 9
            for k, e in enumerate(entries):
                assert len(e["cam_R_m2c"]) == 9 and len(e["cam_t_m2c"]) == 3 and str(e["obj_id"]) in info
                assert {"bbox_obj", "bbox_visib", "px_count_all", "px_count_visib", "visib_fract"} <= set(gt_info[im][k])
                for sub in ("mask", "mask_visib"):
                    assert (folder / sub / f"{int(im):06d}_{k:06d}.png").is_file()
            assert (folder / "rgb" / f"{int(im):06d}.png").is_file() and (folder / "depth" / f"{int(im):06d}.png").is_file()
    header = (tiny / "pairs.csv").read_text().splitlines()[0]
    assert header == "pair_id,scene_a,im_a,inst_a,scene_q,im_q,inst_q,obj_id"


def test_masks_and_depth_match_rerendered_poses(tiny: Path) -> None:
    """Re-render each model with its stored pose: depth at visible pixels and the full silhouette agree."""
    from horyon.data.bop import BopDataset
    from horyon.render.raycast import Renderer

    ds = BopDataset(tiny, split="train", models="models")
    checked = 0
    for s in ds.scene_ids():
        for im in ds.image_ids(s):
            depth_mm = ds.depth_mm(s, im)
            frame = ds.frame(s, im)
            assert frame.rgb.shape == (96, 128, 3) and frame.rgb.std() > 5
            renderer = Renderer(frame.width, frame.height)
            infos = json.loads((ds.scene_dir(s) / "scene_gt_info.json").read_text())[str(im)]
            for inst in ds.instances(s, im):
                visib = ds.mask(s, im, inst.inst, visible=True)
                full = ds.mask(s, im, inst.inst, visible=False)
                assert not (visib & ~full).any(), "mask_visib must lie inside mask"
                assert visib.sum() == infos[inst.inst]["px_count_visib"]
                out = renderer.render([ds.model_mesh(inst.obj_id)], [inst.T_m2c_mm], frame.intrinsics.K)
                alone = out.depth > 0
                assert (alone ^ full).sum() <= max(2, 0.01 * full.sum())
                if visib.any():
                    assert (depth_mm[visib] > 0).all()
                    both = visib & alone
                    assert np.abs(depth_mm[both] - out.depth[both]).max() <= 1.0
                    checked += 1
    assert checked >= 4


def test_cross_scene_pairs(tiny: Path) -> None:
    from horyon.data.pairs import read_pairs

    pairs = read_pairs(tiny / "pairs.csv")
    assert pairs and all(p.scene_a != p.scene_q for p in pairs)


def test_bop_reader_and_prompts(tiny: Path) -> None:
    from horyon.data.bop import BopDataset

    ds = BopDataset(tiny, split="train", models="models")
    prompts = ds.prompts()
    assert sorted(prompts) == ds.object_ids()
    for obj_id, p in prompts.items():
        assert set(p) >= {"name", "standard", "generic", "no_name", "misleading"}
        assert p["generic"] == p["name"] and p["standard"].endswith(p["name"])
        assert p["no_name"].endswith("object") and p["name"].split()[-1] not in p["no_name"].split()
        assert p["misleading"] != p["standard"] and p["misleading"].endswith(p["name"])


def test_resume_and_refusal(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(HoryonInputError, match="already holds"):
        generate(tiny, TINY, progress=False)
    other = SynthConfig(**{**TINY.__dict__, "seed": 4})
    with pytest.raises(HoryonInputError, match="another configuration"):
        generate(tiny, other, progress=False)
    (tmp_path / "x.txt").write_text("not ours")
    with pytest.raises(HoryonInputError):
        generate(tmp_path, TINY, progress=False, overwrite=True)


def test_the_config_records_photos_and_versions_and_resume_checks_them(tmp_path: Path) -> None:
    from importlib.metadata import version

    from horyon.synth import textures

    cfg = SynthConfig(scenes=2, views_per_scene=1, seed=11, targets_per_scene=1, pairs=10, scene=SceneConfig(width=64, height=48))
    out = tmp_path / "ds"
    generate(out, cfg, progress=False)
    cfg_path = out / "synth_config.json"
    record = json.loads(cfg_path.read_text())
    assert record["photos"] == [name for name, _ in textures.shipped_images()]
    assert record["environment"]["numpy"] == version("numpy") and "scikit-learn" in record["environment"]
    assert f"numpy {version('numpy')}" in (out / "README.md").read_text()

    def unfinish() -> None:
        (out / "train" / "000001" / "scene_gt_info.json").unlink()

    unfinish()  # resumed under another numpy: it finishes, warns, and records this one
    record["environment"]["numpy"] = "0.0.1"
    cfg_path.write_text(json.dumps(record))
    with pytest.warns(UserWarning, match="other versions of numpy"):
        generate(out, cfg, progress=False)
    assert json.loads(cfg_path.read_text())["environment"]["numpy"] == version("numpy")

    unfinish()  # textured with other photos than this installation has: refused, naming both
    record = json.loads(cfg_path.read_text())
    cfg_path.write_text(json.dumps({**record, "photos": ["some other photo"]}))
    with pytest.raises(HoryonInputError, match=r"textured with the photos \['some other photo'\]"):
        generate(out, cfg, progress=False)

    # a folder written before photos and versions were recorded still resumes, without a warning
    cfg_path.write_text(json.dumps(cfg.to_json()))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        generate(out, cfg, progress=False)
    assert json.loads(cfg_path.read_text())["photos"] == record["photos"]


def _digest(folder: Path) -> dict[str, str]:
    skip = {"README.md"}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name not in skip}


def test_deterministic_for_a_seed(tmp_path: Path) -> None:
    cfg = SynthConfig(scenes=2, views_per_scene=1, seed=11, targets_per_scene=1, pairs=10,
                      scene=SceneConfig(width=64, height=48))
    generate(tmp_path / "a", cfg, progress=False)
    generate(tmp_path / "b", cfg, progress=False)
    da, db = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert da == db and any(k.endswith(".png") for k in da)
    # resuming a half-finished folder gives the same files
    (tmp_path / "a" / "train" / "000001" / "scene_gt_info.json").unlink()
    (tmp_path / "a" / "pairs.csv").unlink()
    generate(tmp_path / "a", cfg, progress=False)
    assert _digest(tmp_path / "a") == db


def test_assignment_puts_every_object_in_two_scenes() -> None:
    for n_obj, scenes, per in ((4, 4, 2), (10, 15, 3), (3, 2, 3)):
        a = assign_targets(n_obj, scenes, per, seed=0)
        assert all(len(set(s)) == len(s) == min(per, n_obj) for s in a)
        counts = np.bincount(np.concatenate(a), minlength=n_obj)
        assert (counts >= 2).all()


def test_confusers_share_a_target_category_and_options_are_checked() -> None:
    from horyon.synth import catalog
    from horyon.synth.scene import sample_layout

    rng = np.random.default_rng(0)
    targets = [catalog.procedural_object(1, rng, "can"), catalog.procedural_object(2, rng, "ball")]
    layout = sample_layout(targets, np.random.default_rng(1), SceneConfig(distractors=(6, 6), confusers=1.0))
    assert len(layout.distractors) >= 4 and all(p.obj.name in ("can", "ball") for p in layout.distractors)
    layout = sample_layout(targets, np.random.default_rng(1), SceneConfig(distractors=(0, 0)))
    assert layout.distractors == []
    for bad in (SceneConfig(distractors=(3, 2)), SceneConfig(confusers=1.5)):
        with pytest.raises(HoryonInputError):
            SynthConfig(scene=bad).validate()
