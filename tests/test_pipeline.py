"""Pose pipeline: crop → full-image mapping of matches, mask filter, lifting, failures, registry."""

from __future__ import annotations

import numpy as np
import pytest

from horyon.errors import HoryonInputError
from horyon.geometry.camera import backproject_pixels
from horyon.pipeline import PoseEstimator, ViewHint, available_methods, pipeline_config
from horyon.pipeline.lift import crop_mask_to_full, crop_uv_to_full_pixels
from horyon.core.contracts import CropMatches, CropView
from horyon.core.frame import Intrinsics, RGBDFrame

W, H = 160, 120
# Marker pixels (u, v) in each image; marker i of the anchor corresponds to marker i of the query.
MARKERS_A = np.array([[40, 30], [47, 33], [52, 50], [61, 41], [44, 56], [58, 29], [50, 40]])
MARKERS_Q = np.array([[100, 60], [111, 64], [118, 90], [131, 77], [106, 99], [127, 58], [115, 75]])
COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [255, 0, 255], [0, 255, 255], [255, 255, 255]])


def marker_frame(markers: np.ndarray, depth_m: float = 0.8, name: str = "f") -> RGBDFrame:
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[markers[:, 1], markers[:, 0]] = COLOURS
    depth = np.full((H, W), depth_m, np.float32)
    return RGBDFrame(rgb, depth, Intrinsics(150.0, 150.0, W / 2, H / 2, W, H), name=name)


