"""Dense + sparse correspondences (horyon.correspond.hybrid) and the registration weights they carry."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from horyon.core.contracts import CropMatches, CropView
from horyon.core.frame import Intrinsics, RGBDFrame
from horyon.correspond.hybrid import concatenate_matches, recrop, sparse_matches_in_masks
from horyon.errors import HoryonInputError
from horyon.geometry.crop import SquareCrop
from horyon.pipeline.lift import LiftedMatches, lift_pixel_matches, match_subsets
from test_describe import textured

S = 192
SHIFT = np.array([7.0, -5.0])  # a scene point at anchor crop (u, v) is at query crop (u + 7, v − 5)


def _views(mask_a: np.ndarray | None = None) -> tuple[CropView, CropView]:
    big = textured(seed=1, size=260)
    full_a = np.ascontiguousarray(big[10:250, 10:250])
    full_q = np.ascontiguousarray(big[15:255, 3:243])
    K = Intrinsics(200, 200, 120, 120, 240, 240)
    crop = SquareCrop(20.0, 20.0, 200.0, S)  # a window larger than the crop: resampled, not cut
    views = []
    for rgb, mask in ((full_a, mask_a), (full_q, None)):
        frame = RGBDFrame(rgb, np.ones((240, 240), np.float32), K)
        views.append(CropView(frame, crop, crop.apply(rgb, "linear"), mask))
    return views[0], views[1]


def test_recrop_keeps_the_window_and_resamples_the_mask() -> None:
    a, _ = _views()
    mask = np.zeros((S, S), bool)
    mask[:, : S // 2] = True
    big = recrop(a, mask, 256)
    assert big.rgb.shape == (256, 256, 3) and big.mask.shape == (256, 256)
    assert (big.crop.x0, big.crop.y0, big.crop.side) == (a.crop.x0, a.crop.y0, a.crop.side)
    assert big.mask[:, :128].all() and not big.mask[:, 128:].any()
    # the same full-image point lands at coordinates scaled by 256 / S
    p = np.array([[57.3, 101.9]])
    assert np.allclose(big.crop.full_to_crop(p), a.crop.full_to_crop(p) * 256 / S)


@pytest.mark.parametrize("crop_px", [S, 256])
def test_sparse_matches_come_back_in_the_pipeline_crop(crop_px: int) -> None:
    from horyon.correspond.xfeat import XFeatCorrespondences

    mask = np.zeros((S, S), bool)
    mask[:, : S // 2] = True
    a, q = _views(mask)
    m = sparse_matches_in_masks(XFeatCorrespondences(detection_threshold=0.05, mask_dilate_px=0), a, q, mask, None, crop_px)
    assert len(m.scores) >= 20
    assert (m.uv_anchor[:, 0] < S // 2 + 1).all()  # only keypoints inside the anchor mask
    err = np.linalg.norm(m.uv_query - (m.uv_anchor + SHIFT * S / 200.0), axis=1)
    assert np.mean(err < 3.0) > 0.7  # XFeat keypoints jitter by 1–2 px


def test_concatenation_puts_dense_first_and_weights_the_sparse() -> None:
    dense = CropMatches(np.zeros((3, 2)), np.ones((3, 2)), np.full(3, 0.9), np.ones((4, 4), bool), np.zeros((4, 4), bool))
    sparse = CropMatches(np.full((2, 2), 5.0), np.full((2, 2), 6.0), np.array([0.5, 0.6]))
    both = concatenate_matches(dense, sparse)
    assert both.uv_anchor.shape == (5, 2) and np.array_equal(both.uv_anchor[3:], sparse.uv_anchor)
    assert both.weights is None and both.mask_anchor is dense.mask_anchor
    weighted = concatenate_matches(dense, sparse, sparse_weight=4.0)
    assert np.array_equal(weighted.weights, [1, 1, 1, 4, 4])


def test_concatenation_keeps_the_mutual_flags_and_marks_unknown_ones_false() -> None:
    dense = CropMatches(np.zeros((3, 2)), np.ones((3, 2)), np.full(3, 0.9), mutual=np.array([True, False, True]))
    flagged = CropMatches(np.zeros((2, 2)), np.ones((2, 2)), np.full(2, 0.5), mutual=np.ones(2, bool))
    unknown = CropMatches(np.zeros((2, 2)), np.ones((2, 2)), np.full(2, 0.5))
    assert np.array_equal(concatenate_matches(dense, flagged).mutual, [True, False, True, True, True])
    assert np.array_equal(concatenate_matches(dense, unknown).mutual, [True, False, True, False, False])
    assert concatenate_matches(unknown, unknown).mutual is None


def test_selecting_matches_keeps_every_per_match_array_aligned() -> None:
    masks = np.ones((4, 4), bool), np.zeros((4, 4), bool)
    both = concatenate_matches(
        CropMatches(np.arange(6.0).reshape(3, 2), -np.arange(6.0).reshape(3, 2), np.array([0.9, 0.8, 0.7]), *masks,
                    mutual=np.array([True, False, True])),
        CropMatches(np.full((2, 2), 5.0), np.full((2, 2), 6.0), np.array([0.5, 0.6])), sparse_weight=4.0,
    )
    keep = np.array([False, True, True, False, True])
    kept = both.select(keep)
    assert np.array_equal(kept.uv_anchor, [[2, 3], [4, 5], [5, 5]]) and np.array_equal(kept.uv_query[:, 0], [-2, -4, 6])
    assert np.array_equal(kept.scores, [0.8, 0.7, 0.6]) and np.array_equal(kept.weights, [1, 1, 4])
    assert np.array_equal(kept.sources, [0, 0, 1]) and np.array_equal(kept.mutual, [False, True, False])
    assert kept.mask_anchor is both.mask_anchor and kept.mask_query is both.mask_query
    kept.check_rows("test")
    plain = CropMatches(np.zeros((3, 2)), np.ones((3, 2)), np.array([0.1, 0.2, 0.3])).select(np.array([2, 0]))
    assert np.array_equal(plain.scores, [0.3, 0.1]) and plain.weights is None and plain.sources is None and plain.mutual is None


def _lifted(sources, mutual) -> LiftedMatches:
    n = len(sources if sources is not None else mutual)
    z = np.zeros((n, 3))
    return LiftedMatches(np.zeros((n, 2), np.int64), np.zeros((n, 2), np.int64), z, z, np.ones(n), None,
                         None if sources is None else np.asarray(sources), None if mutual is None else np.asarray(mutual, bool))


def test_match_subsets_are_each_matcher_then_its_mutual_core() -> None:
    sources = [0] * 6 + [1] * 3
    mutual = [True, True, True, False, False, False] + [True] * 3  # the sparse matches are all mutual
    dense, sparse = np.arange(9) < 6, np.arange(9) >= 6
    subsets = match_subsets(_lifted(sources, mutual), min_matches=3)
    assert [s.tolist() for s in subsets] == [dense.tolist(), sparse.tolist(), (np.arange(9) < 3).tolist()]
    assert len(match_subsets(_lifted(sources, mutual), min_matches=3, mutual=False)) == 2
    assert len(match_subsets(_lifted(sources, mutual), min_matches=4)) == 1  # 3 mutual dense pairs are too few
    one = match_subsets(_lifted(None, [True, False, True, True]), min_matches=3)  # one matcher: its mutual core only
    assert [s.tolist() for s in one] == [[True, False, True, True]]
    unflagged = match_subsets(_lifted([0, 0, 1], None), min_matches=1)  # no flags: the matchers alone
    assert [s.tolist() for s in unflagged] == [[True, True, False], [False, False, True]]


def test_lifting_keeps_the_weights_of_the_pairs_with_depth() -> None:
    depth = np.ones((10, 10), np.float32)
    depth[0, 0] = 0.0  # no depth at pixel (0, 0) of the anchor
    frame = RGBDFrame(np.zeros((10, 10, 3), np.uint8), depth, Intrinsics(10, 10, 5, 5, 10, 10))
    pix = np.array([[0, 0], [1, 1], [2, 2]])
    lifted = lift_pixel_matches(pix, pix, np.ones(3), frame, frame, weights=np.array([1.0, 2.0, 3.0]),
                                mutual=np.array([True, True, False]))
    assert np.array_equal(lifted.weights, [2.0, 3.0]) and len(lifted.scores) == 2
    assert np.array_equal(lifted.mutual, [True, False])
    assert lift_pixel_matches(pix, pix, np.ones(3), frame, frame).weights is None


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from horyon.model import HoryonConfig, HoryonModel

    torch.manual_seed(0)
    cfg = HoryonConfig(crop_size=64, fusion_dim=32, fusion_layers=1, fusion_heads=2, fusion_ffn_dim=32, decoder_channels=(16, 16, 16), feature_dim=16)
    return HoryonModel(cfg).save(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors")


def test_horyon_stage_adds_xfeat_matches_inside_the_hint_mask(tiny_checkpoint) -> None:
    from horyon.correspond.horyon import HoryonCorrespondences

    mask = np.zeros((S, S), bool)
    mask[:, : S // 2] = True
    a, q = _views(mask)
    q.mask = np.ones((S, S), bool)
    dense = HoryonCorrespondences(checkpoint=tiny_checkpoint, sparse="none")(a, q, "a mug")
    hybrid = HoryonCorrespondences(checkpoint=tiny_checkpoint, sparse="xfeat", sparse_weight=3.0)(a, q, "a mug")
    n = len(dense.scores)
    assert len(hybrid.scores) > n and np.array_equal(hybrid.uv_anchor[:n], dense.uv_anchor)
    assert (hybrid.uv_anchor[n:, 0] < S // 2 + 4 * S / 256 + 1).all()  # XFeat's 4 px dilation at 256²
    assert np.array_equal(hybrid.weights, np.r_[np.ones(n), np.full(len(hybrid.scores) - n, 3.0)])
    # the dense matcher flags its mutual nearest neighbours (some, not all), XFeat's MNN matches are all mutual
    assert dense.mutual.dtype == bool and len(dense.mutual) == n and 0 < dense.mutual.sum() < n
    assert np.array_equal(hybrid.mutual, np.r_[dense.mutual, np.ones(len(hybrid.scores) - n, bool)])


@pytest.mark.parametrize("bad", [{"sparse": "sift"}, {"sparse": "xfeat", "sparse_weight": 0.0}, {"sparse_crop_px": 8}])
def test_bad_sparse_options_are_refused(tiny_checkpoint, bad) -> None:
    from horyon.correspond.horyon import HoryonCorrespondences

    with pytest.raises(HoryonInputError, match="sparse"):
        HoryonCorrespondences(checkpoint=tiny_checkpoint, **bad)
