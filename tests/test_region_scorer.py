"""The region scorer: descriptors, a tiny-config training step, checkpoints, and its recipe plumbing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.model.region_scorer import (
    GEOMETRY_DIM, RegionScorer, RegionScorerConfig, RegionScorerEnsemble, head_members, region_descriptors, scorer_loss,
)
from horyon.synth.colors import COLOUR_NAMES
from horyon.train.region_scorer import matched_regions

TINY = dict(image_size=64, cnn_strides=(8,), hidden=16)


def two_patch_image():
    rgb = np.full((48, 64, 3), 90, np.uint8)
    labels = np.zeros((48, 64), np.int32)
    rgb[8:24, 4:20] = (220, 30, 30)
    labels[8:24, 4:20] = 1
    rgb[20:44, 36:60] = (30, 60, 210)
    labels[20:44, 36:60] = 2
    return rgb, labels


def test_descriptors_name_each_region_s_colour():
    rgb, labels = two_patch_image()
    maps = {8: torch.randn(40, 8, 8)}
    d = region_descriptors(rgb, labels, 2, maps, 64)
    assert d.shape == (2, RegionScorerConfig(**TINY).descriptor_dim) and d.dtype == np.float32
    names = list(COLOUR_NAMES)
    assert d[0, names.index("red")] == 1.0 and d[1, names.index("blue")] == 1.0
    assert np.isclose(np.exp(d[1, -2] * 5.0), 24 * 24 / (48 * 64))  # log area share
    assert np.isclose(d[0, -1], 0.0)  # square: log aspect 0
    with pytest.raises(HoryonInputError, match="differ in size"):
        region_descriptors(rgb[:10], labels, 2, maps, 64)


def test_per_label_sums_counted_in_one_pass_equal_each_label_s_own_mean():
    from horyon.model.region_scorer import _per_label_cell_mean, _per_label_shares

    rng = np.random.default_rng(0)
    n, cells, classes = 5, 36, 12
    labels = rng.integers(1, n + 1, 4000)
    labels[labels == 4] = 1  # region 4 has no pixel: zeros, not NaN
    cls, cell = rng.integers(0, classes, 4000), rng.integers(0, cells, 4000)
    values = rng.normal(size=(cells, 7)).astype(np.float32)
    shares, means = _per_label_shares(labels, cls, n, classes), _per_label_cell_mean(labels, cell, values, n)
    for k in range(1, n + 1):
        mine = labels == k
        expect_shares = np.bincount(cls[mine], minlength=classes) / max(mine.sum(), 1)
        expect_means = values[cell[mine]].astype(np.float64).mean(0) if mine.any() else np.zeros(7)
        np.testing.assert_array_equal(shares[k - 1], expect_shares)
        np.testing.assert_allclose(means[k - 1], expect_means, rtol=1e-12, atol=1e-12)
    assert not shares[3].any() and not means[3].any()


def test_colour_exposure_reads_the_colours_of_a_dark_image_brightened_and_leaves_the_cnn_columns():
    from horyon.synth.colors import exposure_gained

    rgb, labels = two_patch_image()
    rgb[labels == 1] = (150, 150, 150)  # a white patch seen dark: black by its value
    dark = (rgb * 0.5).astype(np.uint8)
    lit = exposure_gained(dark, 0.5)
    assert np.isclose(np.median(lit.max(axis=-1)) / 255.0, 0.5, atol=0.01)
    assert exposure_gained(np.zeros_like(dark), 0.5).max() == 0  # the gain is capped: black stays black
    with pytest.raises(ValueError, match="target_value"):
        exposure_gained(dark, 0.0)
    maps = {8: torch.randn(40, 8, 8)}
    raw = region_descriptors(dark, labels, 2, maps, 64)
    named = region_descriptors(dark, labels, 2, maps, 64, colour_rgb=exposure_gained(dark, 0.9))
    white, black = COLOUR_NAMES.index("white"), COLOUR_NAMES.index("black")
    assert raw[0, black] == 1.0 and named[0, white] == 1.0
    colour_cols = len(COLOUR_NAMES) + 6
    np.testing.assert_array_equal(raw[:, colour_cols:], named[:, colour_cols:])  # CNN features, area and aspect
    scorer = RegionScorer(RegionScorerConfig(**TINY, colour_exposure=0.9))
    np.testing.assert_allclose(scorer.descriptors(dark, labels, 2)[:, :colour_cols], named[:, :colour_cols], atol=1e-6)
    with pytest.raises(HoryonInputError, match="colour_exposure"):
        RegionScorerConfig(colour_exposure=1.5)


def test_config_checks_and_round_trip():
    cfg = RegionScorerConfig(**TINY)
    assert RegionScorerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(HoryonInputError, match="cnn_strides"):
        RegionScorerConfig(cnn_strides=(32,))
    with pytest.raises(HoryonInputError, match="multiple of 32"):
        RegionScorerConfig(image_size=100)


def test_regions_are_matched_to_masks_by_iou():
    _, labels = two_patch_image()
    red = labels == 1
    half = np.zeros_like(red)
    half[8:24, 4:10] = True  # covers under half of region 1
    assert matched_regions(labels, 2, [labels == 2, red, half, np.zeros_like(red)], 0.5) == [1, 0, -1, -1]
    assert matched_regions(np.zeros_like(labels), 0, [red], 0.5) == [-1]


def test_tiny_training_step_learns_colour_words(tmp_path):
    torch.manual_seed(0)
    scorer = RegionScorer(RegionScorerConfig(**TINY))
    rgb, labels = two_patch_image()
    d = torch.from_numpy(scorer.descriptors(rgb, labels, 2))[None].repeat(3, 1, 1)
    valid = torch.ones(3, 2, dtype=torch.bool)
    text = scorer.sentence(["red box", "blue box", "yellow duck"])
    target = torch.tensor([0, 1, -1])  # the last prompt: "not here"
    opt = torch.optim.Adam(scorer.head.parameters(), lr=1e-2)
    losses = []
    for _ in range(40):
        loss = scorer_loss(scorer.head(d, valid, text), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]
    probs = scorer.probabilities(d[0].numpy(), "blue box")
    assert probs.shape == (3,) and np.isclose(probs.sum(), 1.0) and int(np.argmax(probs)) == 1
    path = scorer.save(tmp_path / "tiny.safetensors")
    again = RegionScorer.load(path)
    assert np.allclose(again.probabilities(d[0].numpy(), "blue box"), probs, atol=1e-5)
    with pytest.raises(HoryonInputError, match="exists"):
        scorer.save(path)
    with pytest.raises(HoryonInputError, match="not a horyon region-scorer"):
        from horyon.weights import default_localiser_path

        RegionScorer.load(default_localiser_path())


def test_ensemble_averages_member_logits_and_round_trips(tmp_path):
    torch.manual_seed(0)
    scorer = RegionScorer(RegionScorerConfig(**TINY, members=3))
    assert isinstance(scorer.head, RegionScorerEnsemble) and len(head_members(scorer.head)) == 3
    rgb, labels = two_patch_image()
    d = torch.from_numpy(scorer.descriptors(rgb, labels, 2))[None]
    valid = torch.ones(1, 2, dtype=torch.bool)
    text = scorer.sentence(["red box"])
    each = torch.stack([m(d, valid, text) for m in scorer.head.members])
    assert not torch.allclose(each[0], each[1])  # members start apart
    assert torch.allclose(scorer.head(d, valid, text), each.mean(0))
    again = RegionScorer.load(scorer.save(tmp_path / "ens.safetensors"))
    assert again.config.members == 3
    assert np.allclose(again.probabilities(d[0].numpy(), "red box"), scorer.probabilities(d[0].numpy(), "red box"), atol=1e-6)
    single = RegionScorer(RegionScorerConfig(**TINY))
    assert head_members(single.head) == [single.head]
    with pytest.raises(HoryonInputError, match="members"):
        RegionScorerConfig(members=0)


def test_prompt_embeddings_are_kept_and_equal_the_sentence(monkeypatch):
    import horyon.model.encoders.lite as lite

    scorer = RegionScorer(RegionScorerConfig(**TINY))
    text_encoder = scorer.encoder.text_encoder
    text_encoder._kept.clear()
    calls = []
    forward = text_encoder.bert.forward
    monkeypatch.setattr(text_encoder.bert, "forward", lambda *a, **kw: calls.append(1) or forward(*a, **kw))
    first = scorer.prompt_embedding("red box")
    assert torch.equal(first, scorer.sentence(["red box"]))
    rgb, labels = two_patch_image()
    d = scorer.descriptors(rgb, labels, 2)
    scorer.probabilities(d, "red box")
    assert len(calls) == 1  # kept from the first call
    monkeypatch.setattr(lite, "PROMPT_BATCHES_KEPT", 2)
    for prompt in ("green box", "blue box", "red box"):
        scorer.prompt_embedding(prompt)
    assert len(calls) == 4 and [k[0] for k in text_encoder._kept] == [("blue box",), ("red box",)]


def test_geometry_columns_come_from_the_depth_or_are_zero():
    scorer = RegionScorer(RegionScorerConfig(**TINY, geometry=True))
    rgb, labels = two_patch_image()
    plain = scorer.descriptors(rgb, labels, 2)
    assert plain.shape == (2, scorer.config.descriptor_dim) and np.all(plain[:, -GEOMETRY_DIM:] == 0)
    extents = np.array([[0.1, 0.05, 0.2, 0.1], [0.01, 0.005, 0.03, 0.02]])
    geo = scorer.descriptors(rgb, labels, 2, extents)
    assert np.allclose(geo[:, :-GEOMETRY_DIM], plain[:, :-GEOMETRY_DIM])
    assert np.isclose(geo[0, -4], 0.0) and geo[1, -4] < geo[0, -4]  # 100 mm → 0; smaller is lower
    assert scorer.config.appearance_dim == scorer.config.descriptor_dim - 2 - GEOMETRY_DIM


def test_training_run_writes_resumes_and_refuses(tmp_path):
    """`horyon train-region-scorer` on the shipped demo scenes: a checkpoint, a cached descriptor file,
    resume of the same recipe, and clear refusals."""
    from horyon.cli.demo import DEMO_SPLIT, demo_data_dir
    from horyon.train.region_scorer import load_region_scorer_config, train_region_scorer

    out = tmp_path / "run"
    base = [f"data=[{demo_data_dir()}]", f"split={DEMO_SPLIT}", f"output_dir={out}", "steps=4", "batch_size=4",
            "save_every=2", "model.hidden=16", "model.image_size=64", "model.geometry=true", "model.members=2"]
    cfg = load_region_scorer_config(None, base)
    result = train_region_scorer(cfg, progress=False)
    assert result.steps == 4 and result.checkpoint.is_file() and (out / "regions.pt").is_file()
    loaded = RegionScorer.load(result.checkpoint).config
    assert loaded.hidden == 16 and loaded.geometry and loaded.members == 2
    with pytest.raises(HoryonInputError, match="not empty"):
        train_region_scorer(cfg, progress=False)
    again = train_region_scorer(cfg, resume=True, progress=False)  # already at its last step
    assert again.steps == 4
    with pytest.raises(HoryonInputError, match="another recipe"):
        train_region_scorer(load_region_scorer_config(None, base + ["lr=0.01"]), resume=True, progress=False)
    with pytest.raises(HoryonInputError, match="at least one training dataset"):
        load_region_scorer_config(None, ["steps=3"])


def test_two_datasets_keep_their_object_ids_apart():
    """Two synthetic datasets both number their objects from 1: merged, each keeps its own prompts."""
    from horyon.cli.demo import DEMO_SPLIT, demo_data_dir
    from horyon.data.bop import BopDataset
    from horyon.train.localiser_data import OBJECT_KEY_STRIDE, training_views

    root = demo_data_dir()
    views, prompts = training_views([root, root], DEMO_SPLIT)
    ids = sorted(BopDataset(root, split=DEMO_SPLIT).prompts())
    assert sorted(prompts) == ids + [OBJECT_KEY_STRIDE + i for i in ids]
    assert {offset for *_, offset in views} == {0, OBJECT_KEY_STRIDE} and len(views) % 2 == 0
    assert prompts[ids[0]] == prompts[OBJECT_KEY_STRIDE + ids[0]]  # the same folder twice: same prompts


def test_sample_mix_is_checked_where_both_recipes_read_it():
    from horyon.train.localiser import load_localiser_config
    from horyon.train.region_scorer import load_region_scorer_config

    for load in (load_localiser_config, load_region_scorer_config):
        cfg = load(None, ["data=[x]", "mix.kind_weights=[1, 0, 0]"])
        assert cfg.mix.kind_weights == (1.0, 0.0, 0.0)
        with pytest.raises(HoryonInputError, match="negative and misleading"):
            load(None, ["data=[x]", "mix.negative=0.9", "mix.misleading=0.3"])
        with pytest.raises(HoryonInputError, match="kind_weights"):
            load(None, ["data=[x]", "mix.kind_weights=[0, 0, 0]"])
        with pytest.raises(HoryonInputError, match="rename"):
            load(None, ["data=[x]", "mix.rename=1.5"])


_MUG_AND_BALL = {
    1: {"name": "mug", "standard": "pink plastic mug", "misleading": "green plastic mug",
        "no_name": "pink plastic cylindrical object", "generic": "mug"},
    2: {"name": "ball", "standard": "blue rubber ball", "misleading": "red rubber ball",
        "no_name": "blue rubber spherical object", "generic": "ball"},
}


class _OneView:
    """A single training view holding a pink mug (object 1); object 2 is absent."""

    def __init__(self) -> None:
        from horyon.train.localiser_data import ViewTargets

        self.prompts = _MUG_AND_BALL
        self.targets = [ViewTargets([1], torch.zeros(0), [1.0])]

    def __len__(self) -> int:
        return 1


def _one_view_samples(mix, n: int = 400):
    from horyon.train.localiser_data import draw_samples

    return draw_samples(_OneView(), n, mix, np.random.default_rng(0))


def test_rename_swaps_only_the_name_of_standard_and_misleading_prompts():
    from horyon.train.localiser_data import SampleMix, rename_vocabulary

    names = set(rename_vocabulary())
    assert len(names) == 499 and not names & set(rename_vocabulary(held_out=True))
    plain = _one_view_samples(SampleMix(rename=0.0))
    renamed = _one_view_samples(SampleMix(rename=0.5))
    known = {text for entry in _MUG_AND_BALL.values() for kind, text in entry.items() if kind != "name"}
    assert {p for _, p, _ in plain} <= known  # rename 0 never swaps
    swapped = [(p, k) for _, p, k in renamed if p not in known]
    assert 0.2 < len(swapped) / len(renamed) < 0.5  # half of the standard and misleading prompts
    for prompt, target in swapped:
        colour, material, name = prompt.split(" ", 2)
        assert (colour, material) in {("pink", "plastic"), ("green", "plastic"), ("blue", "rubber"), ("red", "rubber")}
        assert name in names
        assert target == (0 if (colour, material) == ("pink", "plastic") else -1)  # the mug is the one present
