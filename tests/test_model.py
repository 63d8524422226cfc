"""The Horyon model with the real-weight lite encoders: shapes, freezing, prompts, checkpoints."""

from __future__ import annotations

import glob

import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.model import HoryonConfig, HoryonModel, read_checkpoint
from horyon.model.encoders import build_encoder
from horyon.model.encoders.efficientnet_lite import EfficientNetLite0, lite0_weights_path, load_efficientnet_lite0

SMALL = dict(crop_size=64, fusion_dim=32, fusion_layers=2, fusion_heads=2, fusion_ffn_dim=64, decoder_channels=(32, 16, 16), feature_dim=16)


@pytest.fixture(scope="module")
def lite_encoder() -> torch.nn.Module:
    return build_encoder(HoryonConfig())


def _images(n: int, size: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def test_efficientnet_lite0_loads_strictly_and_classifies() -> None:
    state = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    model = EfficientNetLite0()
    missing, unexpected = model.load_state_dict(state, strict=True)
    assert not missing and not unexpected
    model.eval()
    with torch.no_grad():
        logits = model(_images(2, 224))
        maps = model.features(_images(1, 192))
    assert logits.shape == (2, 1000) and torch.isfinite(logits).all()
    assert {s: m.shape[1:] for s, m in maps.items()} == {
        2: (16, 96, 96), 4: (24, 48, 48), 8: (40, 24, 24), 16: (112, 12, 12), 32: (320, 6, 6)
    }


def test_efficientnet_input_statistics_match_batchnorm(lmo_s2_root) -> None:
    # On real photos the stem's BatchNorm input should sit near its ImageNet running mean: a
    # check of the input normalisation and the stem (a wrong one is off by ~1 running std).
    from horyon.io.images import read_rgb

    files = sorted(glob.glob(str(lmo_s2_root / "test" / "*" / "rgb" / "*.png")))[:4]
    x = torch.stack([torch.from_numpy(read_rgb(f)).permute(2, 0, 1).float() / 255 for f in files])
    x = torch.nn.functional.interpolate(x, (224, 288), mode="bilinear", antialias=True)
    model = load_efficientnet_lite0()
    seen = {}
    model._bn0.register_forward_hook(lambda m, i, o: seen.setdefault("x", i[0]))
    with torch.no_grad():
        probs = model(x).softmax(-1)
    gap = (seen["x"].mean((0, 2, 3)) - model._bn0.running_mean).abs().mean() / model._bn0.running_var.sqrt().mean()
    assert gap < 0.5
    assert torch.isfinite(probs).all() and (probs.max(-1).values > 0.05).all()


def test_lite_shapes_frozen_encoder_and_trainable_head(lite_encoder) -> None:
    cfg = HoryonConfig()
    model = HoryonModel(cfg, encoder=lite_encoder)
    model.train()
    assert not model.encoder.training and all(not p.requires_grad for p in model.encoder.parameters())
    assert {id(p) for p in model.trainable_parameters()} == {id(p) for p in model.head.parameters()}
    enc = model.encode(_images(2, 192), ["duck", "a yellow rubber duck"])
    assert enc.fusion_map.shape == (2, 112, 12, 12)
    assert [tuple(s.shape[1:]) for s in enc.skips] == [(40, 24, 24), (24, 48, 48), (16, 96, 96)]
    assert enc.text.shape[:2] == enc.text_mask.shape and enc.text.shape[2] == 384
    assert not enc.fusion_map.requires_grad
    out = model.decode(enc)
    assert out.features.shape == (2, 32, 96, 96) and out.mask_logits.shape == (2, 1, 96, 96)
    assert torch.allclose(out.features.norm(dim=1), torch.ones(2, 96, 96), atol=1e-5)
    (out.features.sum() + out.mask_logits.sum()).backward()
    assert all(p.grad is not None for p in model.trainable_parameters())


def test_xfeat_skip_adds_64_channels_at_stride_8(lite_encoder) -> None:
    from horyon.model.encoders.lite import LiteEncoder

    cfg = HoryonConfig(use_xfeat_skip=True, **SMALL)
    encoder = LiteEncoder(cfg, vision=lite_encoder.vision, text_encoder=lite_encoder.text_encoder)
    model = HoryonModel(cfg, encoder=encoder)
    assert model.encoder.channels == (112, 104, 24, 16)
    out = model(_images(1, 64), ["mug"])
    assert out.features.shape == (1, 16, 32, 32)


def test_padding_masks_make_prompts_independent_of_batch(lite_encoder) -> None:
    torch.manual_seed(0)
    model = HoryonModel(HoryonConfig(**SMALL), encoder=lite_encoder).eval()
    images = _images(2, 64)
    alone = model(images[:1], ["duck"])
    batched = model(images, ["duck", "a long and very detailed description of a yellow rubber duck toy"])
    assert batched.features.shape[0] == 2
    assert torch.allclose(alone.features[0], batched.features[0], atol=1e-5)
    assert torch.allclose(alone.mask_logits[0], batched.mask_logits[0], atol=1e-5)
    other = model(images[:1], ["drill"])
    assert not torch.allclose(alone.features, other.features, atol=1e-4)  # the text matters


def test_prompt_features_are_kept_per_batch_and_returned_as_copies(lite_encoder, monkeypatch) -> None:
    import horyon.model.encoders.lite as lite

    text_encoder = lite_encoder.text_encoder
    text_encoder._kept.clear()
    calls = []
    forward = text_encoder.bert.forward
    monkeypatch.setattr(text_encoder.bert, "forward", lambda *a, **kw: calls.append(1) or forward(*a, **kw))
    first, mask = text_encoder(["red mug", "red mug"])
    first.zero_()  # a caller's change does not reach the kept features
    again, mask_again = text_encoder(["red mug", "red mug"])
    assert len(calls) == 1 and torch.equal(mask, mask_again) and again.abs().sum() > 0
    text_encoder._kept.clear()
    fresh, _ = text_encoder(["red mug", "red mug"])  # encoded again: the same features
    assert torch.equal(fresh, again) and len(calls) == 2
    monkeypatch.setattr(lite, "PROMPT_BATCHES_KEPT", 2)
    for prompt in ("a", "b", "c"):
        text_encoder([prompt])
    assert [k[0] for k in text_encoder._kept] == [("b",), ("c",)]  # the oldest batch is dropped


def test_minilm_attention_is_pinned_whatever_transformers_defaults_to(lite_encoder) -> None:
    from transformers import BertModel

    from horyon.model.encoders.lite import MINILM_ATTENTION, minilm_path

    text_encoder = lite_encoder.text_encoder
    assert MINILM_ATTENTION == "eager" and text_encoder.bert.config._attn_implementation == "eager"
    text_encoder._kept.clear()
    ours, mask = text_encoder(["blue hole puncher", "red mug"])
    batch = text_encoder.tokenizer(["blue hole puncher", "red mug"], padding=True, return_tensors="pt")
    sdpa = BertModel.from_pretrained(str(minilm_path()), local_files_only=True, attn_implementation="sdpa").eval()
    with torch.no_grad():
        other = sdpa(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).last_hidden_state
    real = mask[..., None]
    assert torch.allclose(ours * real, other * real, atol=1e-4)  # the same model; only the kernel differs


def test_checkpoint_roundtrip_gives_identical_outputs(lite_encoder, tmp_path) -> None:
    torch.manual_seed(1)
    cfg = HoryonConfig(**SMALL)
    model = HoryonModel(cfg, encoder=lite_encoder).eval()
    path = model.save(tmp_path / "head.safetensors", metadata={"step": 7})
    with pytest.raises(HoryonInputError):
        model.save(path)  # never silently overwritten
    config, state, meta = read_checkpoint(path)
    assert config == cfg and meta["step"] == "7"
    loaded = HoryonModel.load(path, encoder=lite_encoder)
    images = _images(2, 64, seed=3)
    a, b = model(images, ["cup", "red cup"]), loaded(images, ["cup", "red cup"])
    assert torch.equal(a.features, b.features) and torch.equal(a.mask_logits, b.mask_logits)


def test_bad_checkpoints_and_configs_raise_input_errors(tmp_path) -> None:
    with pytest.raises(HoryonInputError):
        read_checkpoint(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(HoryonInputError):
        read_checkpoint(junk)
    with pytest.raises(HoryonInputError):
        HoryonConfig(family="clip")
    with pytest.raises(HoryonInputError):
        HoryonConfig.from_dict({"crop_size": 192, "bogus": 1})
    cfg = HoryonConfig(**SMALL)
    assert HoryonConfig.from_dict(cfg.to_dict()) == cfg


def test_encoder_rejects_bad_input(lite_encoder) -> None:
    with pytest.raises(HoryonInputError):
        lite_encoder(_images(2, 64), ["only one prompt"])
    with pytest.raises(HoryonInputError):
        lite_encoder(_images(1, 50), ["duck"])
    with pytest.raises(HoryonInputError):
        lite_encoder(_images(1, 64), [""])


@pytest.mark.parametrize("mask_channels", [None, (16, 16, 16)])
def test_head_shapes_for_both_mask_branches(mask_channels) -> None:
    from horyon.model.encoders.base import EncoderOutput
    from horyon.model.horyon import HoryonHead

    cfg = HoryonConfig(**{**SMALL, "mask_decoder_channels": mask_channels})
    head = HoryonHead(cfg, (12, 10, 8, 6), text_dim=20)
    enc = EncoderOutput(
        torch.randn(2, 12, 4, 4), [torch.randn(2, 10, 8, 8), torch.randn(2, 8, 16, 16), torch.randn(2, 6, 32, 32)],
        torch.randn(2, 5, 20), torch.tensor([[True] * 5, [True, True, False, False, False]]),
    )
    out = head(enc)
    assert out.features.shape == (2, 16, 32, 32) and out.mask_logits.shape == (2, 1, 32, 32)
    assert hasattr(head.mask_head, "stages") == (mask_channels is not None)
