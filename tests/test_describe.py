"""SIFT† and XFeat† describe + match stages, and the sparse matchers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from horyon.geometry.crop import SquareCrop
from horyon.match.sparse import mutual_nearest_matches, ratio_test_matches
from horyon.core.contracts import CropView
from horyon.core.frame import Intrinsics, RGBDFrame

S = 192
SHIFT = np.array([7.0, -5.0])  # query crop = anchor crop moved by this (pixels)


def textured(seed: int = 0, size: int = 240) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size, 3), np.uint8)
    for _ in range(120):  # random blobs and bars: corners and blobs for both detectors
        c = tuple(int(v) for v in rng.integers(0, 255, 3))
        x, y = rng.integers(0, size, 2)
        if rng.random() < 0.5:
            cv2.circle(img, (int(x), int(y)), int(rng.integers(3, 12)), c, -1)
        else:
            cv2.rectangle(img, (int(x), int(y)), (int(x + rng.integers(4, 20)), int(y + rng.integers(4, 20))), c, -1)
    return img


def views(mask_a: np.ndarray | None = None) -> tuple[CropView, CropView]:
    img = textured()
    a = img[20 : 20 + S, 20 : 20 + S]
    q = img[20 - int(SHIFT[1]) : 20 - int(SHIFT[1]) + S, 20 - int(SHIFT[0]) : 20 - int(SHIFT[0]) + S]
    q = np.ascontiguousarray(q)
    frame = RGBDFrame(np.ascontiguousarray(a), np.ones((S, S), np.float32), Intrinsics(100, 100, S / 2, S / 2, S, S))
    crop = SquareCrop(0.0, 0.0, float(S), S)
    return CropView(frame, crop, np.ascontiguousarray(a), mask_a), CropView(frame, crop, q, None)


def fraction_consistent(m, tol_px: float) -> float:
    return float(np.mean(np.linalg.norm(m.uv_query - (m.uv_anchor + SHIFT), axis=1) < tol_px))


def test_ratio_test_and_mnn_on_known_descriptors():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(50, 16)).astype(np.float32)
    perm = rng.permutation(50)
    ia, iq, s = ratio_test_matches(d, d[perm], ratio=0.8)
    np.testing.assert_array_equal(perm[iq], ia)
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    ia, iq, s = mutual_nearest_matches(dn, dn[perm])
    assert len(ia) == 50 and np.array_equal(perm[iq], ia) and np.allclose(s, 1.0, atol=1e-5)
    assert len(mutual_nearest_matches(dn[:0], dn)[0]) == 0 and len(ratio_test_matches(d, d[:1])[0]) == 0


def test_sift_matches_follow_the_shift():
    from horyon.correspond.sift import SiftCorrespondences

    m = SiftCorrespondences()(*views(), "x")
    assert len(m.uv_anchor) >= 30 and fraction_consistent(m, 1.5) > 0.9


@pytest.mark.parametrize("matcher", ["mnn", "lighterglue"])
def test_xfeat_matches_follow_the_shift(matcher):
    if matcher == "lighterglue":
        pytest.importorskip("kornia")
    from horyon.correspond.xfeat import XFeatCorrespondences

    m = XFeatCorrespondences(matcher=matcher, detection_threshold=0.05)(*views(), "x")  # confident keypoints only
    assert len(m.uv_anchor) >= 30 and fraction_consistent(m, 3.0) > 0.7  # XFeat keypoints jitter by 1-2 px


def test_keypoints_are_restricted_to_the_mask_and_network_is_cached():
    from horyon.correspond.sift import SiftCorrespondences
    from horyon.correspond.xfeat import XFeatCorrespondences
    from horyon.weights.xfeat import load_xfeat

    mask = np.zeros((S, S), bool)
    mask[:, : S // 2] = True
    for stage in (SiftCorrespondences(mask_dilate_px=0), XFeatCorrespondences(mask_dilate_px=0)):
        m = stage(*views(mask), "x")
        assert len(m.uv_anchor) > 5 and (m.uv_anchor[:, 0] < S // 2 + 1).all()
    assert XFeatCorrespondences().xfeat is load_xfeat("cpu")


def test_unknown_xfeat_matcher():
    from horyon.correspond.xfeat import XFeatCorrespondences
    from horyon.errors import HoryonInputError

    with pytest.raises(HoryonInputError, match="matcher"):
        XFeatCorrespondences(matcher="superglue")
