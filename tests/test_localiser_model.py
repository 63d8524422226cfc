"""The whole-image localiser: config, a tiny-config training step, and the shipped model's text sense."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.model.localiser import LocaliserConfig, LocaliserModel
from horyon.train.localiser import localiser_loss

TINY = dict(image_size=64, fusion_dim=16, fusion_layers=1, fusion_heads=2, fusion_ffn_dim=16, decoder_channels=(8, 8), norm_groups=4)


def test_config_checks_and_round_trip():
    cfg = LocaliserConfig(**TINY)
    assert LocaliserConfig.from_dict(cfg.to_dict()) == cfg and cfg.heat_size == 16
    for bad in ({"image_size": 100}, {"fusion_dim": 18}, {"decoder_channels": (8, 8, 8)}):
        with pytest.raises(HoryonInputError):
            LocaliserConfig(**{**TINY, **bad})
    with pytest.raises(HoryonInputError, match="unknown key"):
        LocaliserConfig.from_dict({"image_sise": 64})


def test_loss_rewards_the_right_heat_map():
    heat = torch.zeros(2, 1, 8, 8)
    heat[0, 0, 2:4, 2:4] = 1.0  # sample 1: object absent (empty target)
    good = torch.full((2, 1, 8, 8), -6.0)
    good[0, 0, 2:4, 2:4] = 6.0
    bad = -good
    lg, lb = localiser_loss(good, heat, 1.0, 0.5), localiser_loss(bad, heat, 1.0, 0.5)
    assert float(lg["loss"]) < 0.1 < float(lb["loss"])
    assert float(lg["dice"]) < 0.05 and float(lg["peak"]) < 0.01
    # an absent object's sample contributes no Dice term
    only_absent = localiser_loss(good[1:], heat[1:], 1.0, 0.5)
    assert float(only_absent["dice"]) == 0.0


def test_tiny_training_step_lowers_the_loss(tmp_path):
    """One optimisation loop of the localisation path on cached encoder outputs, tiny config."""
    from horyon.model.encoders.base import EncoderOutput

    torch.manual_seed(0)
    model = LocaliserModel(LocaliserConfig(**TINY))
    images = torch.rand(4, 3, 64, 64)
    images[:, :, 16:40, 20:44] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]
    with torch.no_grad():
        enc = model.encode(images, ["red can"] * 2 + ["blue ball"] * 2)
    heat = torch.zeros(4, 1, 16, 16)
    heat[:2, 0, 4:10, 5:11] = 1.0  # "red can" is there, "blue ball" is not
    from horyon.model.localiser import colour_cues

    cues = colour_cues(images)
    opt = torch.optim.Adam(model.head.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        batch = EncoderOutput(enc.fusion_map, enc.skips[:2], enc.text, enc.text_mask)
        loss = localiser_loss(model.head(batch, cues), heat, 1.0, 0.5)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    path = model.save(tmp_path / "tiny.safetensors")
    again = LocaliserModel.load(path)
    with torch.no_grad():
        assert torch.allclose(again(images, ["red can"] * 4).mask_logits, model.eval()(images, ["red can"] * 4).mask_logits, atol=1e-5)
    with pytest.raises(HoryonInputError, match="exists"):
        model.save(path)


# --- the shipped localiser on synthetic scenes it never saw --------------------------------------


def two_can_scene(seed: int):
    """A red and a blue can of the same shape on a textured plane, no other object; one view."""
    from horyon.synth import catalog, shapes, textures
    from horyon.synth.catalog import SynthObject
    from horyon.synth.scene import SceneConfig, render_view, sample_camera, sample_layout

    rng = np.random.default_rng(seed)
    cans = []
    for k, colour in enumerate(((200, 30, 30), (30, 70, 200))):
        mesh = catalog.to_mesh(shapes.can(34.0, 115.0), textures.solid(np.array(colour)), f"can{k}")
        cans.append(SynthObject(k + 1, "can", "cylindrical", "metal", "solid", mesh))
    cfg = SceneConfig(distractors=(0, 0), distance_mm=(500.0, 700.0), elevation_deg=(35.0, 60.0))
    layout = sample_layout(cans, rng, cfg)
    view = render_view(layout, sample_camera(layout, rng, cfg), cfg, rng)
    return view


@pytest.fixture(scope="module")
def shipped():
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_localiser_path

    if default_localiser_path() is None:
        pytest.skip("no packaged localiser in this install")
    return SelfLocaliser()


def _frame(view):
    from horyon.core.frame import Intrinsics, RGBDFrame
    from horyon.synth.scene import SceneConfig

    K = SceneConfig().K
    H, W = view.rgb.shape[:2]
    return RGBDFrame(view.rgb, view.depth_mm / 1000.0, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], W, H), name="synthetic")


@pytest.mark.parametrize("proposals, options", [("none", {"min_confidence": 0.3}), ("depth", {"min_region_confidence": 0.01})])
def test_prompt_picks_the_right_one_of_two_same_shaped_objects(shipped, proposals, options):
    """A red and a blue can: the prompt's colour decides which one is boxed, over ten scenes.

    Both paths, each with a threshold below its default (the defaults are tuned to say "not found"
    for absent objects, and miss some of these plain cans): the heat map alone at 0.3 (default 0.7),
    the region scorer over depth proposals at 0.01 (default 0.2), i.e. its choice between the two
    cans. The box must overlap the right can (IoU ≥ 0.5) in at least 16 of the 20 queries and the
    wrong one never.
    """
    from horyon.geometry.crop import box_from_mask
    from horyon.localise.scoring import box_iou_xywh
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.core.contracts import ViewHint

    loc = SelfLocaliser(shipped.model, proposals=proposals, **options)
    right = wrong = asked = 0
    for seed in range(10):
        view = two_can_scene(seed)
        boxes = [box_from_mask(m) for m in view.masks_visib]
        if any(b is None for b in boxes):
            continue
        frame = _frame(view)
        for k, prompt in enumerate(("red metal can", "blue metal can")):
            result = loc(frame, prompt, ViewHint())
            asked += 1
            if result.box_xywh is not None:
                right += box_iou_xywh(result.box_xywh, boxes[k]) >= 0.5
                wrong += box_iou_xywh(result.box_xywh, boxes[1 - k]) >= 0.5
    assert asked >= 16 and right >= 0.8 * asked and wrong == 0, (right, wrong, asked)


@pytest.mark.parametrize("proposals", ["none", "depth"])
def test_prompt_of_an_absent_object_is_not_found(shipped, proposals):
    from horyon.core.contracts import ViewHint
    from horyon.localise.self_localise import SelfLocaliser

    frame = _frame(two_can_scene(3))
    result = SelfLocaliser(shipped.model, proposals=proposals)(frame, "yellow plastic traffic cone", ViewHint())
    assert result.box_xywh is None and "not found" in result.reason
    if proposals == "depth":
        assert "depth proposals" in result.reason
