"""The ``gdino`` encoder family and the GroundingDINO localiser, on tiny random GroundingDINO configs."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

transformers = pytest.importorskip("transformers")

from horyon.geometry.crop import square_crop_from_box  # noqa: E402
from horyon.weights import gdino as hub  # noqa: E402
from horyon.localise.gdino import GroundingDinoLocaliser, boxes_to_full_image  # noqa: E402
from horyon.model.config import HoryonConfig  # noqa: E402
from horyon.model.encoders import build_encoder  # noqa: E402
from horyon.model.encoders.gdino import GDinoEncoder, normalise_prompt, offline_bert_tokenizer  # noqa: E402
from horyon.core.contracts import ViewHint  # noqa: E402
from horyon.core.frame import Intrinsics, RGBDFrame  # noqa: E402

# A tiny GroundingDINO: Swin with 8 channels and one block per stage, a 1-layer 16-d BERT.
TINY = dict(
    d_model=32,
    encoder_layers=1,
    decoder_layers=2,
    encoder_attention_heads=2,
    decoder_attention_heads=2,
    encoder_ffn_dim=16,
    decoder_ffn_dim=16,
    num_queries=6,
    encoder_n_points=2,
    decoder_n_points=2,
    max_text_len=32,
    backbone_config=dict(
        model_type="swin", embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4, out_indices=[2, 3, 4]
    ),
    text_config=dict(
        model_type="bert",
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=16,
        max_position_embeddings=64,
    ),
)


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory):
    """A GroundingDINO folder as ``save_pretrained`` writes it (weights, config, processor, tokenizer)."""
    from transformers import (
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessorPil,
        GroundingDinoProcessor,
    )

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("gdino-tiny")
    GroundingDinoForObjectDetection(GroundingDinoConfig(**TINY)).save_pretrained(folder)
    image_processor = GroundingDinoImageProcessorPil(size={"shortest_edge": 96, "longest_edge": 160})
    GroundingDinoProcessor(image_processor=image_processor, tokenizer=offline_bert_tokenizer()).save_pretrained(folder)
    yield folder
    hub.clear_cache()


def make_frame(rgb: np.ndarray, name: str = "view") -> RGBDFrame:
    h, w = rgb.shape[:2]
    return RGBDFrame(rgb, np.ones((h, w), np.float32), Intrinsics(500.0, 500.0, w / 2, h / 2, w, h), name=name)


# ----------------------------------------------------------------------------- encoder


def test_normalise_prompt():
    assert normalise_prompt("  Yellow  Rubber DUCK ") == "yellow rubber duck."
    assert normalise_prompt("red mug.") == "red mug."


def test_encoder_shapes_and_strides():
    torch.manual_seed(0)
    enc = build_encoder(HoryonConfig(family="gdino", crop_size=64, gdino_config=TINY, max_text_tokens=12))
    assert isinstance(enc, GDinoEncoder)
    assert enc.channels == (32, 16, 8, 8) and enc.text_dim == 32
    prompts = ["Red mug", "a big yellow rubber duck on a wooden table near the window and a lamp"]
    for S in (64, 96):
        out = enc(torch.rand(2, 3, S, S), prompts)
        assert out.fusion_map.shape == (2, 32, S // 16, S // 16)
        assert [tuple(s.shape) for s in out.skips] == [(2, 16, S // 8, S // 8), (2, 8, S // 4, S // 4), (2, 8, S // 2, S // 2)]
        # [CLS] red mug . [SEP] = 5 real tokens, the long prompt is truncated to max_text_tokens.
        assert out.text.shape == (2, 12, 32)
        assert out.text_mask.tolist()[0] == [True] * 5 + [False] * 7 and bool(out.text_mask[1].all())
        assert all(torch.isfinite(t).all() for t in [out.fusion_map, out.text, *out.skips])
        assert all(t.is_contiguous() for t in [out.fusion_map, *out.skips])


def test_horyon_model_with_gdino_family_trains_only_its_head():
    from horyon.model.horyon import HoryonModel

    torch.manual_seed(0)
    config = HoryonConfig(
        family="gdino", crop_size=64, gdino_config=TINY, feature_dim=8, fusion_dim=32, fusion_layers=1,
        fusion_heads=2, fusion_ffn_dim=32, decoder_channels=(16, 16, 16), norm_groups=4,
    )
    model = HoryonModel(config)
    model.train()
    out = model(torch.rand(2, 3, 64, 64), ["red mug", "a yellow rubber duck"])
    assert out.features.shape == (2, 8, 32, 32) and out.mask_logits.shape == (2, 1, 32, 32)
    (out.features.square().sum() + out.mask_logits.sum()).backward()
    assert not model.encoder.training
    assert all(p.grad is None for p in model.encoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.head.parameters())


def test_encoder_is_frozen_and_stays_eval():
    enc = GDinoEncoder(transformers.GroundingDinoConfig(**TINY))
    parent = torch.nn.Sequential(enc)
    parent.train()
    assert not enc.training and not any(m.training for m in enc.modules())
    assert not any(p.requires_grad for p in enc.parameters())
    images = torch.rand(1, 3, 64, 64)
    a, b = enc(images, ["mug"]), enc(images, ["mug"])
    assert torch.equal(a.fusion_map, b.fusion_map) and torch.equal(a.skips[2], b.skips[2])
    assert not a.fusion_map.requires_grad


def test_encoder_maps_are_groundingdinos_own():
    """The fusion map and text features equal what GroundingDinoModel computes internally."""
    torch.manual_seed(1)
    model = transformers.GroundingDinoModel(transformers.GroundingDinoConfig(**TINY)).eval()
    tok = offline_bert_tokenizer()
    enc = GDinoEncoder(model, tokenizer=tok)
    seen = {}
    model.input_proj_vision[1].register_forward_hook(lambda m, i, o: seen.__setitem__("s16", o))
    model.text_projection.register_forward_hook(lambda m, i, o: seen.__setitem__("text", o))
    images = torch.rand(2, 3, 64, 64)
    tokens = tok(["red mug.", "a yellow duck."], padding="longest", return_tensors="pt")
    pixel_values = (images - enc.mean) / enc.std
    with torch.no_grad():
        model(pixel_values=pixel_values, input_ids=tokens.input_ids, attention_mask=tokens.attention_mask,
              token_type_ids=tokens.token_type_ids)
    out = enc(images, ["Red mug", "a yellow duck"])
    torch.testing.assert_close(out.fusion_map, seen["s16"])
    torch.testing.assert_close(out.text, seen["text"])
    assert torch.equal(out.text_mask, tokens.attention_mask.bool())


def test_encoder_rejects_bad_images():
    enc = GDinoEncoder(transformers.GroundingDinoConfig(**TINY))
    with pytest.raises(ValueError, match="multiple of 32"):
        enc(torch.rand(1, 3, 48, 48), ["mug"])
    with pytest.raises(ValueError, match="prompts"):
        enc(torch.rand(2, 3, 64, 64), ["mug"])


def test_encoder_and_detector_share_one_load(tiny_folder):
    loaded = hub.load_grounding_dino(tiny_folder)
    assert hub.load_grounding_dino(str(tiny_folder)) is loaded
    enc = build_encoder(HoryonConfig(family="gdino", crop_size=64, gdino_name_or_path=str(tiny_folder)))
    assert enc.swin is loaded.detector.model.backbone.conv_encoder.model
    assert enc.tokenizer is loaded.processor.tokenizer
    loc = GroundingDinoLocaliser(detector=str(tiny_folder))
    assert loc.loaded is loaded


# ----------------------------------------------------------------------------- detector


def test_boxes_to_full_image_scaling():
    boxes = boxes_to_full_image(torch.tensor([[0.5, 0.25, 0.2, 0.1], [0.95, 0.5, 0.2, 2.0]]), (640, 480))
    assert boxes[0].tolist() == pytest.approx([256.0, 96.0, 384.0, 144.0])
    assert boxes[1].tolist() == pytest.approx([544.0, 0.0, 640.0, 480.0])  # clipped to the image


def test_tiny_detector_matches_official_post_processing(tiny_folder):
    """End to end on a real (tiny, random) model: boxes in full-image pixels as transformers scales them."""
    loaded = hub.load_grounding_dino(tiny_folder)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    loc = GroundingDinoLocaliser(loaded=loaded, box_threshold=0.0, text_threshold=0.0)
    dets = loc.detect(rgb, "Red Mug")
    inputs = loaded.processor(images=rgb, text="red mug.", return_tensors="pt")
    with torch.no_grad():
        outputs = loaded.detector(**inputs)
    ref = loaded.processor.post_process_grounded_object_detection(
        outputs, inputs.input_ids, threshold=0.0, text_threshold=0.0, target_sizes=[(480, 640)]
    )[0]
    ref_boxes = ref["boxes"].double()
    ref_boxes[:, 0::2] = ref_boxes[:, 0::2].clamp(0, 640)
    ref_boxes[:, 1::2] = ref_boxes[:, 1::2].clamp(0, 480)
    keep = (ref_boxes[:, 2] > ref_boxes[:, 0]) & (ref_boxes[:, 3] > ref_boxes[:, 1])
    order = torch.argsort(ref["scores"][keep], descending=True)
    assert len(dets) == int(keep.sum()) > 0
    np.testing.assert_allclose([d.box_xyxy for d in dets], ref_boxes[keep][order].numpy(), atol=1e-3)
    np.testing.assert_allclose([d.score for d in dets], ref["scores"][keep][order].numpy(), atol=1e-6)
    loc_strict = GroundingDinoLocaliser(loaded=loaded, box_threshold=0.5, text_threshold=0.0)
    assert all(d.score > 0.5 for d in loc_strict.detect(rgb, "red mug"))


class ForgedDetector(torch.nn.Module):
    """Returns fixed GroundingDINO outputs: ``token_probs`` (Q, T) over the prompt's tokens, ``boxes`` (Q, 4) cxcywh."""

    def __init__(self, token_probs: list[list[float]], boxes: list[list[float]], max_text_len: int = 32) -> None:
        super().__init__()
        self.anchor = torch.nn.Parameter(torch.zeros(1))
        self.token_probs = torch.tensor(token_probs, dtype=torch.float64)
        self.boxes = torch.tensor(boxes, dtype=torch.float32)
        self.max_text_len = max_text_len
        self.calls = 0

    def forward(self, input_ids, **kwargs):
        self.calls += 1
        q, t = self.token_probs.shape
        assert input_ids.shape[1] == t, "forged probabilities must cover every prompt token"
        logits = torch.full((1, q, self.max_text_len), -torch.inf)
        logits[0, :, :t] = torch.logit(self.token_probs).float()
        return SimpleNamespace(logits=logits, pred_boxes=self.boxes[None])


