"""`horyon estimate` and `horyon.estimate_pose`: bad inputs, failures, and a real lmo-s2 pair as plain files."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import horyon
from horyon.cli import main
from horyon.errors import HoryonInputError
from horyon.geometry.pose import invert_pose, rotation_error_deg, translation_error
from horyon.core.frame import Intrinsics, RGBDFrame

W, H = 128, 96


def texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3)).astype(np.uint8), (5, 5), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def frame(rgb: np.ndarray, depth_m: float = 0.6) -> RGBDFrame:
    return RGBDFrame(rgb, np.full((H, W), depth_m, np.float32), Intrinsics(120.0, 120.0, W / 2, H / 2, W, H))


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    """A textured pair as plain files (query = anchor), intrinsics JSON and masks."""
    rgb = texture()
    p = {
        "rgb": tmp_path / "rgb.png",
        "depth": tmp_path / "depth.png",
        "zero_depth": tmp_path / "zero_depth.png",
        "small_depth": tmp_path / "small_depth.png",
        "black": tmp_path / "black.png",
        "K": tmp_path / "K.json",
        "mask": tmp_path / "mask.png",
        "empty_mask": tmp_path / "empty.png",
    }
    cv2.imwrite(str(p["rgb"]), rgb[..., ::-1])
    cv2.imwrite(str(p["black"]), np.zeros((H, W, 3), np.uint8))
    cv2.imwrite(str(p["depth"]), np.full((H, W), 600, np.uint16))
    cv2.imwrite(str(p["zero_depth"]), np.zeros((H, W), np.uint16))
    cv2.imwrite(str(p["small_depth"]), np.full((H // 2, W // 2), 600, np.uint16))
    mask = np.zeros((H, W), np.uint8)
    mask[20:80, 30:100] = 255
    cv2.imwrite(str(p["mask"]), mask)
    cv2.imwrite(str(p["empty_mask"]), np.zeros((H, W), np.uint8))
    p["K"].write_text(json.dumps({"fx": 120.0, "fy": 120.0, "cx": W / 2, "cy": H / 2}))
    return p


def cli(files: dict[str, Path], *extra: str, anchor_depth: str = "depth", query_rgb: str = "rgb") -> list[str]:
    return [
        "estimate",
        "--anchor-rgb", str(files["rgb"]), "--anchor-depth", str(files[anchor_depth]),
        "--query-rgb", str(files[query_rgb]), "--query-depth", str(files["depth"]),
        "--intrinsics", str(files["K"]), "--prompt", "noise", "--method", "sift", *extra,
    ]


# --- API ------------------------------------------------------------------------------------


def test_estimate_pose_identity_on_identical_views():
    f = frame(texture())
    est = horyon.estimate_pose(f, f, "noise", config=horyon.pipeline_config("sift", "none", overrides=["crop.size_px=128"]))
    assert est.success, est.reason
    np.testing.assert_allclose(est.transform, np.eye(4), atol=1e-6)
    assert est.n_inliers >= 20 and est.boxes == ((0.0, 0.0, W, H), (0.0, 0.0, W, H))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"anchor_box": (W - 5, 10, 20, 20)}, "outside"),
        ({"query_box": (-30, 10, 20, 20)}, "outside"),
        ({"anchor_box": (10, 10, 0, 20)}, "w,h > 0"),
        ({"anchor_box": (10, 10, 20)}, "4 numbers"),
        ({"anchor_mask": np.zeros((H, W), bool)}, "empty"),
        ({"query_mask": np.ones((H + 1, W), bool)}, "does not match"),
        ({"anchor_mask": np.ones((H, W), bool)}, "query .*mask mode 'oracle' needs a mask"),
        ({"method": "nope"}, "unknown method"),
        ({"crop": "nope"}, "unknown crop"),
    ],
)
def test_estimate_pose_bad_inputs(kwargs, message):
    f = frame(texture())
    with pytest.raises(HoryonInputError, match=message):
        config = {k: kwargs.pop(k) for k in ("method", "crop") if k in kwargs}
        horyon.estimate_pose(f, f, "noise", **kwargs, config=horyon.pipeline_config(**{"method": "sift", **config}))


def test_estimate_pose_too_few_matches_is_a_failure_not_an_error():
    est = horyon.estimate_pose(frame(np.zeros((H, W, 3), np.uint8)), frame(texture()), "x", config=horyon.pipeline_config("sift", "none"))
    assert not est.success and "too few matches" in est.reason


# --- CLI ------------------------------------------------------------------------------------


def test_cli_success_writes_result_and_refuses_to_overwrite(files, tmp_path, capsys):
    out = tmp_path / "result.json"
    assert main(cli(files, "--out", str(out), "--crop", "none", "--crop-size", "128")) == 0
    res = json.loads(out.read_text())
    assert res["success"] and res["n_inliers"] > 0 and res["reason"] == ""
    np.testing.assert_allclose(np.array(res["T_a2q_m"]), np.eye(4), atol=1e-6)
    assert np.array(res["T_a2q_mm"]).shape == (4, 4)
    assert set(res["timings_s"]) == {"localise", "crop", "correspond", "lift", "register", "refine"}
    assert len(res["matches"]["anchor_uv"]) == res["n_matches"] == len(res["matches"]["inlier"])
    before = out.read_bytes()
    assert main(cli(files, "--out", str(out), "--crop", "none")) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main(cli(files, "--out", str(out), "--crop", "none", "--overwrite")) == 0


@pytest.mark.parametrize(
    "extra, kwargs, message",
    [
        (("--anchor-box", "10,10,20"), {}, "--anchor-box: expected x,y,w,h"),
        (("--anchor-box", "500,10,20,20"), {}, "--anchor-box: box"),
        (("--anchor-box", "-10,10,20,20"), {}, "--anchor-box: box x=-10"),  # a value, not an option
        (("--query-mask", "EMPTY"), {}, "--query-mask .* empty"),
        ((), {"anchor_depth": "small_depth"}, "must have the same size"),
        ((), {"query_rgb": "missing"}, "file not found"),
        (("--model-mesh", "x.ply"), {}, "needs --anchor-pose"),
        (("--set", "correspondences.matcher=lighterglue"), {}, "unknown key correspondences.matcher; valid keys: correspondences.method, correspondences.ratio"),
        (("--set", "registration.max_seeds=many"), {}, "registration.max_seeds: expected a number"),
        (("--checkpoint", "x.safetensors"), {}, "--checkpoint is used with --method horyon"),
        (("--mask", "predicted"), {}, "predicts masks"),
    ],
)
def test_cli_bad_inputs_exit_2_with_a_clear_message(files, tmp_path, capsys, extra, kwargs, message):
    files = dict(files, missing=tmp_path / "nope.png")
    extra = tuple(str(files["empty_mask"]) if e == "EMPTY" else e for e in extra)
    out = tmp_path / "r.json"
    assert main(cli(files, *extra, "--out", str(out), **kwargs)) == 2
    import re

    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def test_cli_failures_exit_1_with_the_reason(files, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(cli(files, "--out", str(out), "--crop", "none", anchor_depth="zero_depth")) == 1
    res = json.loads(out.read_text())
    assert not res["success"] and "no valid depth" in res["reason"]
    assert main(cli(files, "--out", str(out), "--crop", "none", "--overwrite", query_rgb="black")) == 1
    assert "too few matches" in json.loads(out.read_text())["reason"]


def test_cli_masks_set_crop_and_mask_modes(files, tmp_path):
    out = tmp_path / "r.json"
    code = main(cli(files, "--anchor-mask", str(files["mask"]), "--query-mask", str(files["mask"]), "--out", str(out)))
    res = json.loads(out.read_text())
    assert code == 0 and res["crop"] == "box" and res["mask"] == "oracle"
    uv = np.array(res["matches"]["anchor_uv"])
    assert (uv[:, 0] >= 30).all() and (uv[:, 0] < 100).all() and (uv[:, 1] >= 20).all() and (uv[:, 1] < 80).all()


def test_default_crop_is_the_offline_localiser_unless_both_views_are_known():
    from horyon.pipeline import ViewHint
    from horyon.pipeline import auto_crop as default_crop

    box, mask = (1, 2, 3, 4), np.ones((H, W), bool)
    assert default_crop(ViewHint(), ViewHint()) == "self"
    assert default_crop(ViewHint(box), ViewHint()) == "self" and default_crop(ViewHint(), ViewHint(mask=mask)) == "self"
    assert default_crop(ViewHint(box), ViewHint(mask=mask)) == "box"


def test_cli_without_boxes_localises_and_says_so(files, tmp_path, capsys, monkeypatch):
    """No box: ``--crop self`` by default; a view with a mask keeps its mask's box (the half-known case)."""
    import horyon.localise.self_localise as self_localise
    from horyon.core.contracts import Localisation

    seen = []

    def fake_localise(self, rgb, prompt, image_name="view"):
        seen.append(image_name)
        return Localisation(None, 0.1, f"{image_name}: {prompt!r} not found (localiser confidence 0.10 < 0.50)")

    def fake_init(self, **options):  # no model: the shipped localiser is not what this test is about
        self.min_confidence, self.relative_threshold = 0.5, 0.5
        self._fingerprint, self.cache = "fake", self_localise.DetectionCache(None)
        self.config, self.scorer, self.min_region_confidence = self_localise.SelfLocaliserConfig(proposals="none"), None, 0.2

    monkeypatch.setattr(self_localise.SelfLocaliser, "localise", fake_localise)
    monkeypatch.setattr(self_localise.SelfLocaliser, "__init__", fake_init)
    out = tmp_path / "r.json"
    assert main(cli(files, "--out", str(out))) == 1
    err = capsys.readouterr().err
    assert "offline localiser" in err and "not found" in err
    res = json.loads(out.read_text())
    assert res["crop"] == "self" and "not found" in res["reason"] and seen == ["anchor"]
    seen.clear()
    assert main(cli(files, "--out", str(out), "--overwrite", "--anchor-mask", str(files["mask"]), "--mask", "none")) == 1
    assert "the anchor's box is kept" in capsys.readouterr().err
    assert seen == ["query"]  # the anchor keeps its mask's box; only the query is localised