class MarkerMatches:
    """Finds each marker colour in the crop image (brightest response) and matches marker i ↔ i."""

    name = "markers"
    predicts_masks = False

    def __init__(self, predicted_masks: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.predicted = predicted_masks
        self.predicts_masks = predicted_masks is not None
        self.seen: list[CropView] = []

    @staticmethod
    def locate(view: CropView) -> np.ndarray:
        img = view.rgb.astype(np.float64)
        # similarity of every crop pixel to each marker colour, penalising other channels
        score = np.einsum("hwc,kc->khw", img, (COLOURS > 0) * 2.0 - 1.0)
        flat = score.reshape(len(COLOURS), -1).argmax(axis=1)
        v, u = np.unravel_index(flat, view.rgb.shape[:2])
        return np.stack([u, v], axis=1) + 0.5  # continuous centre of the best crop pixel

    def __call__(self, anchor: CropView, query: CropView, prompt: str) -> CropMatches:
        self.seen = [anchor, query]
        ma, mq = (None, None) if self.predicted is None else self.predicted
        return CropMatches(self.locate(anchor), self.locate(query), np.ones(len(COLOURS)), mask_anchor=ma, mask_query=mq)


def make_pipeline(stage, crop="oracle", mask="oracle", crop_size_px=None, registration="kabsch", min_matches=3) -> PoseEstimator:
    overrides = [f"registration.method={registration}", f"min_matches={min_matches}"]
    overrides += [f"crop.size_px={crop_size_px}"] if crop_size_px else []
    return PoseEstimator(pipeline_config("sift", crop, mask, overrides), correspondences=stage)


def hints(box_a=(36, 26, 30, 34), box_q=(96, 52, 40, 52)):
    return ViewHint(box_xywh=box_a), ViewHint(box_xywh=box_q)


@pytest.mark.parametrize("crop_size", [64, 128, 200])
def test_matches_land_on_the_true_full_image_pixels(crop_size):
    stage = MarkerMatches()
    pipe = make_pipeline(stage, mask="none", crop_size_px=crop_size)
    est = pipe.estimate(marker_frame(MARKERS_A), marker_frame(MARKERS_Q), "dots", *hints())
    assert stage.seen[0].crop.scale != stage.seen[1].crop.scale  # different zooms in A and Q
    np.testing.assert_array_equal(est.matches_anchor_uv, MARKERS_A)
    np.testing.assert_array_equal(est.matches_query_uv, MARKERS_Q)
    assert est.n_matches == len(MARKERS_A)
    assert set(est.timings_s) == {"localise", "crop", "correspond", "lift", "register", "refine"}


def test_lifted_points_use_full_image_depth_and_K():
    fa, fq = marker_frame(MARKERS_A, 0.7), marker_frame(MARKERS_Q, 0.9)
    fq.depth_m[:] = np.linspace(0.5, 1.5, W, dtype=np.float32)[None]
    stage = MarkerMatches()
    est = make_pipeline(stage, mask="none").estimate(fa, fq, "dots", *hints())
    expected_q, _ = backproject_pixels(MARKERS_Q, fq.depth_m, fq.intrinsics.K)
    expected_a, _ = backproject_pixels(MARKERS_A, fa.depth_m, fa.intrinsics.K)
    # kabsch on all points: the fit maps A's lifted points close to Q's in the least-squares sense
    from horyon.registration import register

    ref = register(expected_a, expected_q, method="kabsch")
    np.testing.assert_allclose(est.transform, ref.transform, atol=1e-9)


def test_oracle_mask_filter_drops_matches_outside_the_mask():
    fa, fq = marker_frame(MARKERS_A), marker_frame(MARKERS_Q)
    mask_a = np.ones((H, W), bool)
    mask_a[MARKERS_A[0, 1], MARKERS_A[0, 0]] = False
    mask_q = np.ones((H, W), bool)
    mask_q[MARKERS_Q[2, 1], MARKERS_Q[2, 0]] = False
    ha, hq = hints()
    ha.mask, hq.mask = mask_a, mask_q
    stage = MarkerMatches()
    est = make_pipeline(stage, mask="oracle").estimate(fa, fq, "dots", ha, hq)
    keep = np.ones(len(MARKERS_A), bool)
    keep[[0, 2]] = False
    np.testing.assert_array_equal(est.matches_anchor_uv, MARKERS_A[keep])
    assert stage.seen[0].mask is not None and stage.seen[0].mask.shape == (256, 256)


def test_predicted_crop_masks_come_back_full_size_and_filter():
    crop_mask = np.zeros((32, 32), bool)  # stage predicts at lower resolution than the crop
    crop_mask[:, :16] = True  # left half of each crop
    stage = MarkerMatches(predicted_masks=(crop_mask, np.ones((32, 32), bool)))
    est = make_pipeline(stage, mask="predicted").estimate(marker_frame(MARKERS_A), marker_frame(MARKERS_Q), "dots", *hints())
    assert est.mask_anchor.shape == (H, W) and est.mask_query.shape == (H, W)
    crop_a = stage.seen[0].crop
    centre_u = crop_a.x0 + crop_a.side / 2
    cols = np.nonzero(est.mask_anchor.any(axis=0))[0]
    assert abs(cols.max() + 1 - centre_u) <= 1  # mask ends at the crop's centre line
    left = MARKERS_A[:, 0] + 0.5 < centre_u
    np.testing.assert_array_equal(est.matches_anchor_uv, MARKERS_A[left])


def test_crop_mask_to_full_round_trip():
    from horyon.geometry.crop import square_crop_from_box

    crop = square_crop_from_box((20, 10, 50, 40), 100, (W, H))
    full = np.zeros((H, W), bool)
    full[15:40, 30:60] = True
    back = crop_mask_to_full(crop, crop.apply(full, "nearest"), (H, W))
    assert (back ^ full).sum() <= 0.05 * full.sum()
    px = np.array([[0.0, 0.0], [99.9, 99.9]])
    assert crop_uv_to_full_pixels(crop, px).dtype == np.int64


def test_no_valid_depth_and_too_few_matches_are_failures():
    fa, fq = marker_frame(MARKERS_A), marker_frame(MARKERS_Q)
    fq.depth_m[:] = 0.0
    est = make_pipeline(MarkerMatches(), mask="none").estimate(fa, fq, "dots", *hints())
    assert not est.success and "no valid depth" in est.reason
    est = make_pipeline(MarkerMatches(), mask="none", min_matches=20).estimate(
        marker_frame(MARKERS_A), marker_frame(MARKERS_Q), "dots", *hints()
    )
    assert not est.success and "too few matches" in est.reason and est.n_matches == len(MARKERS_A)


def test_a_stage_whose_per_match_arrays_disagree_is_named():
    class Ragged(MarkerMatches):
        def __call__(self, anchor, query, prompt):
            m = super().__call__(anchor, query, prompt)
            m.mutual = np.ones(len(m.scores) + 1, bool)
            return m

    with pytest.raises(HoryonInputError, match="'markers': mutual has 8 rows for 7 matches"):
        make_pipeline(Ragged(), mask="none").estimate(marker_frame(MARKERS_A), marker_frame(MARKERS_Q), "dots", *hints())


def test_empty_oracle_mask_fails_cleanly_and_missing_hints_raise():
    fa, fq = marker_frame(MARKERS_A), marker_frame(MARKERS_Q)
    ha, hq = hints()
    ha.mask, hq.mask = np.zeros((H, W), bool), np.ones((H, W), bool)
    est = make_pipeline(MarkerMatches(), mask="oracle").estimate(fa, fq, "dots", ha, hq)
    assert not est.success and "empty" in est.reason
    with pytest.raises(HoryonInputError, match="needs a mask"):
        make_pipeline(MarkerMatches(), mask="oracle").estimate(fa, fq, "dots", *hints())
    with pytest.raises(HoryonInputError, match="needs a box or a mask"):
        make_pipeline(MarkerMatches(), mask="none").estimate(fa, fq, "dots", ViewHint(), ViewHint())


def test_crop_none_uses_the_whole_image():
    stage = MarkerMatches()
    est = make_pipeline(stage, mask="none", crop="none", crop_size_px=320).estimate(
        marker_frame(MARKERS_A), marker_frame(MARKERS_Q), "dots", ViewHint(), ViewHint()
    )
    crop = stage.seen[0].crop
    assert crop.side == W and crop.x0 == 0
    np.testing.assert_array_equal(est.matches_query_uv, MARKERS_Q)


def test_registry_and_bad_modes():
    assert {"sift", "xfeat", "horyon"} <= set(available_methods())
    with pytest.raises(HoryonInputError, match="unknown method"):
        pipeline_config("nope")
    with pytest.raises(HoryonInputError, match="unknown crop mode"):
        pipeline_config("sift", crop="nope")
    with pytest.raises(HoryonInputError, match="mask: expected one of"):
        pipeline_config("sift", mask="nope")
    with pytest.raises(HoryonInputError, match="predicts masks"):
        PoseEstimator(pipeline_config("sift", mask="predicted"))
    pipe = PoseEstimator(pipeline_config("sift", "none", "none", ["correspondences.ratio=0.7", "crop.size_px=128"]))
    assert pipe.crop_size_px == 128 and pipe.correspondences.ratio == 0.7


def test_registering_a_new_localiser_by_name():
    from horyon.pipeline import register_localiser
    from horyon.pipeline.registry import LOCALISERS
    from horyon.core.contracts import Localisation

    class Fixed:
        name = "fixed"

        def __call__(self, frame, prompt, hint):
            return Localisation((90.0, 50.0, 50.0, 56.0) if frame.name == "q" else (34.0, 24.0, 34.0, 38.0))

    register_localiser("fixed-test", Fixed)
    try:
        stage = MarkerMatches()
        pipe = PoseEstimator(pipeline_config("sift", "fixed-test", "none", ["registration.method=kabsch"]), correspondences=stage)
        est = pipe.estimate(marker_frame(MARKERS_A, name="a"), marker_frame(MARKERS_Q, name="q"), "dots")
        np.testing.assert_array_equal(est.matches_query_uv, MARKERS_Q)
    finally:
        LOCALISERS.pop("fixed-test")


def test_stage_crop_size_becomes_the_default_crop_size():
    from horyon.pipeline import register_correspondences
    from horyon.pipeline.registry import CORRESPONDENCES

    class Native(MarkerMatches):
        crop_size = 96

    register_correspondences("native-test", Native)
    try:
        assert PoseEstimator(pipeline_config("native-test", mask="none")).crop_size_px == 96
        assert PoseEstimator(pipeline_config("native-test", mask="none", overrides=["crop.size_px=64"])).crop_size_px == 64
    finally:
        CORRESPONDENCES.pop("native-test")


def test_the_pose_stage_keeps_the_candidate_region_pair_its_depth_check_scores_highest(monkeypatch):
    """A localiser offering several region pairs (``pair_candidates``): each gets a pose, the best
    scoring successful one is returned; a first pair that is not found fails before any pose."""
    from horyon.core.contracts import Localisation, PoseEstimate

    boxes = [(0.0, 0.0, 10.0, 10.0), (20.0, 0.0, 10.0, 10.0), (40.0, 0.0, 10.0, 10.0)]

    class Offers:
        name = "offers"

        def __init__(self, found=True):
            self.found = found

        def pair_candidates(self, anchor, query, prompt, hint_a, hint_q):
            first = (Localisation(boxes[0]), Localisation(boxes[0])) if self.found else (Localisation(None, 0.1, "not here"),) * 2
            return [first] + [(Localisation(b), Localisation(b)) for b in boxes[1:]]

        def __call__(self, frame, prompt, hint):
            raise AssertionError("the pipeline asks for the pair")

    outcome = {0: (True, 0.2), 1: (True, 0.7), 2: (True, 0.5)}
    seen = []

    def fake_pose(self, anchor, query, prompt, hint_a, hint_q, loc_a, loc_q, localiser, mask_mode, timings, compare):
        assert compare  # poses of different region pairs: scored to be compared
        k = boxes.index(loc_a.box_xywh)
        seen.append(k)
        ok, score = outcome[k]
        T = np.eye(4)
        T[0, 3] = k
        est = PoseEstimate(T, True, boxes=(loc_a.box_xywh, loc_q.box_xywh)) if ok else PoseEstimate.failure(f"pair {k} failed")
        return est, (score if ok else -np.inf)

    monkeypatch.setattr(PoseEstimator, "_pose", fake_pose)

    def make(localiser):
        return PoseEstimator(pipeline_config("sift", "oracle", "none"), localiser=localiser, correspondences=MarkerMatches())

    pipe = make(Offers())
    fa, fq = marker_frame(MARKERS_A), marker_frame(MARKERS_Q)
    est = pipe.estimate(fa, fq, "dots", ViewHint(), ViewHint())
    assert seen == [0, 1, 2] and est.success and est.T_a2q_m[0, 3] == 1 and est.boxes[0] == boxes[1]
    outcome[1] = (False, 0.0)  # a failed pose never wins over a successful one
    assert pipe.estimate(fa, fq, "dots", ViewHint(), ViewHint()).T_a2q_m[0, 3] == 2
    outcome.update({0: (False, 0.0), 2: (False, 0.0)})  # all fail: the first pair's failure is reported
    assert pipe.estimate(fa, fq, "dots", ViewHint(), ViewHint()).reason == "pair 0 failed"
    seen.clear()
    est = make(Offers(found=False)).estimate(fa, fq, "dots", ViewHint(), ViewHint())
    assert not est.success and "not here" in est.reason and seen == []