def forged_localiser(tiny_folder, probs, boxes, **kw) -> tuple[GroundingDinoLocaliser, ForgedDetector]:
    processor = hub.load_grounding_dino(tiny_folder).processor
    fake = ForgedDetector(probs, boxes)
    cache_dir = kw.pop("cache_dir", None)
    return GroundingDinoLocaliser(loaded=hub.GroundingDino(fake, processor, source="forged"), cache_dir=cache_dir, **kw), fake


# Tokens of "red mug.": [CLS] red mug . [SEP]
PROBS = [
    [0.01, 0.90, 0.60, 0.30, 0.01],  # A: kept (score 0.90, "red mug")
    [0.01, 0.30, 0.20, 0.10, 0.01],  # B: score 0.30 < box threshold 0.35
    [0.80, 0.10, 0.10, 0.70, 0.70],  # C: score 0.80 only on special tokens and '.', no word > 0.25
    [0.01, 0.10, 0.40, 0.05, 0.01],  # D: kept (score 0.40, "mug")
]
BOXES = [[0.5, 0.25, 0.2, 0.1], [0.1, 0.1, 0.1, 0.1], [0.5, 0.5, 0.5, 0.5], [0.25, 0.75, 0.1, 0.2]]


def test_thresholds_and_labels_on_forged_outputs(tiny_folder):
    loc, _ = forged_localiser(tiny_folder, PROBS, BOXES)
    dets = loc.detect(np.zeros((480, 640, 3), np.uint8), "Red Mug")
    assert [round(d.score, 6) for d in dets] == [0.9, 0.4]
    assert [d.label for d in dets] == ["red mug", "mug"]
    assert dets[0].box_xyxy == pytest.approx((256.0, 96.0, 384.0, 144.0))
    assert dets[1].box_xyxy == pytest.approx((128.0, 312.0, 192.0, 408.0))
    loose, _ = forged_localiser(tiny_folder, PROBS, BOXES, box_threshold=0.2, text_threshold=0.05)
    assert len(loose.detect(np.zeros((480, 640, 3), np.uint8), "red mug")) == 4


