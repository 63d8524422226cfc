"""ImageNet label evidence for the region scorer: crops, the prompt-to-label bridge, the one-sided
log ratio, caching, and that the evidence steers the choice between two proposals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.errors import HoryonInputError
from horyon.localise.config import LabelEvidenceOptions
from test_cross_view import two_views  # noqa: F401  (the fixture: a red and a blue can, two views)

from horyon.localise.label_evidence import (
    BACKGROUND_GREY, IMAGENET_LABELS, LabelEvidence, imagenet_label_names, label_log_ratio, label_weights,
    masked_square_crops,
)

DRILL = 740  # "power drill" in the classifier's output order


def test_label_file_is_the_imagenet_1k_order():
    names = imagenet_label_names()
    assert len(names) == 1000 and names[DRILL] == "power drill" and names[0] == "tench"
    synsets = [line.split("\t")[0] for line in IMAGENET_LABELS.read_text(encoding="utf-8").splitlines()]
    assert len(set(synsets)) == 1000 and synsets == sorted(synsets)  # the 1k synsets, in wnid order
    assert all(s[0] == "n" and s[1:].isdigit() and len(s) == 9 for s in synsets)


def test_crops_centre_the_region_and_grey_out_the_rest():
    rgb = np.zeros((100, 200, 3), np.uint8)
    rgb[:] = (0, 255, 0)  # green everywhere outside the proposals
    labels = np.zeros((100, 200), np.int32)
    labels[40:60, 20:60] = 1  # a 40 × 20 region, red
    rgb[40:60, 20:60] = (255, 0, 0)
    labels[10:90, 150:190] = 2
    rgb[10:90, 150:190] = (0, 0, 255)
    crops = masked_square_crops(rgb, labels, [(20, 40, 40, 20), (150, 10, 40, 80)], 64, context=1.2)
    assert crops.shape == (2, 64, 64, 3) and crops.dtype == np.uint8
    assert tuple(crops[0, 32, 32]) == (255, 0, 0) and tuple(crops[1, 32, 32]) == (0, 0, 255)
    assert tuple(crops[0, 2, 32]) == (BACKGROUND_GREY,) * 3  # above the region: masked, not the green image
    assert tuple(crops[1, 32, 2]) == (BACKGROUND_GREY,) * 3  # beyond the box's side: the context margin
    assert not (crops == (0, 255, 0)).all(-1).any()  # no pixel of another proposal or the background
    with pytest.raises(HoryonInputError, match="differ in size"):
        masked_square_crops(rgb, labels[:50], [(0, 0, 5, 5)], 64)


def test_log_ratio_is_zero_for_a_flat_distribution_and_never_negative():
    w = torch.zeros(1000, dtype=torch.float32)
    w[DRILL] = 1.0
    flat = torch.full((1, 1000), 1e-3)
    sure = torch.zeros(1, 1000)
    sure[0, DRILL] = 1.0
    elsewhere = torch.zeros(1, 1000)
    elsewhere[0, 3] = 1.0
    r = label_log_ratio(torch.cat([flat, sure, elsewhere]), w, max_log_ratio=8.0)
    assert r.shape == (3,) and r[0].abs() < 1e-5 and r[2] == 0.0
    assert r[1] == pytest.approx(np.log(1000.0), rel=1e-5)
    assert label_log_ratio(sure, w, max_log_ratio=2.0)[0] == pytest.approx(2.0)


def test_label_weights_peak_at_the_label_the_prompt_names():
    w = label_weights(torch.tensor([1.0, 0.0]), torch.tensor([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), temperature=0.05)
    assert w.shape == (3,) and float(w.sum()) == pytest.approx(1.0) and int(w.argmax()) == 0
    assert w[2] > w[1]  # 45° from the prompt beats 90°


def test_the_minilm_bridge_maps_prompts_to_their_labels():
    from horyon.model.encoders.lite import MiniLMTextEncoder

    text = MiniLMTextEncoder(32)

    def sentence(prompts):
        t, m = text(list(prompts))
        m = m.to(t.dtype)[..., None]
        return (t * m).sum(1) / m.sum(1).clamp_min(1.0)

    ev = LabelEvidence(torch.nn.Identity(), sentence)
    names = imagenet_label_names()
    for prompt, label in (("Dark green power drill", "power drill"), ("a yellow banana", "banana"),
                          ("white coffee mug", "coffee mug")):
        w = label_weights(sentence([prompt])[0], ev.label_embeddings(), 0.02)
        assert names[int(w.argmax())] == label, prompt


class _Painted(torch.nn.Module):
    """A stand-in for the classifier: its pooled feature is (redness, 1); "power drill" for a crop
    whose unmasked pixels are red on average, flat logits otherwise."""

    def __init__(self) -> None:
        super().__init__()
        self.scale = torch.nn.Parameter(torch.tensor(20.0), requires_grad=False)
        self.calls = 0

    def pooled_features(self, images: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        shown = ((images - BACKGROUND_GREY / 255.0).abs() > 0.02).any(1, keepdim=True).float()
        mean = (images * shown).sum((2, 3)) / shown.sum((2, 3)).clamp_min(1.0)
        red = (mean[:, 0] > mean[:, 2] + 0.1).float()
        return torch.stack([red, torch.ones_like(red)], 1)

    def classify(self, pooled: torch.Tensor) -> torch.Tensor:
        logits = torch.zeros(pooled.shape[0], 1000)
        logits[:, DRILL] = self.scale * pooled[:, 0]
        return logits


def test_evidence_is_cached_per_image_and_one_sided():
    rgb = np.full((60, 120, 3), 200, np.uint8)
    labels = np.zeros((60, 120), np.int32)
    labels[20:40, 10:30], rgb[20:40, 10:30] = 1, (230, 20, 20)
    labels[20:40, 80:100], rgb[20:40, 80:100] = 2, (20, 20, 230)
    boxes = [(10, 20, 20, 20), (80, 20, 20, 20)]
    classifier = _Painted()
    sentence = lambda prompts: torch.stack([torch.tensor([1.0, 0.0]) if "drill" in p else torch.tensor([0.0, 1.0])  # noqa: E731
                                            for p in prompts])
    ev = LabelEvidence(classifier, sentence, LabelEvidenceOptions(weight=2.0, crop_px=64))
    ev._labels = torch.tensor([[0.0, 1.0]] * 1000)
    ev._labels[DRILL] = torch.tensor([1.0, 0.0])
    drill = ev.region_bias(rgb, labels, boxes, "power drill")
    other = ev.region_bias(rgb, labels, boxes, "a tench")
    assert classifier.calls == 1  # one classifier pass for the image, whatever the prompt
    assert drill[0] == pytest.approx(2.0 * np.log(1000.0), rel=1e-3) and drill[1] == pytest.approx(0.0, abs=1e-3)
    assert (other >= 0).all() and other.max() < 1e-3  # the red crop is no tench, yet nothing is vetoed
    assert ev.region_bias(rgb, labels, [], "power drill").shape == (0,)
    assert np.allclose(ev.embeddings(rgb, labels, boxes), [[1.0, 1.0], [0.0, 1.0]]) and classifier.calls == 1


def test_options_are_checked():
    for bad in ({"weight": -1.0}, {"temperature": 0.0}, {"crop_px": 100}, {"context": 0.5}, {"max_log_ratio": 0.0}):
        with pytest.raises(HoryonInputError):
            LabelEvidenceOptions(**bad)


def test_pipeline_option_reaches_the_localiser():
    from horyon.pipeline.config import PipelineConfig, apply_overrides

    cfg = apply_overrides(PipelineConfig(), {"localiser.method": "self", "localiser.labels.weight": 0.0}, "--set")
    assert cfg.localiser.options.labels.weight == 0.0 and cfg.localiser.options.labels.crop_px == 128


def test_region_bias_must_fit_the_regions():
    from horyon.model.region_scorer import RegionScorer, RegionScorerConfig

    scorer = RegionScorer(RegionScorerConfig(image_size=64, hidden=8))
    d = np.zeros((2, scorer.config.descriptor_dim), np.float32)
    base = scorer.probabilities(d, "a can")
    lifted = scorer.probabilities(d, "a can", np.array([0.0, 5.0], np.float32))
    assert lifted[1] > base[1] and lifted[1] > lifted[0] and float(lifted.sum()) == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(HoryonInputError, match="one value per region"):
        scorer.probabilities(d, "a can", np.zeros(3, np.float32))


def test_evidence_steers_the_self_localiser_between_two_cans(two_views):  # noqa: F811
    """The packaged region scorer with a stand-in classifier that calls the red can a power drill:
    with the evidence the "power drill" prompt finds the red can, without it nothing says so."""
    from horyon.core.contracts import ViewHint
    from horyon.localise.scoring import box_iou_xywh
    from horyon.localise.self_localise import SelfLocaliser
    from horyon.weights import default_region_scorer_path
    if default_region_scorer_path() is None:
        pytest.skip("no packaged region scorer in this install")
    (frame, boxes), _ = two_views
    on = SelfLocaliser(labels={"weight": 1.0})
    on.labels.network = _Painted()
    found = on(frame, "power drill", ViewHint())
    assert found.box_xywh is not None and box_iou_xywh(found.box_xywh, boxes[0]) >= 0.5
    off = SelfLocaliser(labels={"weight": 0.0}, cross_view_embedding_weight=0.0)
    assert off.labels is None
    p_on = on.scored_regions(frame, "power drill")[2]
    p_off = off.scored_regions(frame, "power drill")[2]
    assert p_on[-1] < p_off[-1]  # "not here" loses mass to the recognised region
