"""Self-localisation: a text-conditioned heat map on the whole image → the crop's box, or "not found"."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.geometry.crop import full_crop
from horyon.localise.self_localise import SelfLocaliser, mask_box_to_full, peak_component
from horyon.core.contracts import ViewHint
from horyon.localise.config import SelfLocaliserConfig
from horyon.pipeline.registry import make_localiser
from horyon.core.frame import Intrinsics, RGBDFrame


class MaskModel(torch.nn.Module):
    """A model whose mask logits (M, M) we set; records the images it was given."""

    def __init__(self, logits: np.ndarray, crop_size: int = 64) -> None:
        super().__init__()
        self.config = SimpleNamespace(crop_size=crop_size)
        self.register_buffer("logits", torch.as_tensor(logits, dtype=torch.float32))
        self.seen: list[tuple[torch.Tensor, list[str]]] = []

    def forward(self, images: torch.Tensor, prompts: list[str]) -> SimpleNamespace:
        self.seen.append((images, prompts))
        return SimpleNamespace(mask_logits=self.logits[None, None].expand(images.shape[0], 1, -1, -1))


def make_frame(w: int = 640, h: int = 480, name: str = "view") -> RGBDFrame:
    rgb = np.full((h, w, 3), 200, np.uint8)
    return RGBDFrame(rgb, np.ones((h, w), np.float32), Intrinsics(500.0, 500.0, w / 2, h / 2, w, h), name=name)


def logits_with(*blocks: tuple[int, int, int, int], size: int = 32, value: float = 4.0) -> np.ndarray:
    """Logits −4 everywhere, ``value`` on each (x, y, w, h) block of mask pixels."""
    out = np.full((size, size), -4.0, np.float32)
    for x, y, w, h in blocks:
        out[y : y + h, x : x + w] = value
    return out


def test_box_maps_back_to_full_image_pixels():
    # 640×480 → whole-image crop: side 640, x0 = 0, y0 = −80, 64 px crop, 32² mask: 1 mask px = 20 image px.
    model = MaskModel(logits_with((4, 10, 6, 5), (25, 25, 2, 2)))
    result = SelfLocaliser(model)(make_frame(), "red mug", ViewHint())
    assert result.box_xywh == pytest.approx((80.0, 120.0, 120.0, 100.0))  # equal peaks: the larger component
    assert result.score == pytest.approx(float(torch.sigmoid(torch.tensor(4.0))))
    images, prompts = model.seen[0]
    assert images.shape == (1, 3, 64, 64) and prompts == ["red mug"]
    assert float(images.max()) <= 1.0 and float(images[0, :, 0].abs().max()) == 0.0  # top rows are padding
    assert float(images[0, :, 32, 32].mean()) == pytest.approx(200 / 255, abs=1e-6)


def test_mask_box_to_full_matches_the_crop_maps():
    crop = full_crop((300, 500), 96)  # portrait: x0 < 0
    box = mask_box_to_full((10, 3, 7, 20), 48, crop, (300, 500))
    corners = crop.crop_to_full(np.array([[20.0, 6.0], [34.0, 46.0]]))
    assert box == pytest.approx((corners[0, 0], corners[0, 1], *(corners[1] - corners[0])))
    # a box in the padding only, and one straddling the border (clipped)
    assert mask_box_to_full((0, 0, 5, 5), 48, crop, (300, 500)) is None
    clipped = mask_box_to_full((0, 0, 48, 48), 48, crop, (300, 500))
    assert clipped == pytest.approx((0.0, 0.0, 300.0, 500.0))


def test_peak_component_is_8_connected_around_the_peak():
    prob = np.zeros((10, 10), np.float32)
    prob[1, 1] = prob[2, 2] = 0.6
    prob[3, 3] = 0.9  # diagonal: one 8-connected component of 3 around the peak
    prob[6:9, 6:9] = 0.8  # larger, but not the peak
    prob[0, 9] = 0.3  # below half the peak
    box, component, peak = peak_component(prob)
    assert box == (1, 1, 3, 3) and int(component.sum()) == 3 and peak == pytest.approx(0.9)
    box, component, _ = peak_component(prob, relative_threshold=0.95)
    assert box == (3, 3, 1, 1)


def test_a_smaller_more_confident_blob_wins():
    logits = logits_with((2, 2, 10, 10), value=1.0)
    logits[20:23, 20:23] = 5.0
    result = SelfLocaliser(MaskModel(logits))(make_frame(), "mug", ViewHint())
    # cells 20..22 → crop px 40..46 → image px 400..460, y − 80
    assert result.box_xywh == pytest.approx((400.0, 320.0, 60.0, 60.0))


def test_low_confidence_or_padding_only_gives_a_reason():
    result = SelfLocaliser(MaskModel(logits_with()))(make_frame(name="anchor"), "red mug", ViewHint())
    assert result.box_xywh is None and result.score < 0.5
    assert "anchor" in result.reason and "not found" in result.reason
    # mask rows 0-3 are crop rows 0-7: all above the image (y0 = −80 px = 8 crop px)
    result = SelfLocaliser(MaskModel(logits_with((5, 0, 10, 4))))(make_frame(), "red mug", ViewHint())
    assert result.box_xywh is None and "padding" in result.reason


def test_min_confidence_option():
    logits = logits_with((4, 4, 8, 8), value=0.5)  # sigmoid(0.5) ≈ 0.62, below the default 0.7
    assert SelfLocaliser(MaskModel(logits))(make_frame(), "mug", ViewHint()).box_xywh is None
    assert SelfLocaliser(MaskModel(logits), min_confidence=0.6)(make_frame(), "mug", ViewHint()).box_xywh is not None
    for bad in ({"min_confidence": 1.0}, {"relative_threshold": 0.0}):
        with pytest.raises(HoryonInputError):
            SelfLocaliser(MaskModel(logits), **bad)


def test_missing_checkpoint_is_an_input_error(tmp_path, monkeypatch):
    with pytest.raises(HoryonInputError, match="checkpoint"):
        make_localiser("self", SelfLocaliserConfig(checkpoint=str(tmp_path / "missing.safetensors")))
    with pytest.raises(HoryonInputError, match="checkpoint"):
        make_localiser("self", SelfLocaliserConfig(checkpoint=str(tmp_path / "missing.safetensors")), cache_dir=str(tmp_path))
    with pytest.raises(HoryonInputError, match="not both"):
        SelfLocaliser(MaskModel(logits_with()), checkpoint="a.safetensors")
    import horyon.localise.self_localise as self_localise

    monkeypatch.setattr(self_localise, "default_region_scorer_path", lambda: None)
    with pytest.raises(HoryonInputError, match="region scorer.*localiser.proposals=none"):
        SelfLocaliser(MaskModel(logits_with()))
    assert SelfLocaliser(MaskModel(logits_with()), proposals="none").scorer is None
    with pytest.raises(HoryonInputError, match="proposals must be one of depth, none"):
        SelfLocaliser(MaskModel(logits_with()), proposals="edges")
    monkeypatch.setattr(self_localise, "default_localiser_path", lambda: None)
    with pytest.raises(HoryonInputError, match="--localiser"):
        SelfLocaliser()


def test_boxes_are_cached_per_image_prompt_and_model(tmp_path):
    model = MaskModel(logits_with((4, 10, 6, 5)))
    frame = make_frame()
    loc = SelfLocaliser(model, cache_dir=tmp_path)
    first = loc(frame, "red mug", ViewHint())
    assert loc(frame, "red mug", ViewHint()) == first and len(model.seen) == 1
    again = SelfLocaliser(model, cache_dir=tmp_path)  # a resumed run reads the JSON file
    assert again(frame, "red mug", ViewHint()) == first and len(model.seen) == 1
    (record,) = [json.loads(p.read_text()) for p in tmp_path.glob("*.json")]
    assert record["localiser"] == "self" and record["detections"][0]["box_xyxy"] == pytest.approx([80, 120, 200, 220])
    other_weights = MaskModel(logits_with((0, 20, 3, 3)))
    assert SelfLocaliser(other_weights, cache_dir=tmp_path)(frame, "red mug", ViewHint()) != first
    assert len(other_weights.seen) == 1
    empty = MaskModel(logits_with())
    SelfLocaliser(empty, cache_dir=tmp_path)(frame, "red mug", ViewHint())
    cached_empty = SelfLocaliser(empty, cache_dir=tmp_path)(frame, "red mug", ViewHint())
    assert cached_empty.box_xywh is None and "not found" in cached_empty.reason and len(empty.seen) == 1


def small_lite_model():
    from horyon.model.config import HoryonConfig
    from horyon.model.horyon import HoryonModel

    torch.manual_seed(0)
    config = HoryonConfig(
        family="lite", crop_size=64, feature_dim=8, fusion_dim=32, fusion_layers=1, fusion_heads=2,
        fusion_ffn_dim=32, decoder_channels=(16, 16, 16), norm_groups=4,
    )
    return HoryonModel(config).eval()


def lite_frame() -> RGBDFrame:
    frame = make_frame(160, 120)
    frame.rgb[40:80, 60:100] = (220, 30, 30)
    return frame


def tiny_localiser():
    from horyon.model.localiser import LocaliserConfig, LocaliserModel

    torch.manual_seed(0)
    config = LocaliserConfig(image_size=64, fusion_dim=16, fusion_layers=1, fusion_heads=2, fusion_ffn_dim=16,
                             decoder_channels=(8, 8), norm_groups=4)
    return LocaliserModel(config).eval()


def test_tiny_localiser_end_to_end(tmp_path):
    """A randomly initialised tiny localiser (real encoders) drives the stage; its checkpoint reloads."""
    frame = lite_frame()
    model = tiny_localiser()
    loc = SelfLocaliser(model, min_confidence=0.01)
    prob, crop = loc.predict_mask(frame.rgb, "red mug")
    assert prob.shape == (16, 16) and crop.size == 64 and np.all((prob >= 0) & (prob <= 1))
    result = loc(frame, "red mug", ViewHint())
    box_cells, _, peak = peak_component(prob)
    assert result.score == pytest.approx(peak)
    if result.box_xywh is not None:
        assert result.box_xywh == pytest.approx(mask_box_to_full(box_cells, 16, crop, (160, 120)))
    path = model.save(tmp_path / "loc.safetensors")
    from_file = make_localiser("self", SelfLocaliserConfig(checkpoint=str(path), min_confidence=0.01))
    assert from_file(frame, "red mug", ViewHint()) == result
    assert make_localiser("self", SelfLocaliserConfig(checkpoint=path)).model is from_file.model  # loaded once per process


@pytest.mark.slow
def test_lite_model_from_checkpoint(tmp_path):
    model = small_lite_model()
    frame = lite_frame()
    expected = SelfLocaliser(model)(frame, "red mug", ViewHint())
    path = model.save(tmp_path / "lite.safetensors")
    from_file = make_localiser("self", SelfLocaliserConfig(checkpoint=str(path)))
    assert from_file(frame, "red mug", ViewHint()) == expected
    assert make_localiser("self", SelfLocaliserConfig(checkpoint=str(path))).model is from_file.model  # loaded once per process