def test_best_box_feeds_a_crop_that_maps_back_exactly(tiny_folder):
    loc, _ = forged_localiser(tiny_folder, PROBS, BOXES)
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[96:144, 256:384] = 255  # the object exactly where box A says
    result = loc(make_frame(rgb), "red mug", ViewHint())
    assert result.box_xywh == pytest.approx((256.0, 96.0, 128.0, 48.0)) and result.score == pytest.approx(0.9)
    crop = square_crop_from_box(result.box_xywh, 64, (640, 480), margin=1.25)
    corners = np.array([[256.0, 96.0], [384.0, 144.0]])
    np.testing.assert_allclose(crop.crop_to_full(crop.full_to_crop(corners)), corners, atol=1e-9)
    np.testing.assert_allclose(crop.full_to_crop(corners).mean(axis=0), [32.0, 32.0], atol=1e-9)
    # the object's pixels land where the box's crop coordinates say (crop side 160 px → 0.4 crop px / px)
    object_in_crop = crop.apply(rgb[..., 0] > 0, "nearest")
    v, u = np.nonzero(object_in_crop)
    (x0, y0), (x1, y1) = crop.full_to_crop(corners)
    assert (u.min(), u.max() + 1, v.min(), v.max() + 1) == (round(x0), round(x1), round(y0), round(y1))