# --- real data ------------------------------------------------------------------------------


def lmo_pair(root: Path, im_a: int, im_q: int, obj_id: int):
    from horyon.data.bop import BopDataset

    ds = BopDataset(root)
    sid = ds.scene_ids()[0]
    inst = lambda im: next(i for i in ds.instances(sid, im) if i.obj_id == obj_id)  # noqa: E731
    return ds, sid, inst(im_a), inst(im_q)


def test_estimate_on_lmo_files_matches_the_evaluation_path_and_gt(lmo_s2_root, tmp_path):
    from horyon.pipeline import PoseEstimator, ViewHint, pipeline_config

    ds, sid, ia, iq = lmo_pair(lmo_s2_root, 3, 102, 5)  # watering can
    scene = lmo_s2_root / "test" / f"{sid:06d}"
    cam = json.loads((scene / "scene_camera.json").read_text())
    (tmp_path / "K.json").write_text(json.dumps({"cam_K": cam["3"]["cam_K"]}))
    assert cam["3"]["cam_K"] == cam["102"]["cam_K"]
    out = tmp_path / "result.json"
    args = [
        "estimate",
        "--anchor-rgb", str(scene / "rgb/000003.png"), "--anchor-depth", str(scene / "depth/000003.png"),
        "--query-rgb", str(scene / "rgb/000102.png"), "--query-depth", str(scene / "depth/000102.png"),
        "--intrinsics", str(tmp_path / "K.json"), "--prompt", "white watering can", "--method", "xfeat",
        "--anchor-mask", str(scene / f"mask_visib/000003_{ia.inst:06d}.png"),
        "--query-mask", str(scene / f"mask_visib/000102_{iq.inst:06d}.png"),
        "--out", str(out),
    ]
    assert main(args) == 0
    T_cli = np.array(json.loads(out.read_text())["T_a2q_m"])

    # the evaluation path: dataset reader + oracle crop and mask
    pipe = PoseEstimator(pipeline_config("xfeat", crop="oracle", mask="oracle"))
    hint = lambda i: ViewHint(mask=ds.mask(sid, i.im_id, i.inst))  # noqa: E731
    est = pipe.estimate(ds.frame(sid, 3), ds.frame(sid, 102), "white watering can", hint(ia), hint(iq))
    np.testing.assert_allclose(T_cli, est.transform, atol=1e-9)

    T_gt = iq.T_m2c_mm @ invert_pose(ia.T_m2c_mm)
    T_gt[:3, 3] /= 1000.0
    centre_m = ia.T_m2c_mm[:3, 3] / 1000.0
    assert rotation_error_deg(T_cli, T_gt) < 5.0
    assert translation_error(T_cli, T_gt, at=centre_m) < 0.005