def test_empty_detections_give_a_reason(tiny_folder):
    low = [[0.01, 0.2, 0.2, 0.1, 0.01]]
    loc, _ = forged_localiser(tiny_folder, low, [[0.5, 0.5, 0.2, 0.2]])
    result = loc(make_frame(np.zeros((48, 64, 3), np.uint8), name="q0"), "red mug", ViewHint())
    assert result.box_xywh is None and result.score == 0.0
    assert "no box above threshold" in result.reason and "q0" in result.reason and "red mug." in result.reason


def test_detection_cache_in_memory_and_on_disk(tiny_folder, tmp_path):
    rgb = np.zeros((480, 640, 3), np.uint8)
    loc, fake = forged_localiser(tiny_folder, PROBS, BOXES, cache_dir=tmp_path)
    first = loc.detect(rgb, "red mug", image_name="scene1/000001")
    assert loc.detect(rgb, "Red  Mug.") == first and fake.calls == 1  # same normalised prompt: cached
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1
    record = json.loads(files[0].read_text())
    assert record["prompt"] == "red mug." and record["image"] == "scene1/000001" and record["box_threshold"] == 0.35
    assert record["detections"][0]["box_xyxy"] == pytest.approx([256.0, 96.0, 384.0, 144.0])
    # a new localiser (e.g. a resumed evaluation) reads the file instead of running the detector
    loc2, fake2 = forged_localiser(tiny_folder, PROBS, BOXES, cache_dir=tmp_path)
    assert loc2.detect(rgb, "red mug") == first and fake2.calls == 0
    # other thresholds, image or prompt: a different key
    loc3, fake3 = forged_localiser(tiny_folder, PROBS, BOXES, cache_dir=tmp_path, box_threshold=0.5)
    assert [d.score for d in loc3.detect(rgb, "red mug")] == pytest.approx([0.9]) and fake3.calls == 1
    rgb2 = rgb.copy()
    rgb2[0, 0, 0] = 1
    assert loc.cache_key(rgb2, "red mug") != loc.cache_key(rgb, "red mug") != loc.cache_key(rgb, "blue mug")
    # a damaged cache file is recomputed, not trusted
    files[0].write_text("{not json")
    loc4, fake4 = forged_localiser(tiny_folder, PROBS, BOXES, cache_dir=tmp_path)
    assert loc4.detect(rgb, "red mug") == first and fake4.calls == 1
    assert json.loads(files[0].read_text())["key"] == files[0].stem


def test_threshold_options_are_validated(tiny_folder):
    with pytest.raises(ValueError, match="box_threshold"):
        forged_localiser(tiny_folder, PROBS, BOXES, box_threshold=1.5)


def test_registry_builds_the_localiser_from_a_folder(tiny_folder, tmp_path):
    from horyon.localise.config import GdinoConfig
    from horyon.pipeline.registry import make_localiser

    loc = make_localiser("gdino", GdinoConfig(detector=str(tiny_folder), box_threshold=0.0, text_threshold=0.0), cache_dir=tmp_path)
    assert isinstance(loc, GroundingDinoLocaliser) and loc.loaded is hub.load_grounding_dino(tiny_folder)
    rng = np.random.default_rng(1)
    result = loc(make_frame(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)), "blue bowl", ViewHint())
    x, y, w, h = result.box_xywh
    assert 0 <= x and 0 <= y and w > 0 and h > 0 and x + w <= 160 and y + h <= 120
    assert len(list(tmp_path.glob("*.json"))) == 1
